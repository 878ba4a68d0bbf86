"""Online LSPI: alternate collecting real samples in the target task and re-solving.

The learner of the paper's section 5 comparison "time to reach near-optimal behaviour": LSPI
(`rbmtransfer.rl.lspi`) on a growing, fixed-size padded buffer, with greedy evaluation
(`rbmtransfer.rl.evaluation`) after every solve.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import _checks
from rbmtransfer._config import check_given, count, field, flag, in_range, positive_int, record
from rbmtransfer._types import Transitions
from rbmtransfer.rl.basis import Basis
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import LSPIConfig, check_basis, check_config, lspi
from rbmtransfer.rl.policy import greedy_policy

Array = jax.Array


@record
class OnlineLSPIConfig:
    """The online learner's settings (`online_lspi`; the LSPI solves' own are its
    `LSPIConfig`): a pytree whose number (`explore_epsilon`) may be traced; the sizes and
    flags are its static structure.

    Attributes:
        num_rounds: collection rounds.
        samples_per_round: real samples per round (a multiple of `num_envs`).
        num_envs: parallel environments collecting.
        explore_epsilon: exploration rate of the collecting policy.
        n_eval_starts: greedy evaluation rollouts per solve.
        eval_cap: step cap of each evaluation rollout.
        warm_start: start each solve from the previous weights.
        explore_uniform_until_data: collect with uniformly random actions while the buffer
          holds no sample (an empty or all-masked `initial` batch before the first round).
          The greedy policy of zero weights is "always action 0", so without this a learner
          starting from nothing spends its first round pushing one way.
    """
    num_rounds: int = field(10, count, static=True)
    samples_per_round: int = field(1000, positive_int, static=True)
    num_envs: int = field(10, positive_int, static=True)
    explore_epsilon: float = field(0.1, in_range(0.0, 1.0))
    n_eval_starts: int = field(20, positive_int, static=True)
    eval_cap: int = field(3000, positive_int, static=True)
    warm_start: bool = field(True, flag, static=True)
    explore_uniform_until_data: bool = field(False, flag, static=True)

    def __post_check__(self, label) -> None:
        if self.samples_per_round % self.num_envs:
            raise ValueError(f"{label('samples_per_round')} ({self.samples_per_round}) must be "
                             f"a multiple of {label('num_envs')} ({self.num_envs})")


class OnlineLSPIResult(NamedTuple):
    """Learning curve of `online_lspi` (index 0 = the solve on the initial batch alone).

    Attributes:
        weights: [num_actions * k] weights after the last round.
        samples_used: [num_rounds + 1] int32 real target samples collected so far (the
          initial batch is not counted: it is transferred or otherwise given).
        mean_steps: [num_rounds + 1] float32 mean greedy control steps (until termination or
          `eval_cap`) after each solve.
        iterations: [num_rounds + 1] int32 LSPI iterations of each solve.
        converged: [num_rounds + 1] bool.
    """
    weights: Array
    samples_used: Array
    mean_steps: Array
    iterations: Array
    converged: Array


def online_lspi(key: Array, task, params, basis: Basis, config: LSPIConfig,
                initial: tuple[Transitions, Array] | None = None,
                online: OnlineLSPIConfig | None = None, **settings) -> OnlineLSPIResult:
    """LSPI that alternates collecting real target samples and re-solving (paper section 5).

    Round 0 solves on the `initial` batch alone (e.g. transferred samples; none gives the
    greedy policy of zero weights). Each of the `num_rounds` rounds then runs the current
    epsilon-greedy policy for `samples_per_round` steps in `num_envs` environments (kept
    running across rounds, reset on termination or the task horizon), appends the samples to
    a fixed-size padded buffer (`len(initial) + num_rounds * samples_per_round` rows, masked,
    so nothing recompiles as it fills), re-solves LSPI (warm-started from the last weights)
    and evaluates the greedy policy from `n_eval_starts` starts. The curve `mean_steps` against
    `samples_used` gives the paper's "time to reach near-optimal behaviour" in real samples.

    Traceable: wrap in `jax.jit` (task, basis and the sizes static; the configs' numbers may
    be traced) and vmap over keys or initial batches.

    Args:
        key: PRNG key.
        task: the target `Task`.
        params: its params.
        basis: state basis (k features).
        config: `LSPIConfig` of each solve.
        initial: optional `(Transitions [n0, ...], mask [n0])`.
        online: `OnlineLSPIConfig` (default `OnlineLSPIConfig()`).
        **settings: `OnlineLSPIConfig`'s fields as keywords instead of `online`
          (`num_rounds=2, num_envs=4`; the errors then name the bare keyword).

    Returns:
        `OnlineLSPIResult`.

    Raises:
        ValueError: (before anything is traced) bad sizes or rates, an `initial` batch that
          does not fit the task, or a basis that does not fit its states (see `lspi`).
    """
    key, online = _check(key, task, params, basis, config, initial, online, settings)
    num_actions = int(jnp.shape(params.action_values)[0])
    buffer, mask, n0 = _initial_buffer(initial, task.state_dim, online)
    size = num_actions * basis.num_features
    run = _Online(task, params, basis, config, online, num_actions,
                  greedy_policy(basis, num_actions), n0)
    k_reset, k0, k_rounds = jax.random.split(key, 3)
    env, _ = jax.vmap(task.reset, in_axes=(0, None))(
        jax.random.split(k_reset, online.num_envs), params)
    res0, steps0 = _solve_and_eval(run, buffer, mask, jnp.zeros((size,), jnp.float32), k0)
    (_, _, _, w), (used, steps, iters, conv) = jax.lax.scan(
        lambda carry, inp: _round(run, carry, inp), (env, buffer, mask, res0.weights),
        (jnp.arange(online.num_rounds), jax.random.split(k_rounds, online.num_rounds)))
    cat = lambda a, b: jnp.concatenate([jnp.asarray(a)[None].astype(b.dtype), b])
    return OnlineLSPIResult(weights=w, samples_used=cat(0, used.astype(jnp.int32)),
                            mean_steps=cat(steps0, steps), iterations=cat(res0.iterations, iters),
                            converged=cat(res0.converged, conv))


class _Online(NamedTuple):
    """What the rounds of one `online_lspi` close over."""
    task: Any
    params: Any
    basis: Basis
    config: LSPIConfig
    online: OnlineLSPIConfig
    num_actions: int
    policy: Any
    n0: int


def _check(key, task, params, basis, config, initial, online, settings):
    """`online_lspi`'s host checks; the key typed and the checked `OnlineLSPIConfig`."""
    key = _checks.check_key("key", key)
    _checks.check_task("task", task)
    _checks.check_params("params", params)
    check_config(config)
    check_basis(basis, task.state_dim)
    online = check_given(online, OnlineLSPIConfig, settings, "online", "online_lspi")
    if initial is not None:
        if not (isinstance(initial, tuple) and len(initial) == 2
                and isinstance(initial[0], Transitions)):
            raise ValueError("initial must be a (Transitions, mask) pair or None")
        _checks.check_transitions("initial", initial[0], state_dim=task.state_dim,
                                    num_actions=int(jnp.shape(params.action_values)[0]),
                                    mask=initial[1])
    elif online.num_rounds == 0:
        raise ValueError(f"{'' if settings else 'online.'}num_rounds must be positive when "
                         f"there is no initial batch (there would be no samples at all)")
    return key, online


