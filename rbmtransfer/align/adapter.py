"""`statemap_mapping`: the `Mapping` around a fit whose state carries the `StateMap` it applies,
and the host-side checks of its inputs.

The search and the refinement share it: host checks of the triplets before any compile, a
jitted fit (with `rbmtransfer._runtime.fit_compiler_options`), and an `apply` that maps
with `state.statemap` over `state.choice.model_steps` target-model steps. It never falls
back: wrap it with `rbmtransfer.align.fallback.with_fallback` for that.

The fit's program takes the tasks' params arrays as inputs (`rbmtransfer._params`), so
every factory call with the same fit, tasks, settings, model (`DynamicsModel.spec`) and
params structure shares one compiled program where the fit is its own program: a loop over
transformed tasks or over array-valued params compiles once. Traced into a caller's jit,
each factory's fit is traced on its own, and tasks, settings and models that cannot be
hashed always get a program of their own.
"""
from __future__ import annotations

import functools
import itertools
from typing import Any, Callable, NamedTuple

import chex
import jax

from rbmtransfer import _params, _runtime
from rbmtransfer._checks import check_array, check_key, is_hashable
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.dynamics import DynamicsModel
from rbmtransfer.mapping import Mapping
from rbmtransfer.tasks.pair import TaskPair

Array = jax.Array


def min_target_rows(dt: int) -> int:
    """Fewest target triplets `fit` accepts: twice the cubic model's coefficients per output."""
    return 2 * len(list(itertools.combinations_with_replacement(range(dt + 1), 3)))


def check_triplets(source, target, ds: int, dt: int, min_source: int, min_target: int):
    """Host-side checks of `fit`'s inputs (shapes always; values when concrete)."""
    source = check_array("source", source, ndim=2, shape=(None, 2 * ds + 1), min_len=min_source)
    target = check_array("target", target, ndim=2, shape=(None, 2 * dt + 1), min_len=min_target)
    return source, target


class FitStatic(NamedTuple):
    """What a fit's program is compiled for, besides its inputs' shapes (hashable; a model
    is compared by its `spec` when it has one, so equal models share the program)."""
    core: Callable
    source: Any
    source_params: _params.StaticParams
    target: Any
    target_params: _params.StaticParams
    settings: tuple
    model: DynamicsModel

    def _key(self) -> tuple:
        spec = getattr(self.model, "spec", None)
        return tuple(self[:-1]) + ((self.model if spec is None else spec),)

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other) -> bool:
        return isinstance(other, FitStatic) and self._key() == other._key()

    def __ne__(self, other) -> bool:  # tuple's own would compare the fields
        return not self == other


def _fit_on_params(key, src, tgt, source_arrays, target_arrays, static: FitStatic):
    sp = _params.join(source_arrays, static.source_params)
    tp = _params.join(target_arrays, static.target_params)
    pair = TaskPair(static.source, sp, static.target, tp)
    return static.core(key, src, tgt, pair, *static.settings, static.model)


@functools.cache
def _shared_fit() -> Callable:
    # One jitted function for every factory's own program: its cache holds a compiled
    # program per `FitStatic`.
    return _runtime.jit(_fit_on_params, static_argnums=5,
                        options=_runtime.fit_compiler_options())


def statemap_mapping(pair: TaskPair, core: Callable, settings: tuple, next_state: str,
                     model: DynamicsModel, name: str, min_source: int = 2) -> Mapping:
    """A `Mapping` whose `fit` is `core(key, source [m, 2ds+1], target [n, 2dt+1], pair,
    *settings, model)` (`pair`: the `TaskPair`, its params joined in the fit's program; at
    least `min_source` source rows) and whose `apply` maps source triplets [p, 2ds+1] with
    the fitted state's `statemap`.

    The state must carry `statemap` (`StateMap`), `choice.model_steps` ([] int), `model`
    (the fitted `RidgeDynamics` of `model`) and `target_data` ([n, 2dt+1]).
    """
    source, source_params, target, target_params = pair
    ds, dt = source.state_dim, target.state_dim
    min_t = min_target_rows(dt)
    source_arrays, source_static = _params.split(source_params)
    target_arrays, target_static = _params.split(target_params)
    static = FitStatic(core, source, source_static, target, target_static, tuple(settings),
                       model)
    # XLA:CPU's classic emitters compile the fit faster (`_runtime.fit_compiler_options`).
    own_jit = _runtime.jit(lambda *args: _fit_on_params(*args, static),
                           options=_runtime.fit_compiler_options())
    if is_hashable(static):
        shared = _shared_fit()
        # Traced into a caller's program, the factory's own jit: a trace shared between
        # callers' programs can lower to other text after other programs in the process,
        # and the persistent compilation cache would then miss.
        run = lambda *args: _runtime.call_top_level(
            lambda *a: shared.own(*a, static), own_jit.plain, *args)
    else:  # closed over what cannot be hashed
        run = own_jit

    def fit(key, src, tgt):
        key = check_key("key", key)  # before the jit: one compile for both key kinds
        src, tgt = check_triplets(src, tgt, ds, dt, min_source, min_t)
        # Jitted under an outer transform too: a plain `vmap(fit)` is then one compiled
        # batched program, not the search op by op (inside a `jit`, XLA inlines it).
        return run(key, src, tgt, source_arrays, target_arrays)

    def apply(key, state, src):
        key = check_key("key", key)
        chex.assert_rank(src, 2)
        chex.assert_axis_dimension(src, 1, 2 * ds + 1)
        return sm.transfer_triplets(key, state.statemap, model, state.model, state.target_data,
                                    src, source_params, next_state, state.choice.model_steps)

    return Mapping(name=name, fit=fit, apply=apply)
