"""Settings records whose numbers may be traced: frozen dataclasses registered as pytrees.

A learner's settings hold two kinds of fields. Shapes, loop counts, solver names and the
optimiser's structure decide what is compiled, so they must be known while tracing; the
numbers (a learning rate, gamma, a ridge) only enter the arithmetic. `settings(static=...)`
makes a class a frozen dataclass whose static fields sit in the pytree's structure and whose
numeric fields are its leaves. Passed to `jax.jit` as an ordinary argument, a new learning
rate then reuses the compiled program, and under `jax.vmap` the numbers can carry a batch
axis (a learning-rate sweep is one program). The record keeps the NamedTuple spellings the
library used before (`_replace`, `_fields`, `_asdict`), so it reads like one.
"""
from __future__ import annotations

import dataclasses

import jax


def settings(*, static: tuple[str, ...]):
    """Class decorator: a frozen dataclass pytree with `static` fields as its structure.

    >>> import jax.numpy as jnp
    >>> @settings(static=("steps",))
    ... class Demo:
    ...     steps: int = 3
    ...     rate: float = 0.1
    >>> leaves, tree = jax.tree.flatten(Demo())
    >>> leaves, Demo()._replace(rate=jnp.float32(0.5)).rate.item()
    ([0.1], 0.5)
    """

    def wrap(cls):
        cls = dataclasses.dataclass(frozen=True)(cls)
        names = tuple(f.name for f in dataclasses.fields(cls))
        unknown = set(static) - set(names)
        if unknown:
            raise TypeError(f"{cls.__name__} has no fields {sorted(unknown)}")
        jax.tree_util.register_dataclass(
            cls, data_fields=[n for n in names if n not in static], meta_fields=list(static))
        cls._fields = names
        cls._static_fields = tuple(static)
        cls._replace = lambda self, **changes: dataclasses.replace(self, **changes)
        cls._asdict = lambda self: {n: getattr(self, n) for n in names}
        return cls

    return wrap
