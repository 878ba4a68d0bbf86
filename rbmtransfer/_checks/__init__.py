"""Argument checks for public entry points, run on the host before any long computation.

Each check raises `ValueError` naming the argument and what was expected (`check_key` also
returns the key typed, a legacy uint32[2] one wrapped: callers use its result). They look only at
shapes and (for concrete arrays) values, so they cost nothing inside `jax.jit`: on tracers the
value checks (finiteness, ranges) are skipped and only the static shape checks run. `arrays`
checks arrays, keys and seeds (`check_array`, `check_key`, `check_seeds`); `settings` scalar
settings (`check_positive`, `check_in_range`, `check_choice`, ...); `tasks` tasks, params,
actions, transition batches and basis functions (`check_task`, `check_params`,
`check_transitions`, `check_features`). Every name is re-exported here.
"""
from rbmtransfer._checks import arrays, settings, tasks
from rbmtransfer._checks.arrays import _is_concrete as _is_concrete
from rbmtransfer._checks.arrays import check_array, check_key, check_seeds, is_hashable, is_traced
from rbmtransfer._checks.settings import (
    check_choice,
    check_in_range,
    check_nonnegative_int,
    check_positive,
)
from rbmtransfer._checks.tasks import _TASK_HINT as _TASK_HINT
from rbmtransfer._checks.tasks import (
    TASK_FIELDS,
    check_actions,
    check_features,
    check_params,
    check_policy,
    check_task,
    check_transitions,
    num_actions_of,
)
from rbmtransfer._checks.tasks import _check_hashable as _check_hashable

__all__ = [
    "TASK_FIELDS", "arrays", "check_actions", "check_array", "check_choice", "check_features",
    "check_in_range", "check_key", "check_nonnegative_int", "check_params", "check_policy",
    "check_positive", "check_seeds", "check_task", "check_transitions", "is_hashable",
    "is_traced", "num_actions_of", "settings", "tasks",
]
