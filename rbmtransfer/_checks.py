"""Argument checks for public entry points, run on the host before any long computation.

Each check raises `ValueError` naming the argument and what was expected (`check_key` also
returns the key typed, a legacy uint32[2] one wrapped: callers use its result). They look only at
shapes and (for concrete arrays) values, so they cost nothing inside `jax.jit`: on tracers the
value checks (finiteness, ranges) are skipped and only the static shape checks run. Arrays and
settings (`check_array`, `check_positive`, `check_in_range`, ...) come first, then tasks,
keys, transition batches and basis functions (`check_task`, `check_params`, `check_key`,
`check_transitions`, `check_features`).
"""
from __future__ import annotations

import difflib
import numbers
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer._types import Transitions


def is_traced(*xs) -> bool:
    """Whether any leaf of `xs` is a tracer (the call runs under `jax.jit`/`jax.vmap`)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(xs))


def _is_concrete(x) -> bool:
    return not is_traced(x)


def check_array(name: str, x, *, ndim: int | None = None, shape: Sequence[int | None] | None = None,
                min_len: int | None = None, finite: bool = True):
    """Checks rank, shape (None = any size), leading length and finiteness of `x`; returns it.

    >>> check_array("source", np.zeros((3, 5)), ndim=2, shape=(None, 5)).shape
    (3, 5)
    """
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        try:
            x = np.asarray(x)
        except Exception as err:  # noqa: BLE001 - reported as a clear ValueError
            raise ValueError(f"{name} must be an array, got {type(x).__name__}") from err
    # Strings, objects (ragged lists, None) are never valid numeric inputs. PRNG key arrays
    # (extended dtypes) and ml_dtypes such as bfloat16 (NumPy kind "V") are fine.
    if not jnp.issubdtype(x.dtype, jax.dtypes.extended):
        kind = np.dtype(x.dtype).kind
        if kind in "OUS" or (kind == "V" and not type(x.dtype).__module__.startswith("ml_dtypes")
                             and not np.dtype(x.dtype).type.__module__.startswith("ml_dtypes")):
            raise ValueError(f"{name} must be a numeric array, got dtype {x.dtype}")
    if ndim is not None and x.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-d array, got shape {tuple(x.shape)}")
    if shape is not None:
        if x.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if min_len is not None and (x.ndim == 0 or x.shape[0] < min_len):
        raise ValueError(f"{name} must hold at least {min_len} rows, got shape {tuple(x.shape)}")
    # jnp.issubdtype also knows bfloat16 (np.issubdtype does not); x.dtype avoids a copy.
    if finite and _is_concrete(x) and (jnp.issubdtype(x.dtype, jnp.floating)
                                       or jnp.issubdtype(x.dtype, jnp.complexfloating)):
        values = np.asarray(x)
        bad = ~np.isfinite(values)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name} must be finite, found {values[where]} at index {where} "
                             f"({int(bad.sum())} non-finite values in all)")
    return x


def check_positive(name: str, value, *, integer: bool = False):
    """Checks that a scalar setting is positive and finite (and an integer if asked); returns it.

    Accepts Python and NumPy scalars (and 0-d arrays for non-integer settings); rejects bools,
    NaN and inf. A tracer (a setting passed through `jax.jit`) is returned unchecked.

    >>> check_positive("n_hidden", 80, integer=True)
    80
    """
    if isinstance(value, jax.core.Tracer):
        return value
    if integer:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    elif isinstance(value, (bool, np.bool_)) or not (
            isinstance(value, numbers.Real)
            or (hasattr(value, "dtype") and np.ndim(value) == 0
                and (jnp.issubdtype(value.dtype, jnp.integer)
                     or jnp.issubdtype(value.dtype, jnp.floating)))):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not value > 0 or not np.isfinite(float(value)):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return value


def check_choice(name: str, value, choices: Sequence[str]):
    """Checks that `value` is one of `choices`; the error lists them.

    >>> check_choice("preset", "paper", ("paper", "gymnasium"))
    'paper'
    """
    choices = tuple(choices)
    if value not in choices:
        close = (difflib.get_close_matches(value, [str(c) for c in choices], n=1)
                 if isinstance(value, str) else [])
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown {name} {value!r}; expected one of "
                         f"{', '.join(map(repr, choices))}{hint}")
    return value


def is_number(x) -> bool:
    """A real Python or NumPy number, not a bool."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def is_count_or_zero(x) -> bool:
    """A non-negative Python or NumPy integer, not a bool."""
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 0


def is_count(x) -> bool:
    """A positive Python or NumPy integer, not a bool."""
    return is_count_or_zero(x) and x >= 1


