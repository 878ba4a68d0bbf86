"""Validation of a steps-to-goal learner: LSPI from uniformly random samples, the greedy
policy's steps to the goal against the sample budget (`rbmtransfer validate mc3d`,
`validate mc`).

A `GoalLearner` names the task, its basis, its LSPI settings, the box its random states are
drawn from, a hand-written pumping policy (the scale of a good solution) and the
evaluation's cap. `run_goal` draws, per seed and budget, `n` random samples (by default
one-step samples with states uniform over the whole box and uniform actions,
`uniform_transitions`; a learner may name its own sampler, as Acrobot's random-action
transitions from the task's starts), runs LSPI, and evaluates the greedy policy from the
task's own starts up to the cap; a policy that never reaches the goal scores the cap. The
reported seeds are `jax.random.split(jax.random.key(seed), seeds)` with `seed=0`; the
learner's settings were chosen on its `development_seeds` (each `run_goal(seed=s,
seeds=1)`), never on them.
"""
from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime
from rbmtransfer.jobs.validate import _run_stage, _summarise, _write
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import LSPIConfig, lspi
from rbmtransfer.rl.policy import greedy_policy
from rbmtransfer.tasks import Transitions

__all__ = ["BUDGETS", "GoalLearner", "goal_job", "run_goal", "uniform_transitions"]

BUDGETS = (2000, 5000, 10000, 20000, 50000)


class GoalLearner(NamedTuple):
    """A task whose episodes end at a goal, with the LSPI learner validated on it.

    Attributes:
        name: the CLI's and the result file's name (`validate_<name>.json`).
        title: the task in words.
        make: `make() -> (task, params)`.
        basis: `basis(per_dim) -> Basis`.
        per_dim: the validated grid size.
        basis_label: the basis in words, with `{}` for `per_dim`.
        config: the validated `LSPIConfig`.
        state_box: `state_box(params) -> (low [d], high [d])`, the box random states fill.
        pump: the hand-written reference `pump(_, s) -> [] int32`.
        cap: evaluation step cap (a policy that never reaches the goal scores it).
        development_seeds: the seeds the settings were chosen on (`run_goal(seed=s,
          seeds=1)` for each).
        budgets: the sample budgets reported.
        sample: `sample(key, task, params, n, box) -> Transitions`, the learner's random
          samples (None: `uniform_transitions` over the box).
        samples: how they are drawn, in words (the reports print it).
    """
    name: str
    title: str
    make: Callable[[], tuple]
    basis: Callable[[int], Any]
    per_dim: int
    basis_label: str
    config: LSPIConfig
    state_box: Callable
    pump: Callable
    cap: int
    development_seeds: tuple
    budgets: tuple = BUDGETS
    sample: Callable | None = None
    samples: str = "uniform over the state box"


def uniform_transitions(key, task, params, n: int, low, high) -> Transitions:
    """`n` one-step samples: states uniform in the box `[low, high]`, actions uniform.

    Args:
        key: PRNG key.
        task: a `Task`; params: its params.
        n: number of samples (static).
        low, high: [state_dim] corners of the box.

    Returns:
        `Transitions` with leading axis n (`truncated_t` all False).
    """
    k_s, k_a, k_d = jax.random.split(key, 3)
    num_actions = int(np.shape(params.action_values)[0])
    s = jax.random.uniform(k_s, (n, task.state_dim), minval=low, maxval=high)
    a = jax.random.randint(k_a, (n,), 0, num_actions)
    keys = jax.random.split(k_d, n)
    s_t = jax.vmap(task.dynamics, in_axes=(0, 0, 0, None))(keys, s, a, params)
    r = jax.vmap(task.reward, in_axes=(0, 0, 0, None))(s, a, s_t, params)
    term = jax.vmap(task.terminated, in_axes=(0, None))(s_t, params)
    return Transitions(s, a, jnp.broadcast_to(r, (n,)).astype(jnp.float32), s_t, term,
                       jnp.zeros(n, bool))


def _uniform_box(key, task, params, n: int, box) -> Transitions:
    """The default sampler: `uniform_transitions` over `box = (low, high)`."""
    return uniform_transitions(key, task, params, n, *box)


def _per_budget(n: int, keys, task, params, basis, config, n_starts: int, cap: int, box,
                sample=None):
    """One budget over every seed: [seeds] arrays (mean steps over the starts, the most
    steps, iterations, converged, goal samples)."""
    sample = _uniform_box if sample is None else sample
    num_actions = int(params.action_values.shape[0])
    policy = greedy_policy(basis, num_actions)

    @_runtime.jit
    def one(key):
        k_data, k_eval = jax.random.split(key)
        tr = sample(k_data, task, params, n, box)
        res = lspi(tr, basis, num_actions, config)
        ev = evaluate(k_eval, task, params, policy, res.weights, n_starts, cap=cap)
        return (ev.steps.mean(), ev.steps.max(), res.iterations, res.converged,
                tr.terminated_t.sum())

    out = [jax.device_get(one(k)) for k in keys]
    return [np.array([o[i] for o in out]) for i in range(5)]


