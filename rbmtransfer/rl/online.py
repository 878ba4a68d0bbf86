"""Online LSPI: alternate collecting real samples in the target task and re-solving.

The learner of the paper's section 5 comparison "time to reach near-optimal behaviour": LSPI
(`rbmtransfer.rl.lspi`) on a growing, fixed-size padded buffer, with greedy evaluation
(`rbmtransfer.rl.evaluation`) after every solve.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import _checks
from rbmtransfer._checks import check_positive
from rbmtransfer._types import Transitions
from rbmtransfer.rl.basis import Basis
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import LSPIConfig, check_basis, check_config, lspi
from rbmtransfer.rl.policy import greedy_policy

Array = jax.Array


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
                initial: tuple[Transitions, Array] | None = None, *, num_rounds: int = 10,
                samples_per_round: int = 1000, num_envs: int = 10,
                explore_epsilon: float = 0.1, n_eval_starts: int = 20, eval_cap: int = 3000,
                warm_start: bool = True,
                explore_uniform_until_data: bool = False) -> OnlineLSPIResult:
    """LSPI that alternates collecting real target samples and re-solving (paper section 5).

    Round 0 solves on the `initial` batch alone (e.g. transferred samples; none gives the
    greedy policy of zero weights). Each of the `num_rounds` rounds then runs the current
    epsilon-greedy policy for `samples_per_round` steps in `num_envs` environments (kept
    running across rounds, reset on termination or the task horizon), appends the samples to
    a fixed-size padded buffer (`len(initial) + num_rounds * samples_per_round` rows, masked,
    so nothing recompiles as it fills), re-solves LSPI (warm-started from the last weights)
    and evaluates the greedy policy from `n_eval_starts` starts. The curve `mean_steps` against
    `samples_used` gives the paper's "time to reach near-optimal behaviour" in real samples.

    Traceable: wrap in `jax.jit` (task, basis and the sizes static; the config's numbers may
    be traced) and vmap over keys or initial batches.

    Args:
        key: PRNG key.
        task: the target `Task`.
        params: its params.
        basis: state basis (k features).
        config: `LSPIConfig`.
        initial: optional `(Transitions [n0, ...], mask [n0])`.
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

    Returns:
        `OnlineLSPIResult`.

    Raises:
        ValueError: (before anything is traced) bad sizes or rates, an `initial` batch that
          does not fit the task, or a basis that does not fit its states (see `lspi`).
    """
    key = _checks.check_key("key", key)
    _checks.check_task("task", task)
    _checks.check_params("params", params)
    check_config(config)
    check_basis(basis, task.state_dim)
    _checks.check_nonnegative_int("num_rounds", num_rounds)
    for name, value in (("samples_per_round", samples_per_round), ("num_envs", num_envs),
                        ("n_eval_starts", n_eval_starts), ("eval_cap", eval_cap)):
        check_positive(name, value, integer=True)
    _checks.check_in_range("explore_epsilon", explore_epsilon, 0.0, 1.0)
    if initial is not None:
        if not (isinstance(initial, tuple) and len(initial) == 2
                and isinstance(initial[0], Transitions)):
            raise ValueError("initial must be a (Transitions, mask) pair or None")
        _checks.check_transitions("initial", initial[0], state_dim=task.state_dim,
                                    num_actions=int(jnp.shape(params.action_values)[0]),
                                    mask=initial[1])
    elif num_rounds == 0:
        raise ValueError("num_rounds must be positive when there is no initial batch "
                         "(there would be no samples at all)")
    if samples_per_round % num_envs:
        raise ValueError(f"samples_per_round ({samples_per_round}) must be a multiple of "
                         f"num_envs ({num_envs})")
    num_actions = int(jnp.shape(params.action_values)[0])
    d = task.state_dim
    steps_per_env = samples_per_round // num_envs
    if initial is None:
        init_tr = Transitions(jnp.zeros((0, d)), jnp.zeros((0,), jnp.int32), jnp.zeros((0,)),
                              jnp.zeros((0, d)), jnp.zeros((0,), bool), jnp.zeros((0,), bool))
        init_mask = jnp.zeros((0,), bool)
    else:
        init_tr, init_mask = initial
    n0 = init_tr.a_tm1.shape[0]
    capacity = n0 + num_rounds * samples_per_round
    pad = lambda x, dtype: jnp.concatenate(
        [jnp.asarray(x, dtype), jnp.zeros((capacity - n0,) + x.shape[1:], dtype)])
    buffer = Transitions(pad(init_tr.s_tm1, jnp.float32), pad(init_tr.a_tm1, jnp.int32),
                         pad(init_tr.r_t, jnp.float32), pad(init_tr.s_t, jnp.float32),
                         pad(init_tr.terminated_t, bool), pad(init_tr.truncated_t, bool))
    mask = pad(init_mask, bool)
    size = num_actions * basis.num_features
    policy = greedy_policy(basis, num_actions)

    def solve_and_eval(buffer, mask, w, k_eval):
        res = lspi(buffer, basis, num_actions, config, mask=mask,
                   init_weights=w if warm_start else None)
        ev = evaluate(k_eval, task, params, policy, res.weights, n_eval_starts, cap=eval_cap,
                      gamma=config.gamma)
        return res, ev.steps.astype(jnp.float32).mean()

    k_reset, k0, k_rounds = jax.random.split(key, 3)
    env, _ = jax.vmap(task.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)
    res0, steps0 = solve_and_eval(buffer, mask, jnp.zeros((size,), jnp.float32), k0)
    vstep = jax.vmap(task.step, in_axes=(0, 0, 0, None))
    vreset = jax.vmap(task.reset, in_axes=(0, None))

    def collect(env, w, epsilon, key):
        def body(env, k):
            k_a, k_e, k_s, k_r = jax.random.split(k, 4)
            greedy = jax.vmap(policy, in_axes=(None, 0))(w, env.s)
            rand = jax.random.randint(k_a, (num_envs,), 0, num_actions)
            explore = jax.random.uniform(k_e, (num_envs,)) < epsilon
            a = jnp.where(explore, rand, greedy).astype(jnp.int32)
            env_t, s_t, r_t, term, trunc = vstep(jax.random.split(k_s, num_envs), env, a, params)
            fresh, _ = vreset(jax.random.split(k_r, num_envs), params)
            done = term | trunc
            nxt = jax.tree.map(lambda f, x: jnp.where(
                done.reshape(done.shape + (1,) * (x.ndim - 1)), f, x), fresh, env_t)
            return nxt, Transitions(env.s, a, r_t.astype(jnp.float32), s_t, term, trunc)

        env, tr = jax.lax.scan(body, env, jax.random.split(key, steps_per_env))
        return env, jax.tree.map(lambda x: x.reshape((samples_per_round,) + x.shape[2:]), tr)

    def round_(carry, inp):
        env, buffer, mask, w = carry
        r, k = inp
        k_c, k_e = jax.random.split(k)
        epsilon = explore_epsilon
        if explore_uniform_until_data:
            epsilon = jnp.where(jnp.any(mask), explore_epsilon, 1.0)
        env, new = collect(env, w, epsilon, k_c)
        start = n0 + r * samples_per_round
        buffer = jax.tree.map(
            lambda b, x: jax.lax.dynamic_update_slice_in_dim(b, x.astype(b.dtype), start, 0),
            buffer, new)
        mask = jax.lax.dynamic_update_slice_in_dim(
            mask, jnp.ones((samples_per_round,), bool), start, 0)
        res, steps = solve_and_eval(buffer, mask, w, k_e)
        out = (start + samples_per_round - n0, steps, res.iterations, res.converged)
        return (env, buffer, mask, res.weights), out

    (_, _, _, w), (used, steps, iters, conv) = jax.lax.scan(
        round_, (env, buffer, mask, res0.weights),
        (jnp.arange(num_rounds), jax.random.split(k_rounds, num_rounds)))
    cat = lambda a, b: jnp.concatenate([jnp.asarray(a)[None].astype(b.dtype), b])
    return OnlineLSPIResult(weights=w, samples_used=cat(0, used.astype(jnp.int32)),
                            mean_steps=cat(steps0, steps), iterations=cat(res0.iterations, iters),
                            converged=cat(res0.converged, conv))
