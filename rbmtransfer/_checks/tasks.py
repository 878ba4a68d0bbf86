"""Checks of what a task is made of: the task protocol (`check_task`), a task's params
(`check_params`, `num_actions_of`), action indices, transition batches, basis functions and
policies.
"""
from __future__ import annotations

import jax
import numpy as np

from rbmtransfer._checks.arrays import _is_concrete, check_array, is_traced
from rbmtransfer._checks.settings import check_positive
from rbmtransfer._types import Transitions


def check_actions(name: str, a, num_actions: int):
    """Checks that integer action indices lie in [0, num_actions); returns them.

    >>> check_actions("a_tm1", np.array([0, 2, 1]), 3)
    array([0, 2, 1])
    """
    check_positive("num_actions", num_actions, integer=True)
    a = check_array(name, a, finite=False)
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} must hold integer action indices, got dtype {a.dtype}")
    if _is_concrete(a) and a.size:
        lo, hi = int(np.min(np.asarray(a))), int(np.max(np.asarray(a)))
        if lo < 0 or hi >= num_actions:
            raise ValueError(f"{name} must lie in [0, {num_actions}), got values in [{lo}, {hi}]")
    return a


# The task protocol: what the samplers, solvers and `transfer.label` read from a task.
TASK_FIELDS = ("name", "state_dim", "reset", "step", "reward", "terminated", "dynamics")
_TASK_HINT = ("(a task needs name, state_dim, reset, step, reward, terminated, dynamics; "
              "build one with rbmtransfer.tasks.make_task)")


def check_task(name: str, task):
    """Checks that `task` follows the task protocol; returns it.

    Any object will do (a `Task`, the user's own NamedTuple or frozen dataclass) that has
    `name` (str), `state_dim` (positive int) and the callables `reset`, `step`, `reward`,
    `terminated` and `dynamics` (signatures as in `rbmtransfer.tasks.Task`), and that is
    hashable: the samplers take the task as a static `jax.jit` argument.

    >>> from rbmtransfer.tasks import make
    >>> check_task("task", make("cartpole")[0]).name
    'cartpole'
    """
    missing = [f for f in TASK_FIELDS if not hasattr(task, f)]
    if len(missing) == len(TASK_FIELDS):
        raise ValueError(f"{name} must be a task {_TASK_HINT}, got {type(task).__name__}")
    if missing:
        what = "fields " + ", ".join(map(repr, missing)) if len(missing) > 1 else (
            f"{'callable' if missing[0] not in ('name', 'state_dim') else 'field'} "
            f"{missing[0]!r}")
        raise ValueError(f"{name} is missing the {what} {_TASK_HINT}, got "
                         f"{type(task).__name__}")
    if not isinstance(task.name, str):
        raise ValueError(f"{name}.name must be a str, got {type(task.name).__name__} "
                         f"{_TASK_HINT}")
    dim = task.state_dim
    if isinstance(dim, (bool, np.bool_)) or not isinstance(dim, (int, np.integer)) or dim < 1:
        raise ValueError(f"{name}.state_dim must be a positive int, got {dim!r} {_TASK_HINT}")
    for f in TASK_FIELDS[2:]:
        if not callable(getattr(task, f)):
            raise ValueError(f"{name}.{f} must be callable, got "
                             f"{type(getattr(task, f)).__name__} {_TASK_HINT}")
    _check_hashable(name, task, "use a NamedTuple or a frozen dataclass")
    return task


def _check_hashable(name: str, obj, advice: str) -> None:
    # Static jax.jit arguments are hashed; an unhashable one fails deep inside jit.
    try:
        hash(obj)
    except TypeError as err:
        raise ValueError(f"{name} must be hashable (it is a static jax.jit argument): "
                         f"{advice}, got {type(obj).__name__}") from err


def check_policy(name: str, policy):
    """Checks a policy function: callable and hashable (it is a static `jax.jit` argument;
    its parameters travel beside it, traced); returns it."""
    if not callable(policy):
        raise ValueError(f"{name} must be callable {name}(policy_params, s) -> action, got "
                         f"{type(policy).__name__}")
    _check_hashable(name, policy, "a function, or a NamedTuple or frozen dataclass with "
                    "__call__ such as rbmtransfer.rl.greedy_policy(...), its arrays passed as "
                    "policy_params")
    return policy


