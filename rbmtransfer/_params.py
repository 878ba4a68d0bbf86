"""Params split into their arrays (a program's inputs) and the rest (static), and joined back.

A fit compiled over a task's params as data serves every params of the same structure:
a sweep over transforms, pole lengths given as arrays, or any other array field, compiles
once. Python scalars (the built-in tasks' physics constants, the horizon) stay static,
part of what the program is compiled for, as they are under any `jit` that closes over them.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np


class StaticParams(NamedTuple):
    """The hashable part of a params pytree: its structure and its non-array leaves (None
    where `split` took an array)."""
    treedef: Any
    leaves: tuple
    is_array: tuple


def _is_array(x) -> bool:
    return isinstance(x, (jax.Array, np.ndarray, np.generic))


def split(params) -> tuple[list, StaticParams]:
    """`(arrays, static)` of `params`: its array leaves, in order, and the rest."""
    leaves, treedef = jax.tree.flatten(params)
    is_array = tuple(_is_array(x) for x in leaves)
    arrays = [x for x, a in zip(leaves, is_array) if a]
    return arrays, StaticParams(treedef, tuple(None if a else x for x, a in
                                               zip(leaves, is_array)), is_array)


def join(arrays, static: StaticParams):
    """The params `split` took apart (`arrays` may be traced)."""
    it = iter(arrays)
    leaves = [next(it) if a else x for x, a in zip(static.leaves, static.is_array)]
    return jax.tree.unflatten(static.treedef, leaves)
