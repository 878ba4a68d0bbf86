"""The control tasks as pure JAX functions, their registry and the triplet encoding.

`make(name, preset)` returns `(task, params)`: `task` is a `Task` of pure functions (reset,
step, reward, terminated, dynamics), `params` the task's NamedTuple of constants. Every
task's params has `action_values` (the physical value of each action index) and `max_steps`
(the horizon); the built-in tasks' also have `reset_low`/`reset_high` (their start box).

Tasks are an open protocol: anything with the `Task` fields is a task (`check_task` looks at
the fields, not the type). `make_task` builds one from the user's own dynamics, reward and
termination; `from_gymnax` adapts a gymnax environment; `collect_transitions` and
`gymnasium_params` bring transitions of any gymnasium environment (see `gym_interop`).

>>> import jax
>>> task, params = make("cartpole")
>>> state, obs = task.reset(jax.random.key(0), params)
>>> state, obs, r, term, trunc = task.step(jax.random.key(1), state, 2, params)
>>> obs.shape, bool(term)
((4,), False)
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from rbmtransfer import _checks
from rbmtransfer._checks import check_array, check_choice
from rbmtransfer._types import Task, TaskState, Transitions
from rbmtransfer.tasks import cartpole, lp_pendulum, mountain_car, pendulum
from rbmtransfer.tasks._base import angle_normalize, make_task, uniform_reset
from rbmtransfer.tasks.gym_interop import (
    GymnasiumParams,
    JaxTaskEnv,
    collect_transitions,
    gymnasium_params,
    to_gymnasium,
)
from rbmtransfer.tasks.gymnax_interop import GymnaxParams, from_gymnax
from rbmtransfer.tasks.sampling import EpisodeStats, random_episodes, random_transitions, rollout

Array = jax.Array

_MODULES = {
    "pendulum": pendulum,
    "cartpole": cartpole,
    "mountain_car": mountain_car,
    "lp_pendulum": lp_pendulum,
}
PRESETS: dict[str, tuple[str, ...]] = {
    "pendulum": ("paper", "gymnasium"),
    "cartpole": ("paper", "gymnasium"),
    "mountain_car": ("paper", "gymnasium"),
    "lp_pendulum": ("paper",),
}
NAMES: tuple[str, ...] = tuple(_MODULES)


def make(name: str, preset: str = "paper"):
    """Returns `(task, params)` for a registered task.

    Args:
        name: one of "pendulum", "cartpole", "mountain_car", "lp_pendulum".
        preset: "paper" (the paper's actions, rewards and horizons) or "gymnasium" (the
          physics, actions and reward of Pendulum-v1 / CartPole-v1 / MountainCar-v0; not for
          "lp_pendulum").

    Returns:
        `(Task, params NamedTuple)`.

    Raises:
        ValueError: unknown name or preset (the message lists the valid ones).

    >>> make("mountain_car", "gymnasium")[1].max_steps
    200
    """
    check_choice("task", name, NAMES)
    check_choice(f"preset for {name!r}", preset, PRESETS[name])
    module = _MODULES[name]
    return module.TASK, module.params(preset)


def to_triplets(transitions: Transitions, params) -> Array:
    """Encodes transitions as RBM visible vectors `[s, action_value, s']`.

    Args:
        transitions: `Transitions` with leading axis n (`s_tm1`, `s_t` [n, d], `a_tm1` [n]).
        params: the task's params (for `action_values`).

    Returns:
        [n, 2 d + 1] float32.

    Raises:
        ValueError: inconsistent shapes, non-finite values, or (for concrete arrays) action
          indices outside `[0, len(params.action_values))`; under `jit` only shapes are checked.

    >>> import jax.numpy as jnp
    >>> _, p = make("cartpole")
    >>> tr = Transitions(jnp.zeros((3, 4)), jnp.array([0, 1, 2]), jnp.zeros(3),
    ...                  jnp.ones((3, 4)), jnp.zeros(3, bool), jnp.zeros(3, bool))
    >>> to_triplets(tr, p)[:, 4]
    Array([-10.,   0.,  10.], dtype=float32)
    """
    _checks.check_transitions("transitions", transitions,
                                num_actions=_checks.num_actions_of("params", params))
    s_tm1 = jnp.asarray(transitions.s_tm1, jnp.float32)
    s_t = jnp.asarray(transitions.s_t, jnp.float32)
    a_tm1 = jnp.asarray(transitions.a_tm1)
    a = jnp.asarray(params.action_values, jnp.float32)[a_tm1]
    return jnp.concatenate([s_tm1, a[:, None], s_t], axis=1)


def from_triplets(triplets: Array, params) -> tuple[Array, Array, Array]:
    """Decodes `[s, action_value, s']` rows, snapping the action to the nearest action value.

    Args:
        triplets: [n, 2 d + 1] float (e.g. transferred by an RBM).
        params: the task's params (for `action_values`).

    Returns:
        `(s_tm1 [n, d] float32, a_tm1 [n] int32 index of the nearest action value,
        s_t [n, d] float32)`.

    >>> import jax.numpy as jnp
    >>> _, p = make("cartpole")
    >>> from_triplets(jnp.array([[0., 0., 0., 0., 7.2, 1., 1., 1., 1.]]), p)[1]
    Array([2], dtype=int32)
    """
    triplets = check_array("triplets", triplets, ndim=2)
    width = triplets.shape[1]
    if width % 2 != 1 or width < 3:
        raise ValueError(f"triplets must have an odd width 2 * state_dim + 1, got {width}")
    d = (width - 1) // 2
    triplets = jnp.asarray(triplets, jnp.float32)
    values = jnp.asarray(params.action_values, jnp.float32)
    a = jnp.argmin(jnp.abs(triplets[:, d, None] - values[None, :]), axis=1).astype(jnp.int32)
    return triplets[:, :d], a, triplets[:, d + 1:]



__all__ = [
    "NAMES", "PRESETS", "EpisodeStats", "GymnasiumParams", "GymnaxParams", "JaxTaskEnv", "Task",
    "TaskState", "Transitions", "angle_normalize", "collect_transitions", "from_gymnax",
    "from_triplets", "gymnasium_params", "make", "make_task", "random_episodes",
    "random_transitions", "rollout", "to_gymnasium", "to_triplets", "uniform_reset",
]
