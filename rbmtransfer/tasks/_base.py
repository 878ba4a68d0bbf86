"""Pieces every task shares: the uniform box reset, the generic step and angle wrapping."""
from typing import Callable

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _prng
from rbmtransfer._checks import check_actions, check_array
from rbmtransfer._types import Task, TaskState

Array = jax.Array


def angle_normalize(x: Array) -> Array:
    """Wraps an angle into [-pi, pi) (gymnasium's `angle_normalize`)."""
    return ((x + jnp.pi) % (2 * jnp.pi)) - jnp.pi


def uniform_reset(key: Array, params) -> tuple[TaskState, Array]:
    """Draws the start state uniformly in the box `[params.reset_low, params.reset_high]`.

    Every task resets this way, so widening the box (`params._replace(reset_low=...,
    reset_high=...)`) is how a user gets random samples that cover more of the state space.
    The numbers come from the fused threefry of `rbmtransfer._prng` (reproducible per
    key; several times cheaper than `jax.random.uniform` on CPU).

    Returns:
        `(TaskState(s [state_dim] float32, t = 0), obs = s)`.
    """
    low = jnp.asarray(params.reset_low, jnp.float32)
    high = jnp.asarray(params.reset_high, jnp.float32)
    chex.assert_rank([low, high], 1)
    s = _prng.uniform(key, low.shape, low, high)
    return TaskState(s=s, t=jnp.zeros((), jnp.int32)), s


def make_task(name: str, state_dim: int, dynamics: Callable, reward: Callable,
              terminated: Callable, reset: Callable = uniform_reset) -> Task:
    """Builds a `Task` whose `step` is dynamics, then reward, termination and the horizon.

    `step` never resets: `s_t` is always the true next state. `truncated_t` is True only when
    the horizon `params.max_steps` is reached at a non-terminal `s_t`, so exactly one of the
    two flags says why an episode ended (gymnasium's TimeLimit would set both; the solvers
    only look at `terminated_t` to stop bootstrapping, so nothing is lost).

    A concrete (not traced) action index outside `[0, len(params.action_values))` raises
    `ValueError` (JAX indexing would silently clamp it); under `jit`/`vmap` the index is a
    tracer and only its rank is checked, so the compiled step costs nothing extra.
    """

    def step(key, state: TaskState, a_tm1, params):
        check_array("state.s", state.s, shape=(state_dim,), finite=False)
        if not isinstance(a_tm1, jax.core.Tracer):
            check_actions("action", a_tm1, int(np.shape(params.action_values)[0]))
        chex.assert_rank([state.t, a_tm1], 0)
        s_t = dynamics(key, state.s, a_tm1, params)
        r_t = reward(state.s, a_tm1, s_t, params)
        terminated_t = terminated(s_t, params)
        t = state.t + 1
        truncated_t = jnp.logical_and(t >= params.max_steps, jnp.logical_not(terminated_t))
        return TaskState(s=s_t, t=t), s_t, r_t, terminated_t, truncated_t

    return Task(name=name, state_dim=state_dim, reset=reset, step=step, reward=reward,
                terminated=terminated, dynamics=dynamics)


def action_value(params, a_tm1: Array) -> Array:
    """The physical value (force, torque) of action index `a_tm1` ([] int) as float32."""
    chex.assert_rank(a_tm1, 0)
    return jnp.asarray(params.action_values, jnp.float32)[a_tm1]