def check_fields(settings, kind: type, rules) -> None:
    """Raises a ValueError unless `settings` is a `kind` whose every `(field, ok, expected)`
    of `rules` is `ok`; the error names the first bad field and what it expects."""
    if not isinstance(settings, kind):
        raise ValueError(f"settings must be a {kind.__name__}, got {type(settings).__name__}")
    for name, ok, expected in rules(settings):
        if not ok:
            raise ValueError(f"{kind.__name__}.{name} must be {expected}, got "
                             f"{getattr(settings, name)!r}")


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


def check_seeds(name: str, seeds) -> np.ndarray:
    """Turns a seed count `n` (seeds 0..n-1) or a 1-d list/array of integer seeds into uint32.

    Seeds must be integers in [0, 2**32) (the range `jax.random.key` takes without loss);
    integral floats such as 3.0 are refused so that a typo is not silently rounded.

    >>> check_seeds("seeds", 3)
    array([0, 1, 2], dtype=uint32)
    >>> check_seeds("seeds", [7, 11])
    array([ 7, 11], dtype=uint32)
    """
    if isinstance(seeds, (bool, np.bool_)):
        raise ValueError(f"{name} must be a positive count or a list of integer seeds, "
                         f"got {seeds!r}")
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ValueError(f"{name} as a count must be at least 1, got {seeds}")
        if seeds > 2**32:
            raise ValueError(f"{name} as a count must be at most 2**32, got {seeds}")
        return np.arange(int(seeds), dtype=np.uint32)
    if isinstance(seeds, (str, bytes)) or isinstance(seeds, jax.core.Tracer):
        raise ValueError(f"{name} must be a count or a list of integer seeds, got {seeds!r}")
    try:
        arr = np.asarray(seeds)
    except Exception as err:  # noqa: BLE001 - reported as a clear ValueError
        raise ValueError(f"{name} must be a count or a list of integer seeds, "
                         f"got {seeds!r}") from err
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-d list of seeds, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must hold at least one seed, got none")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}: {seeds!r}")
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= 2**32:
        raise ValueError(f"{name} must lie in [0, 2**32), got values in [{lo}, {hi}]")
    return arr.astype(np.uint32)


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


def check_key(name: str, key) -> jax.Array:
    """Checks that `key` is one PRNG key; returns it as a typed key (dtype `key<...>`, shape []).

    Takes a typed key (`jax.random.key(seed)`) as it is, and a legacy raw key
    (`jax.random.PRNGKey(seed)`: uint32[2], concrete or traced, e.g. one row of a vmapped
    uint32[n, 2] batch) wrapped by `jax.random.wrap_key_data`, so both give the same random
    streams: `PRNGKey(s)` and `key(s)` hold the same key data. The package's own threefry
    (`rbmtransfer._prng`) reads typed keys only, so every public function that takes a key
    passes it through here first.

    >>> check_key("key", jax.random.PRNGKey(3)).dtype
    key<fry>
    """
    shape = getattr(key, "shape", None)
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        if shape != ():
            raise ValueError(f"{name} must be a single PRNG key, got a key array of shape "
                             f"{tuple(shape)}")
        return key
    is_uint32 = dtype is not None and not jnp.issubdtype(dtype, jax.dtypes.extended) and (
        np.dtype(dtype) == np.uint32)
    if is_uint32 and tuple(shape) == (2,):
        return jax.random.wrap_key_data(key)
    if is_uint32 and len(shape) >= 2 and tuple(shape[-1:]) == (2,):
        raise ValueError(f"{name} must be a single PRNG key, got legacy keys of shape "
                         f"{tuple(shape)} (vmap over them, or pass one row)")
    what = type(key).__name__ + (f" {np.dtype(dtype)}" if dtype is not None else "") + (
        f" of shape {tuple(shape)}" if shape is not None else "")
    raise ValueError(f"{name} must be a PRNG key (jax.random.key(seed), or a legacy "
                     f"jax.random.PRNGKey(seed): uint32[2]), got {what}")


def check_in_range(name: str, value, low: float, high: float | None = None):
    """Checks a scalar setting lies in `[low, high]` (`high=None`: no upper bound).

    Tracers (a setting passed through `jax.jit`) are returned unchecked.
    """
    if not _is_concrete(value):
        return value
    if isinstance(value, (bool, np.bool_)) or not (
            isinstance(value, numbers.Real) or (hasattr(value, "dtype") and np.ndim(value) == 0)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    want = f"in [{low:g}, {high:g}]" if high is not None else f">= {low:g} and finite"
    if not np.isfinite(v) or v < low or (high is not None and v > high):
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return value


def check_nonnegative_int(name: str, value) -> int:
    """Checks an integer setting is >= 0; returns it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return value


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


def is_hashable(x) -> bool:
    """Whether `x` can key a cache (a jit's static argument, an `lru_cache`)."""
    try:
        hash(x)
    except TypeError:
        return False
    return True
