"""Pieces every task shares: `make_task` (the generic step), the uniform box reset, angles."""
from typing import Callable

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _prng
from rbmtransfer._checks import check_actions, check_array, check_key, check_params, check_positive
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

    Args:
        key: PRNG key (typed, or a legacy uint32[2] one: the same draw for the same data).
        params: the task's params (`reset_low`, `reset_high` [state_dim]).

    Returns:
        `(TaskState(s [state_dim] float32, t = 0), obs = s)`.
    """
    key = check_key("key", key)
    low = jnp.asarray(params.reset_low, jnp.float32)
    high = jnp.asarray(params.reset_high, jnp.float32)
    chex.assert_rank([low, high], 1)
    s = _prng.uniform(key, low.shape, low, high)
    return TaskState(s=s, t=jnp.zeros((), jnp.int32)), s


def make_task(name: str, state_dim: int, dynamics: Callable, reward: Callable,
              terminated: Callable, reset: Callable = uniform_reset) -> Task:
    """Builds a task from its physics: `step` is dynamics, then reward, termination, horizon.

    This is how the built-in tasks are made, and how a user brings their own: any object
    with the `Task` fields works everywhere a task is taken (samplers, solvers, `transfer`),
    `make_task` only saves writing `step`. All functions are for one unbatched environment
    (batch with `jax.vmap`) and must be traceable; `params` is the user's own pytree
    (NamedTuple, dataclass) with at least `action_values` ([num_actions] float, the
    physical value of each action index, used in the triplets `[s, action_value, s']`) and
    `max_steps` (the horizon), plus `reset_low`/`reset_high` ([state_dim] corners of the
    start box) for the default `uniform_reset`.

    Args:
        name: the task's name (for messages and results).
        state_dim: d, the size of the state vector `s` (which is also the observation).
        dynamics: `dynamics(key, s_tm1 [d], a_tm1 [] int, params) -> s_t [d]` float32.
        reward: `reward(s_tm1 [d], a_tm1 [] int, s_t [d], params) -> r_t []` float32.
        terminated: `terminated(s_t [d], params) -> []` bool (failure or goal, never the
          horizon).
        reset: `reset(key, params) -> (TaskState, obs [d])` (default: `uniform_reset`).

    Returns:
        A `Task`. Its `step(key, state, a_tm1, params)` returns `(state_t, obs_t, r_t,
        terminated_t, truncated_t)` and never resets: `s_t` is always the true next state.
        `truncated_t` is True only when the horizon `params.max_steps` is reached at a
        non-terminal `s_t`, so exactly one of the two flags says why an episode ended
        (gymnasium's TimeLimit would set both; the solvers only look at `terminated_t` to
        stop bootstrapping, so nothing is lost). `step` takes a typed or a legacy uint32[2]
        key and hands `dynamics` the typed one.

    Raises:
        ValueError: (from `step`) a bad key, params without `action_values` or
          `max_steps`, a state of the wrong shape or, for a concrete (not traced) action
          index, one outside `[0, len(params.action_values))` (JAX indexing would silently
          clamp it); under `jit`/`vmap` only ranks and shapes are checked, so the compiled
          step costs nothing extra.

    A point mass on a line, pushed left or right, that fails when it leaves [-1, 1]:

    >>> from typing import NamedTuple
    >>> import jax, jax.numpy as jnp
    >>> from rbmtransfer.tasks import make_task, random_transitions
    >>> class PointParams(NamedTuple):
    ...     action_values: jax.Array = jnp.array([-1.0, 1.0])  # force of actions 0 and 1
    ...     max_steps: int = 100
    ...     reset_low: jax.Array = jnp.array([-0.1, 0.0])      # [x, v] start box
    ...     reset_high: jax.Array = jnp.array([0.1, 0.0])
    >>> def dynamics(key, s, a, params):
    ...     v = s[1] + 0.05 * params.action_values[a]
    ...     return jnp.stack([s[0] + 0.05 * v, v])
    >>> point = make_task("point", 2, dynamics,
    ...                   reward=lambda s, a, s_t, params: -jnp.abs(s_t[0]),
    ...                   terminated=lambda s_t, params: jnp.abs(s_t[0]) > 1.0)
    >>> tr = random_transitions(jax.random.key(0), point, PointParams(), 64)
    >>> tr.s_t.shape, tr.r_t.dtype
    ((64, 2), dtype('float32'))
    """
    check_positive("state_dim", state_dim, integer=True)
    for arg, fn in (("dynamics", dynamics), ("reward", reward), ("terminated", terminated),
                    ("reset", reset)):
        if not callable(fn):
            raise ValueError(f"{arg} must be callable, got {type(fn).__name__}")

    def step(key, state: TaskState, a_tm1, params):
        key = check_key("key", key)  # the user's dynamics always sees a typed key
        num_actions = check_params("params", params)
        check_array("state.s", state.s, shape=(state_dim,), finite=False)
        if not isinstance(a_tm1, jax.core.Tracer):
            check_actions("action", a_tm1, num_actions)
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
