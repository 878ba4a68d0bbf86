"""External checks of the RL solvers: `rbmtransfer validate lspi` (Lagoudakis & Parr's
inverted-pendulum study) and `validate sarsa` (the paper's two source policies). Both write
their result JSON with `_write`, which adds the process's `environment`."""
from __future__ import annotations

import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime
from rbmtransfer.environment import environment_info
from rbmtransfer.jobs import progress
from rbmtransfer.jobs.progress import heartbeat
from rbmtransfer.rl.basis import lp_pendulum_basis
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import LSPIConfig, lspi
from rbmtransfer.rl.policy import greedy_policy
from rbmtransfer.rl.sarsa import source_setup, train_source
from rbmtransfer.sweep import summarise
from rbmtransfer.tasks import make, random_episodes

EPISODES = (50, 100, 200, 400, 700, 1000)
PUBLISHED_MEAN_STEPS_1000 = 2850.0
LP_RIDGE = 1e-8
LP_MAX_LEN = 50
# The validated L&P learner (L&P's discount; the library's default iteration cap).
LP_CONFIG = LSPIConfig(gamma=0.95, ridge=LP_RIDGE, solver="qr")
DEFAULT_OUT = os.path.join("experiments", "results")


def _summarise(x: np.ndarray):
    mean, ci = summarise(x, axis=0)
    return np.atleast_1d(mean), np.atleast_1d(ci)


def _out_dir(args) -> str:
    out = getattr(args, "out", None) or DEFAULT_OUT
    os.makedirs(out, exist_ok=True)
    return out


def _write(res: dict, out: str, name: str) -> None:
    """Writes `res`, with its `environment` added (so `--json` prints it too), to
    `<out>/<name>.json`."""
    res["environment"] = environment_info()
    with open(os.path.join(out, f"{name}.json"), "w") as f:
        json.dump(res, f, indent=1)


def run_lspi(seeds: int = 20, n_starts: int = 100, cap: int = 3000, seed: int = 0,
             episodes=EPISODES, ridge: float = LP_RIDGE) -> dict:
    """The L&P pendulum study; returns per-size means, 95% intervals and per-run details."""
    task, params = make("lp_pendulum")
    basis = lp_pendulum_basis()
    num_actions = int(params.action_values.shape[0])
    config = LP_CONFIG._replace(ridge=ridge)
    sizes = jnp.asarray(episodes, jnp.int32)
    largest = int(max(episodes))

    def repetition(key):
        k_data, k_eval = jax.random.split(key)
        tr, mask = random_episodes(k_data, task, params, largest, LP_MAX_LEN)
        rows = jnp.arange(largest * LP_MAX_LEN)

        def one(n):
            m = mask & (rows < n * LP_MAX_LEN)
            res = lspi(tr, basis, num_actions, config, mask=m)
            ev = evaluate(k_eval, task, params, greedy_policy(basis, num_actions),
                          res.weights, n_starts, cap=cap)
            return ev.steps.mean(), res.iterations, res.converged, m.sum()

        return jax.vmap(one)(sizes)

    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.key(seed), seeds)
    steps, iters, conv, n_samples = map(
        np.asarray, jax.block_until_ready(_runtime.jit(jax.vmap(repetition))(keys)))
    elapsed = time.perf_counter() - t0
    mean, ci = _summarise(steps)
    return {
        "episodes": list(map(int, episodes)),
        "mean_steps": mean.tolist(),
        "ci95": ci.tolist(),
        "median_steps": np.median(steps, 0).tolist(),
        "min_steps": steps.min(0).tolist(),
        "fraction_at_cap": (steps >= cap - 0.5).mean(0).tolist(),
        "mean_samples": n_samples.mean(0).tolist(),
        "mean_iterations": iters.mean(0).tolist(),
        "fraction_converged": conv.mean(0).tolist(),
        "published_mean_steps_1000": PUBLISHED_MEAN_STEPS_1000,
        "target_mean_steps_1000": 2500.0,
        "passed": bool(mean[list(episodes).index(1000)] >= 2500.0) if 1000 in episodes else None,
        "repetitions": int(seeds),
        "n_starts": int(n_starts),
        "cap": int(cap),
        "ridge": float(ridge),
        "solver": "qr",
        "time_s": elapsed,
    }