def _initial_buffer(initial, d: int, online: OnlineLSPIConfig):
    """The fixed-size padded sample buffer with the `initial` batch first: `(buffer, mask,
    n0)`, `n0` the initial batch's length."""
    if initial is None:
        init_tr = Transitions(jnp.zeros((0, d)), jnp.zeros((0,), jnp.int32), jnp.zeros((0,)),
                              jnp.zeros((0, d)), jnp.zeros((0,), bool), jnp.zeros((0,), bool))
        init_mask = jnp.zeros((0,), bool)
    else:
        init_tr, init_mask = initial
    n0 = init_tr.a_tm1.shape[0]
    capacity = n0 + online.num_rounds * online.samples_per_round
    pad = lambda x, dtype: jnp.concatenate(
        [jnp.asarray(x, dtype), jnp.zeros((capacity - n0,) + x.shape[1:], dtype)])
    buffer = Transitions(pad(init_tr.s_tm1, jnp.float32), pad(init_tr.a_tm1, jnp.int32),
                         pad(init_tr.r_t, jnp.float32), pad(init_tr.s_t, jnp.float32),
                         pad(init_tr.terminated_t, bool), pad(init_tr.truncated_t, bool))
    return buffer, pad(init_mask, bool), n0


def _solve_and_eval(run: _Online, buffer, mask, w, k_eval):
    """LSPI on the buffer (warm-started from `w` when asked) and its greedy policy's mean
    evaluation steps."""
    res = lspi(buffer, run.basis, run.num_actions, run.config, mask=mask,
               init_weights=w if run.online.warm_start else None)
    ev = evaluate(k_eval, run.task, run.params, run.policy, res.weights,
                  run.online.n_eval_starts, cap=run.online.eval_cap, gamma=run.config.gamma)
    return res, ev.steps.astype(jnp.float32).mean()


