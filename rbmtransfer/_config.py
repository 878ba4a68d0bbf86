"""Settings records (`...Config`): frozen dataclasses whose field rules sit beside the fields.

Every settings record of the library is declared one way:

    @record
    class DemoConfig:
        steps: int = field(3, positive_int, static=True)
        rate: float = field(0.1, positive)
        mode: str = field("fast", one_of("fast", "exact"), static=True)

and checked by one function, `check(cfg, DemoConfig, "config")`, which runs each field's
rule (the first bad field raises a ValueError naming it, `config.steps must be ...`), then
the class's cross-field hook `__post_check__(self, label)` if it has one, and returns the
record with each field's `convert` applied.

A field is static or traced. Shapes, loop counts, solver names, flags, tuples and an
optimiser's structure decide what is compiled, so they must be known while tracing:
`static=True` puts them in the pytree's structure. The numbers (a learning rate, gamma, a
ridge) only enter the arithmetic: they are the pytree's leaves. Passed to `jax.jit` as an
ordinary argument, a record with a new learning rate then reuses the compiled program, and
under `jax.vmap` the numbers can carry a batch axis (a learning-rate sweep is one program).
The rules skip traced values (they are checked where they are concrete). A record whose
fields are all static has no leaves and is hashable: it can be a static jit argument.

Records keep the NamedTuple spellings the library used before (`_replace`, `_fields`,
`_asdict`), so they read like one.
"""
from __future__ import annotations

import dataclasses
import numbers
from typing import Any, Callable, NamedTuple

import jax
import numpy as np

from rbmtransfer import _checks


class Rule(NamedTuple):
    """A field's rule: `test(name, value)` raises a ValueError naming `name` when the value
    is bad. `expects` says what it wants ("a positive integer"), `plural` the same for the
    items of a `tuple_of`."""
    test: Callable[[str, Any], Any]
    expects: str
    plural: str = ""

    def __call__(self, name: str, value) -> None:
        self.test(name, value)


def _flag(name, value):
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")


def _is_real(value) -> bool:
    """A real scalar (Python, NumPy or a 0-d array), not a bool."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, numbers.Real) or (hasattr(value, "dtype") and np.ndim(value) == 0)


# A positive Python or NumPy integer: "must be a positive integer" / "must be positive".
positive_int = Rule(lambda n, v: _checks.check_positive(n, v, integer=True),
                    "a positive integer", "positive integers")
# A count, 0 allowed: "must be a non-negative integer".
count = Rule(_checks.check_nonnegative_int, "a non-negative integer", "non-negative integers")
# A positive finite number: "must be a positive number" / "must be positive and finite".
positive = Rule(_checks.check_positive, "a positive finite number", "positive numbers")
# True or False.
flag = Rule(_flag, "True or False", "flags")


def in_range(low: float, high: float | None = None) -> Rule:
    """A finite number in the closed `[low, high]` (`high=None`: `>= low`): "must be in
    [0, 1]" / "must be >= 0 and finite"."""
    want = f"in [{low:g}, {high:g}]" if high is not None else f">= {low:g}"
    return Rule(lambda n, v: _checks.check_in_range(n, v, low, high), f"a number {want}",
                f"numbers {want}")


def in_interval(low: float, high: float, bounds: str = "[)") -> Rule:
    """A number in an interval whose ends may be open: `bounds` is "[)", "(]", "()" or "[]"
    ("must be a number in [0, 0.5)")."""
    if bounds not in ("[)", "(]", "()", "[]"):
        raise ValueError(f"bounds must be one of '[)', '(]', '()', '[]', got {bounds!r}")
    text = f"{bounds[0]}{low:g}, {high:g}{bounds[1]}"
    above = (lambda v: v >= low) if bounds[0] == "[" else (lambda v: v > low)
    below = (lambda v: v <= high) if bounds[1] == "]" else (lambda v: v < high)

    def test(name, value):
        if _checks.is_traced(value):
            return
        if not _is_real(value) or not (above(float(value)) and below(float(value))):
            raise ValueError(f"{name} must be a number in {text}, got {value!r}")

    return Rule(test, f"a number in {text}", f"numbers in {text}")


def one_of(*choices) -> Rule:
    """One of `choices` (names): "unknown config.solver 'lu'; expected one of ..."."""
    listed = ", ".join(map(repr, choices))
    return Rule(lambda n, v: _checks.check_choice(n, v, choices), f"one of {listed}",
                f"names among {listed}")


def optional(rule: Rule) -> Rule:
    """None, or what `rule` accepts."""
    return Rule(lambda n, v: None if v is None else rule(n, v), f"None or {rule.expects}",
                f"None or {rule.plural}")