def run_goal(learner: GoalLearner, seeds: int = 6, budgets=None, n_starts: int = 30,
             cap: int | None = None, seed: int = 0, per_dim: int | None = None,
             config: LSPIConfig | None = None) -> dict:
    """The budget curve; returns per-budget means, 95% intervals and per-seed values.

    `budgets`, `cap`, `per_dim` and `config` default to the learner's (others are for
    development runs and smoke tests).
    """
    budgets = learner.budgets if budgets is None else budgets
    task, params = learner.make()
    cap = learner.cap if cap is None else cap
    per_dim = learner.per_dim if per_dim is None else per_dim
    config = learner.config if config is None else config
    basis = learner.basis(per_dim)
    box = learner.state_box(params)
    keys = jax.random.split(jax.random.key(seed), seeds)
    t0 = time.perf_counter()
    rows = [_per_budget(int(n), keys, task, params, basis, config, n_starts, cap, box,
                        learner.sample) for n in budgets]
    steps = np.stack([r[0] for r in rows], 1)                  # [seeds, budgets]
    ref = evaluate(jax.random.key(seed), task, params, learner.pump, None, n_starts, cap=cap)
    mean, ci = _summarise(steps)
    return {
        "task": learner.title,
        "samples": learner.samples,
        "budgets": list(map(int, budgets)),
        "mean_steps": mean.tolist(),
        "ci95": ci.tolist(),
        "steps_per_seed": steps.T.tolist(),
        # solved: the greedy policy reaches the goal from every start within the cap
        "fraction_solved": [float((r[1] < cap).mean()) for r in rows],
        "mean_goal_samples": [float(r[4].mean()) for r in rows],
        "mean_iterations": [float(r[2].mean()) for r in rows],
        "fraction_converged": [float(r[3].mean()) for r in rows],
        "pump_policy_mean_steps": float(np.asarray(ref.steps).mean()),
        "repetitions": int(seeds), "seed": int(seed),
        "development_seeds": list(learner.development_seeds),
        "n_starts": int(n_starts), "cap": int(cap),
        "basis": learner.basis_label.format(per_dim),
        "gamma": config.gamma, "ridge": config.ridge, "max_iterations": config.max_iterations,
        "time_s": time.perf_counter() - t0,
    }


def _print(res: dict) -> None:
    """The budget curve of one `run_goal` result, as the CLI prints it."""
    print(f"LSPI on {res['task']}, random samples {res['samples']} "
          f"({res['repetitions']} seeds, {res['n_starts']} starts, cap {res['cap']}, "
          f"{res['basis']}, {res['time_s']:.0f} s)")
    print("  samples  mean steps  95% CI  solved  goal samples  per seed")
    for i, n in enumerate(res["budgets"]):
        per = " ".join(f"{v:.0f}" for v in res["steps_per_seed"][i])
        print(f" {n:8d} {res['mean_steps'][i]:10.0f} {res['ci95'][i]:7.0f} "
              f"{100 * res['fraction_solved'][i]:6.0f}% "
              f"{res['mean_goal_samples'][i]:12.0f}  {per}")
    print(f" hand-written pumping policy: {res['pump_policy_mean_steps']:.0f} steps")


def goal_job(learner: GoalLearner, also: tuple = ()) -> Callable[[Any], dict]:
    """The CLI job `rbmtransfer validate <name> [--seeds N] [--out DIR] [--json]` of a
    learner; it writes `<out>/validate_<name>.json`.

    `also`: more `GoalLearner`s run on the same seeds after it (another sampler for the same
    task, say); their results go under `res["also"][their name]`.
    """
    def run(seeds: int) -> dict:
        res = run_goal(learner, seeds)
        if also:
            res["also"] = {extra.name: run_goal(extra, seeds) for extra in also}
        return res

    def job(args) -> dict:
        res, out = _run_stage(args, learner.name, 6, run,
                              learner.title + ", {} seeds per budget (compiles first)")
        _write(res, out, f"validate_{learner.name}")
        if not (args.quiet or args.json):
            for r in (res, *res.get("also", {}).values()):
                _print(r)
        return res
    job.__doc__ = f"CLI: `rbmtransfer validate {learner.name}` (`goal_job`)."
    return job
