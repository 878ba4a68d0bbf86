"""Types shared by every task: the task's functions, its state and a batch of transitions."""
from typing import Any, Callable, NamedTuple

import jax

Array = jax.Array


class TaskState(NamedTuple):
    """The state of one environment.

    Attributes:
        s: [state_dim] float32 physical state; it is also the observation.
        t: [] int32 steps taken since the last reset (for truncation at the horizon).
    """
    s: Array
    t: Array


class Task(NamedTuple):
    """A control task as pure functions over `(state, params)` pytrees (keys first).

    All functions are written for one unbatched environment; batch with `jax.vmap`.
    `params` is the task's own NamedTuple of physics constants, which always has the fields
    `action_values` ([num_actions] float32, the physical force/torque of each action index)
    and `max_steps` (horizon for truncation).

    The fields are a protocol, not a type: any hashable object with them (the user's own
    NamedTuple or frozen dataclass) is accepted wherever a task is; `make_task` builds one.

    Attributes:
        name: registry name, e.g. "cartpole".
        state_dim: size of the physical state vector.
        reset: `reset(key, params) -> (state: TaskState, obs: [state_dim])`.
        step: `step(key, state, action, params) -> (state_t, obs_t, r_t, terminated_t, truncated_t)`
          with `action` an int index into `params.action_values`.
        reward: `reward(s_tm1, a_tm1, s_t, params) -> r_t`, `a_tm1` an action index.
        terminated: `terminated(s_t, params) -> bool` (failure or goal, never the horizon).
        dynamics: `dynamics(key, s_tm1, a_tm1, params) -> s_t`, the physics alone (no reset).
    """
    name: str
    state_dim: int
    reset: Callable[..., Any]
    step: Callable[..., Any]
    reward: Callable[..., Any]
    terminated: Callable[..., Any]
    dynamics: Callable[..., Any]


class Transitions(NamedTuple):
    """A batch of `n` transitions `<s, a, r, s', terminated>` (leading axis `n` on every leaf).

    Attributes:
        s_tm1: [n, state_dim] float32 states before the action.
        a_tm1: [n] int32 action indices.
        r_t: [n] float32 rewards.
        s_t: [n, state_dim] float32 next states (the true next state, before any reset).
        terminated_t: [n] bool, True where `s_t` is a failure/goal state (no bootstrapping).
        truncated_t: [n] bool, True where the horizon ended the episode at `s_t`.
    """
    s_tm1: Array
    a_tm1: Array
    r_t: Array
    s_t: Array
    terminated_t: Array
    truncated_t: Array