def _plot_lspi(res: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.errorbar(res["episodes"], res["mean_steps"], yerr=res["ci95"], marker="o", capsize=3,
                label=f"rbmtransfer LSPI (mean of {res['repetitions']}, 95% CI)")
    ax.plot(res["episodes"], res["median_steps"], ls=":", marker=".", label="median")
    ax.scatter([1000], [res["published_mean_steps_1000"]], marker="*", s=120, c="k",
               zorder=5, label="Lagoudakis & Parr 2003 (~2850)")
    ax.axhline(res["cap"], color="grey", lw=0.8, ls="--")
    ax.set_xlabel("training episodes (random actions)")
    ax.set_ylabel("balancing steps (cap %d)" % res["cap"])
    ax.set_title("LSPI on the L&P inverted pendulum")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _run_stage(args, name: str, default_seeds: int, run, stage: str) -> tuple[dict, str]:
    """The shared start of a validate job: `--seeds` checked (default `default_seeds`), `run`
    under a one-stage bar named by `stage` (formatted with the seed count); returns
    `(result, output folder)`."""
    seeds = getattr(args, "seeds", None) or default_seeds
    if seeds < 2:
        raise ValueError(f"--seeds must be at least 2 for a 95% interval, got {seeds}")
    stages = progress.bar(f"validate {name}", 1, not (args.quiet or args.json), unit="stage")
    with heartbeat(stages, stage.format(seeds)):
        res = run(seeds=seeds)
    stages.update(1)
    stages.close()
    return res, _out_dir(args)


def lspi_job(args) -> dict:
    """CLI: `rbmtransfer validate lspi [--seeds N] [--out DIR] [--json]`.

    Reproduces Lagoudakis & Parr's (JMLR 2003, section 9.2) inverted-pendulum study:
    training sets of {50, 100, 200, 400, 700, 1000} random-action episodes (the largest set is
    drawn once per repetition, padded to 50 steps per episode, and the smaller sets are masks over
    it, so one compile serves every size), one LSPI solve per set (the paper's basis: a constant
    and 9 RBFs per action), each greedy policy evaluated from 100 starts near upright with a
    3000-step cap; all repetitions and sizes run as one vmapped jit. Published: about 2850 mean
    balancing steps at 1000 episodes. The ridge here is 1e-8 (not the library default 1e-3):
    this task's Q-values differ between actions only by a few thousandths along nearly collinear
    RBF directions, and a ridge of 1e-6 or more visibly biases the policies (measured: mean
    ~2400 at 1000 episodes with 1e-6), whereas Cart-Pole with the experiments' basis prefers
    1e-4..1e-3. At this ridge the normal equations lose the small eigenvalues in float32, so
    the study uses `solver="qr"` (measured to match float64 LSPI run by run at ridge 1e-7).
    """
    res, out = _run_stage(args, "lspi", 20, run_lspi,
                          "L&P pendulum, {} repetitions (compiles first)")
    png = os.path.join(out, "validate_lspi.png")
    try:
        _plot_lspi(res, png)
        res["plot"] = png
    except ImportError:                                 # matplotlib is an optional extra
        res["plot"] = None
    _write(res, out, "validate_lspi")
    if not (args.quiet or args.json):
        print(f"LSPI on the Lagoudakis & Parr pendulum ({res['repetitions']} repetitions, "
              f"{res['n_starts']} starts, cap {res['cap']}, ridge {res['ridge']:g}, "
              f"{res['time_s']:.0f} s)")
        print(" episodes  samples  mean steps  95% CI   median  at cap  iterations")
        for i, n in enumerate(res["episodes"]):
            print(f" {n:8d} {res['mean_samples'][i]:8.0f} {res['mean_steps'][i]:10.0f} "
                  f"{res['ci95'][i]:8.0f} {res['median_steps'][i]:8.0f} "
                  f"{100 * res['fraction_at_cap'][i]:6.0f}% {res['mean_iterations'][i]:8.1f}")
        print(f" published (L&P 2003): ~{res['published_mean_steps_1000']:.0f} at 1000 episodes;"
              f" target >= 2500: {'PASS' if res['passed'] else 'FAIL'}")
        if res["plot"]:
            print(f" plot: {res['plot']}")
    return res


def run_sarsa(seeds: int = 8, n_starts: int = 100, seed: int = 0) -> dict:
    """Trains and evaluates both source policies over `seeds` seeds."""
    out = {"seeds": int(seeds), "n_starts": int(n_starts), "episodes_trained": {}}
    for name in ("pendulum", "mountain_car"):
        setup = source_setup(name)
        task, params = make(setup.task_name, setup.preset)

        def run(key, name=name, setup=setup, task=task, params=params):
            k_train, k_eval = jax.random.split(key)
            w, hist = train_source(k_train, name)
            policy = greedy_policy(setup.features, int(params.action_values.shape[0]))
            ev = evaluate(k_eval, task, params, policy, w, n_starts, cap=1000)
            return ev.steps, ev.returns, hist.steps

        t0 = time.perf_counter()
        keys = jax.random.split(jax.random.key(seed), seeds)
        steps, returns, train_steps = map(
            np.asarray, jax.block_until_ready(_runtime.jit(jax.vmap(run))(keys)))
        elapsed = time.perf_counter() - t0
        out["episodes_trained"][name] = setup.config.num_episodes
        out[f"{name}_time_s"] = elapsed
        out[f"{name}_training_steps_per_seed"] = train_steps.sum(1).tolist()
        if name == "pendulum":
            # reward +1 when |theta| < pi/12 else -1, never terminates: fraction from returns
            frac = ((returns / steps + 1.0) / 2.0).mean(1)
            mean, ci = _summarise(frac)
            out.update(pendulum_upright_fraction=float(mean[0]),
                       pendulum_upright_fraction_ci95=float(ci[0]),
                       pendulum_upright_fraction_per_seed=frac.tolist(),
                       pendulum_upright_fraction_min_episode=float(
                           ((returns / steps + 1.0) / 2.0).min()),
                       pendulum_passed=bool(frac.min() >= 0.95))
        else:
            per_seed = steps.mean(1)
            mean, ci = _summarise(per_seed)
            out.update(mountain_car_mean_steps_to_goal=float(mean[0]),
                       mountain_car_mean_steps_to_goal_ci95=float(ci[0]),
                       mountain_car_steps_per_seed=per_seed.tolist(),
                       mountain_car_reached_goal_fraction=float((steps < 1000).mean()),
                       mountain_car_passed=bool(per_seed.max() <= 150.0))
    return out


def sarsa_job(args) -> dict:
    """CLI: `rbmtransfer validate sarsa [--seeds N] [--json]`.

    Trains the paper's two source policies with the validated defaults of
    `rbmtransfer.rl.sarsa.SOURCE_SETUPS` over several seeds and evaluates their greedy policies:
    the pendulum's fraction of steps with |theta| < pi/12 over 1000-step episodes from the task's
    random starts (target >= 0.95), and Mountain Car's mean steps to the goal from the standard
    starts (target <= 150).
    """
    res, out = _run_stage(args, "sarsa", 8, run_sarsa, "pendulum and mountain car, {} seeds each")
    _write(res, out, "validate_sarsa")
    if not (args.quiet or args.json):
        ep = res["episodes_trained"]
        print(f"SARSA(lambda) source policies ({res['seeds']} seeds, {res['n_starts']} starts)")
        print(f" pendulum ({ep['pendulum']} episodes): upright fraction "
              f"{res['pendulum_upright_fraction']:.3f} +- "
              f"{res['pendulum_upright_fraction_ci95']:.3f}"
              f" (worst seed {min(res['pendulum_upright_fraction_per_seed']):.3f}; "
              f"target >= 0.95: {'PASS' if res['pendulum_passed'] else 'FAIL'})")
        print(f" mountain car ({ep['mountain_car']} episodes): steps to goal "
              f"{res['mountain_car_mean_steps_to_goal']:.1f} +- "
              f"{res['mountain_car_mean_steps_to_goal_ci95']:.1f} (worst seed "
              f"{max(res['mountain_car_steps_per_seed']):.1f}; target <= 150: "
              f"{'PASS' if res['mountain_car_passed'] else 'FAIL'})")
    return res