def num_actions_of(name: str, params) -> int:
    """The number of actions of a task's params (`len(params.action_values)`), checked.

    Only `action_values` is needed (e.g. by `rbmtransfer.tasks.to_triplets`); `check_params`
    also asks for the horizon that stepping a task needs.
    """
    if not hasattr(params, "action_values"):
        raise ValueError(f"{name} is missing the field 'action_values' ([num_actions] float, "
                         f"the physical value of each action index), got "
                         f"{type(params).__name__}")
    values = params.action_values
    if values is None or np.ndim(values) != 1 or np.shape(values)[0] < 1:
        raise ValueError(f"{name}.action_values must be a non-empty 1-d array, got "
                         f"{'None' if values is None else f'shape {np.shape(values)}'}")
    return int(np.shape(values)[0])


def check_params(name: str, params) -> int:
    """Checks the fields every task's params has; returns the number of actions.

    `action_values` ([num_actions] float, non-empty) and `max_steps` (the horizon: a
    positive scalar; only its rank is checked when traced). Any NamedTuple or dataclass with
    these fields will do; a task's own functions may read more (the built-in tasks' reset
    reads `reset_low`/`reset_high`).

    >>> from rbmtransfer.tasks import make
    >>> check_params("params", make("cartpole")[1])
    3
    """
    num_actions = num_actions_of(name, params)
    if not hasattr(params, "max_steps"):
        raise ValueError(f"{name} is missing the field 'max_steps' (the horizon, a positive "
                         f"int), got {type(params).__name__}")
    steps = params.max_steps
    ok = np.ndim(steps) == 0
    if ok and _is_concrete(steps):  # a traced horizon (params under jit) is checked by rank
        ok = (not isinstance(steps, (bool, np.bool_))
              and np.issubdtype(np.asarray(steps).dtype, np.number) and float(steps) > 0)
    if not ok:
        raise ValueError(f"{name}.max_steps must be a positive scalar (the horizon), got "
                         f"{steps!r}")
    return num_actions


def check_transitions(name: str, transitions, *, state_dim: int | None = None,
                      num_actions: int | None = None, mask=None, min_len: int = 0):
    """Checks a `Transitions` batch: ranks, one leading length n, equal state widths.

    Args:
        name: the argument's name in messages (fields are reported as `name.s_tm1` etc.).
        transitions: `Transitions` (`s_tm1`, `s_t` [n, d]; `a_tm1`, `r_t`, `terminated_t`,
          `truncated_t` [n]).
        state_dim: required d, if known.
        num_actions: if given, concrete action indices must lie in [0, num_actions) (only
          the rows where a concrete `mask` is True: masked-out padding is never used).
        mask: optional [n] mask (its shape is checked).
        min_len: least n.

    Returns:
        n.
    """
    if not isinstance(transitions, Transitions):
        raise ValueError(f"{name} must be a Transitions, got {type(transitions).__name__}")
    width = (None, state_dim)
    s_tm1 = check_array(f"{name}.s_tm1", transitions.s_tm1, ndim=2, shape=width,
                        min_len=min_len or None)
    n, d = s_tm1.shape
    check_array(f"{name}.s_t", transitions.s_t, shape=(n, d))
    check_array(f"{name}.r_t", transitions.r_t, shape=(n,))
    for field in ("terminated_t", "truncated_t"):
        check_array(f"{name}.{field}", getattr(transitions, field), shape=(n,), finite=False)
    a = check_array(f"{name}.a_tm1", transitions.a_tm1, shape=(n,), finite=False)
    if mask is not None:
        mask = check_array("mask", mask, shape=(n,), finite=False)
    if num_actions is not None:
        if mask is not None and not is_traced(mask, a):
            a = np.asarray(a)[np.asarray(mask).astype(bool)]
        check_actions(f"{name}.a_tm1", a, num_actions)
    return n


def check_features(name: str, features, state_dim: int) -> None:
    """Checks that `features(s)` accepts one [state_dim] state and returns a 1-d vector."""
    try:
        out = jax.eval_shape(features, jax.ShapeDtypeStruct((state_dim,), np.float32))
    except (AssertionError, ValueError, TypeError, IndexError) as err:
        raise ValueError(f"{name} does not accept a state of dimension {state_dim}: "
                         f"{str(err).splitlines()[0] if str(err) else type(err).__name__}") from err
    if len(getattr(out, "shape", ())) != 1:
        raise ValueError(f"{name} must return a 1-d feature vector, got shape "
                         f"{getattr(out, 'shape', None)}")