def _collect(run: _Online, env, w, epsilon, key):
    """`samples_per_round` epsilon-greedy steps in the `num_envs` running environments (reset
    on termination or truncation): the environments after them and the steps' `Transitions`."""
    num_envs, num_actions, params = run.online.num_envs, run.num_actions, run.params
    vstep = jax.vmap(run.task.step, in_axes=(0, 0, 0, None))
    vreset = jax.vmap(run.task.reset, in_axes=(0, None))

    def body(env, k):
        k_a, k_e, k_s, k_r = jax.random.split(k, 4)
        greedy = jax.vmap(run.policy, in_axes=(None, 0))(w, env.s)
        rand = jax.random.randint(k_a, (num_envs,), 0, num_actions)
        explore = jax.random.uniform(k_e, (num_envs,)) < epsilon
        a = jnp.where(explore, rand, greedy).astype(jnp.int32)
        env_t, s_t, r_t, term, trunc = vstep(jax.random.split(k_s, num_envs), env, a, params)
        fresh, _ = vreset(jax.random.split(k_r, num_envs), params)
        done = term | trunc
        nxt = jax.tree.map(lambda f, x: jnp.where(
            done.reshape(done.shape + (1,) * (x.ndim - 1)), f, x), fresh, env_t)
        return nxt, Transitions(env.s, a, r_t.astype(jnp.float32), s_t, term, trunc)

    steps_per_env = run.online.samples_per_round // num_envs
    env, tr = jax.lax.scan(body, env, jax.random.split(key, steps_per_env))
    return env, jax.tree.map(
        lambda x: x.reshape((run.online.samples_per_round,) + x.shape[2:]), tr)


def _round(run: _Online, carry, inp):
    """One round (a `lax.scan` step): collect, append to the buffer, re-solve, evaluate."""
    env, buffer, mask, w = carry
    r, k = inp
    online = run.online
    k_c, k_e = jax.random.split(k)
    epsilon = online.explore_epsilon
    if online.explore_uniform_until_data:
        epsilon = jnp.where(jnp.any(mask), online.explore_epsilon, 1.0)
    env, new = _collect(run, env, w, epsilon, k_c)
    start = run.n0 + r * online.samples_per_round
    buffer = jax.tree.map(
        lambda b, x: jax.lax.dynamic_update_slice_in_dim(b, x.astype(b.dtype), start, 0),
        buffer, new)
    mask = jax.lax.dynamic_update_slice_in_dim(
        mask, jnp.ones((online.samples_per_round,), bool), start, 0)
    res, steps = _solve_and_eval(run, buffer, mask, w, k_e)
    out = (start + online.samples_per_round - run.n0, steps, res.iterations, res.converged)
    return (env, buffer, mask, res.weights), out
