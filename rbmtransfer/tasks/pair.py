"""`TaskPair`: the source and target tasks with their params, travelling as one argument.

Every public four-argument factory (`search_mapping`, `master_mapping`, `refined_mapping`,
`rbmtransfer.transfer.algorithm1`) also takes a `TaskPair` in place of its four task
arguments; `pair_of` is that one rule.

>>> pair = TaskPair.make("pendulum", "cartpole")
>>> pair.source.name, pair.target.state_dim
('pendulum', 4)
>>> check_pair(pair) is pair
True
"""
from __future__ import annotations

from typing import Any, NamedTuple

from rbmtransfer._checks import check_params, check_task
from rbmtransfer.tasks.registry import make as _make

_NAMES = ("source_params", "target", "target_params")


class TaskPair(NamedTuple):
    """A source task and a target task with their params (`rbmtransfer.tasks.make`'s
    `(task, params)` twice). The tasks must be hashable (static `jax.jit` arguments)."""
    source: Any
    source_params: Any
    target: Any
    target_params: Any

    @classmethod
    def make(cls, source_name: str, target_name: str, source_preset: str = "paper",
             target_preset: str = "paper") -> "TaskPair":
        """The pair of registered tasks `source_name` -> `target_name` (`tasks.make`)."""
        return cls(*_make(source_name, source_preset), *_make(target_name, target_preset))


def check_pair(pair, name: str = "pair") -> TaskPair:
    """Checks a `TaskPair` (its tasks with `check_task`, its params with `check_params`);
    returns it."""
    if not isinstance(pair, TaskPair):
        raise ValueError(f"{name} must be an rbmtransfer.tasks.TaskPair (TaskPair(source, "
                         f"source_params, target, target_params) or TaskPair.make(...)), got "
                         f"{type(pair).__name__}")
    check_task(f"{name}.source", pair.source)
    check_params(f"{name}.source_params", pair.source_params)
    check_task(f"{name}.target", pair.target)
    check_params(f"{name}.target_params", pair.target_params)
    return pair


def pair_of(where: str, source, source_params=None, target=None,
            target_params=None) -> TaskPair:
    """The `TaskPair` of a factory's task arguments: `source` itself when it is a checked
    `TaskPair` (the three others then not given), else the four (all given, unchecked)."""
    rest = (source_params, target, target_params)
    if isinstance(source, TaskPair):
        given = [n for n, v in zip(_NAMES, rest) if v is not None]
        if given:
            raise ValueError(f"{where}: got a TaskPair and also {', '.join(given)}: with a "
                             f"TaskPair first, pass the remaining arguments by keyword")
        return check_pair(source, f"{where}'s pair")
    missing = [n for n, v in zip(_NAMES, rest) if v is None]
    if missing:
        raise ValueError(f"{where} needs source, source_params, target and target_params "
                         f"(or a TaskPair first); missing {', '.join(missing)}")
    return TaskPair(source, source_params, target, target_params)
