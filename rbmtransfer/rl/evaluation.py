"""Greedy-policy evaluation: rollouts from many start states at once, until failure or a cap.

Rollouts use the task's pure `dynamics`, `reward` and `terminated` (never `step`), so the
task's own horizon `params.max_steps` plays no part: an episode runs until `terminated` or
`cap` steps. `steps` counts the actions taken, including the one that terminated the episode
(gymnasium's episode length); a policy that never fails scores `cap`. For a balancing task
this is L&P's "balancing steps"; for Mountain Car it is the steps to the goal.
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _runtime
from rbmtransfer._checks import check_array, check_positive
from rbmtransfer._types import Task

Array = jax.Array


class EvalResult(NamedTuple):
    """Per-start results of `evaluate` (each [n_starts]).

    Attributes:
        steps: int32 steps until termination (inclusive) or `cap`.
        returns: float32 undiscounted sum of rewards over those steps.
        discounted_returns: float32 sum of `gamma^t r_t` over those steps.
    """
    steps: Array
    returns: Array
    discounted_returns: Array


def evaluate(key: Array, task: Task, params, policy: Callable[[Any, Array], Array],
             policy_params: Any, n_starts: int, cap: int = 3000, starts: Array | None = None,
             gamma: float = 0.95) -> EvalResult:
    """Runs `policy` from `n_starts` start states in parallel until termination or `cap`.

    Jitted with `task`, `policy`, `n_starts` and `cap` static and `policy_params`, `params`,
    `starts` and `gamma` traced: evaluating other weights (another seed's, the next
    iteration's) reuses the compiled program. Inside a caller's jit/vmap it is inlined. The
    loop is a `lax.while_loop` that stops as soon as every rollout has terminated.

    Args:
        key: PRNG key (start states and the dynamics' noise).
        task: a task (`rbmtransfer.tasks.make` or `make_task`).
        params: the task's params.
        policy: `policy(policy_params, s [state_dim]) -> [] int` action index, hashable
          (e.g. `rbmtransfer.rl.greedy_policy(basis, num_actions)`).
        policy_params: the policy's parameters (a pytree, e.g. LSPI weights), or None.
        n_starts: number of rollouts.
        cap: step limit per rollout.
        starts: optional [n_starts, state_dim] start states (default: `task.reset` draws).
        gamma: discount of `discounted_returns` (0.95, the paper's).

    Returns:
        `EvalResult`.

    Raises:
        ValueError: (before anything runs) a bad key, task, policy, `n_starts` or `cap`, or
          `starts` of the wrong shape or (when concrete) non-finite.

    >>> from rbmtransfer.tasks import make
    >>> task, params = make("cartpole")
    >>> push_right = lambda _, s: jnp.int32(2)
    >>> res = evaluate(jax.random.key(0), task, params, push_right, None, 4, cap=100)
    >>> bool((res.steps < 100).all())   # always pushing right fails quickly
    True
    """
    key = _checks.check_key("key", key)
    _checks.check_task("task", task)
    _checks.num_actions_of("params", params)
    _checks.check_policy("policy", policy)
    check_positive("n_starts", n_starts, integer=True)
    check_positive("cap", cap, integer=True)
    _checks.check_in_range("gamma", gamma, 0.0, 1.0)
    if starts is not None:
        starts = jnp.asarray(check_array("starts", starts, shape=(n_starts, task.state_dim)),
                             jnp.float32)
    return _evaluate(key, task, params, policy, policy_params, n_starts, cap, starts, gamma)


@functools.partial(_runtime.jit, static_argnames=("task", "policy", "n_starts", "cap"))
def _evaluate(key, task: Task, params, policy, policy_params, n_starts: int, cap: int,
              starts, gamma) -> EvalResult:
    k_reset, k_run = jax.random.split(key)
    if starts is None:
        states, _ = jax.vmap(task.reset, in_axes=(0, None))(
            jax.random.split(k_reset, n_starts), params)
        s0 = states.s
    else:
        s0 = starts
    chex.assert_shape(s0, (n_starts, task.state_dim))
    gamma = jnp.asarray(gamma, jnp.float32)
    dyn = jax.vmap(task.dynamics, in_axes=(0, 0, 0, None))
    rew = jax.vmap(task.reward, in_axes=(0, 0, 0, None))
    term = jax.vmap(task.terminated, in_axes=(0, None))
    act = jax.vmap(policy, in_axes=(None, 0))

    def cond(carry):
        t, _, alive, *_ = carry
        return jnp.logical_and(t < cap, jnp.any(alive))

    def body(carry):
        t, s, alive, steps, ret, disc, discount, k = carry
        k, k_step = jax.random.split(k)
        a = act(policy_params, s).astype(jnp.int32)
        s_t = dyn(jax.random.split(k_step, n_starts), s, a, params)
        r_t = rew(s, a, s_t, params).astype(jnp.float32)
        done = term(s_t, params)
        live = alive.astype(jnp.float32)
        steps = steps + alive.astype(jnp.int32)
        ret = ret + live * r_t
        disc = disc + live * discount * r_t
        s = jnp.where(alive[:, None], s_t, s)     # freeze finished rollouts
        return (t + 1, s, alive & ~done, steps, ret, disc, discount * gamma, k)

    zeros_f = jnp.zeros((n_starts,), jnp.float32)
    init = (jnp.zeros((), jnp.int32), s0, jnp.ones((n_starts,), bool),
            jnp.zeros((n_starts,), jnp.int32), zeros_f, zeros_f, jnp.ones((), jnp.float32),
            k_run)
    _, _, _, steps, ret, disc, _, _ = jax.lax.while_loop(cond, body, init)
    return EvalResult(steps=steps, returns=ret, discounted_returns=disc)