def tuple_of(item: Rule, min_len: int = 1) -> Rule:
    """A tuple (or list) of at least `min_len` items, each accepted by `item`: "must be a
    non-empty tuple of positive numbers"."""
    want = f"{'non-empty ' if min_len == 1 else ''}tuple of {item.plural}" + (
        f" (at least {min_len})" if min_len > 1 else "")

    def test(name, value):
        ok = isinstance(value, (tuple, list)) and len(value) >= min_len
        try:
            for i, x in enumerate(value if ok else ()):
                item(f"{name}[{i}]", x)
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"{name} must be a {want}, got {value!r}")

    return Rule(test, f"a {want}", f"tuples of {item.plural}")


def field(default, rule: Rule, *, static: bool = False,
          when: Callable[[Any], bool] | None = None, convert: Callable | None = None):
    """A settings field: its default, its `rule`, whether it is `static` (part of what is
    compiled) or a traced number, `when(record)` (the rule applies only when it is True, e.g.
    the default optimiser's settings only without a custom optimiser) and `convert` (applied
    to the value once its rule passed, e.g. `float`; `check` returns the converted record)."""
    if not isinstance(rule, Rule):
        raise TypeError(f"rule must be a Rule (from rbmtransfer._config), got {rule!r}")
    return dataclasses.field(default=default, metadata={
        "rule": rule, "static": static, "when": when, "convert": convert})


def record(cls):
    """Class decorator: a frozen dataclass pytree whose static fields are its structure.

    Every field must be declared with `field(default, rule, ...)`.

    >>> import jax.numpy as jnp
    >>> @record
    ... class Demo:
    ...     steps: int = field(3, positive_int, static=True)
    ...     rate: float = field(0.1, positive)
    >>> leaves, tree = jax.tree.flatten(Demo())
    >>> leaves, Demo()._replace(rate=jnp.float32(0.5)).rate.item()
    ([0.1], 0.5)
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    bare = [f.name for f in fields if "rule" not in f.metadata]
    if bare:
        raise TypeError(f"{cls.__name__} fields {bare} are not declared with "
                        f"rbmtransfer._config.field (every field needs its rule)")
    names = tuple(f.name for f in fields)
    static = tuple(f.name for f in fields if f.metadata["static"])
    jax.tree_util.register_dataclass(
        cls, data_fields=[n for n in names if n not in static], meta_fields=list(static))
    cls._fields = names
    cls._static_fields = static
    cls._replace = lambda self, **changes: dataclasses.replace(self, **changes)
    cls._asdict = lambda self: {n: getattr(self, n) for n in names}
    return cls


def _article(word: str) -> str:
    # "an LSPIConfig", "an OnlineLSPIConfig", "a SarsaConfig": by the first letter's sound.
    spelled = len(word) > 1 and word[1].isupper()
    return "an" if word[0] in "AEIOU" or (spelled and word[0] in "FHLMNRSX") else "a"


def check(cfg, kind: type, name: str = "config"):
    """The one check of a settings record: `cfg` must be a `kind`, every field must pass
    its rule (in declaration order; the first bad one raises a ValueError naming
    `{name}.{field}`, or the bare field when `name` is ""), then `kind.__post_check__`
    (cross-field rules) if it has one. Returns the record with the fields' `convert`s applied.

    >>> @record
    ... class Demo:
    ...     steps: int = field(3, positive_int, static=True)
    >>> check(Demo(steps=0), Demo)
    Traceback (most recent call last):
    ...
    ValueError: config.steps must be positive and finite, got 0
    """
    if not isinstance(cfg, kind):
        raise ValueError(f"{name or 'config'} must be {_article(kind.__name__)} "
                         f"{kind.__name__}, got {type(cfg).__name__}")
    label = (lambda f: f"{name}.{f}") if name else (lambda f: f)
    changes = {}
    for f in dataclasses.fields(kind):
        meta, value = f.metadata, getattr(cfg, f.name)
        if meta["when"] is not None and not meta["when"](cfg):
            continue
        meta["rule"](label(f.name), value)
        if meta["convert"] is not None:
            changes[f.name] = meta["convert"](value)
    hook = getattr(kind, "__post_check__", None)
    if hook is not None:
        hook(cfg, label)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def check_given(cfg, kind: type, keywords: dict, name: str, caller: str):
    """The record a factory was handed, checked: `cfg` (None: `kind()`) under `name`, or,
    with `keywords` (its fields as loose keywords, the older spelling), `kind(**keywords)`
    under the bare field names. Both at once is a TypeError."""
    if keywords and cfg is not None:
        raise TypeError(f"{caller} takes {name} or its fields as keywords, not both (got "
                        f"{name} and {sorted(keywords)})")
    if keywords:
        return check(kind(**keywords), kind, "")
    return check(kind() if cfg is None else cfg, kind, name)
