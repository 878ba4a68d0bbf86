"""`map_set_mapping`: a transfer through one map or a union of maps, chosen from target data.

The map that explains the dynamics best may teach the target learner least: on Mountain Car
2D -> 3D the injective search finds an exact one-axis embedding (x <- x, vx <- v, the other
axis filled from real target states), whose samples never reach the 3D goal (x and y both
high); MASTER's one-to-many map (x and y both from x) reaches it but is only approximate
(no 3D action pushes both axes). The maps considered (`MAPS`):

- "injective": the injective search's choice (`search_mapping`'s `search_core`);
- "other": its best finalist on another set of target slots (for MC3D, the other axis;
  the choice itself where no finalist differs);
- "one_to_many": the one-to-many search's choice (`search.many`);

and the options (`OPTIONS`) are each map alone and every union of them. A union splits the
source rows among its maps (row i through its (i mod m)-th map): the same budget, p rows in,
p rows out.

The choice, from target data only (the fitted target model and the target's own `reward`
and `terminated`; no real rollout, no learner): an option is *eligible* when each of its
maps passed its null test and its transferred set can teach (`guard.coverage` without its
optimism clause: a terminal row, a reward spread or a constant positive reward; at -1 a step
every option's set would teach by LSPI's optimism alike), relaxed in that order where no option
is; among the eligible, the lowest dynamics error (the mean of its maps' scores, each on
the target model) wins, ties to the earlier option. `describe_map_set` says why in words.
"""
from __future__ import annotations

import itertools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime, tasks
from rbmtransfer._checks import check_array, check_key
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.adapter import statemap_mapping
from rbmtransfer.align.dynamics import DynamicsModel, ridge_dynamics
from rbmtransfer.align.search.candidates import _num_actions, to_statemap
from rbmtransfer.align.search.many import ManyState, check_many, many_core
from rbmtransfer.align.search.many_mapping import many_apply, many_words
from rbmtransfer.align.search.search import SearchState, _words, search_core
from rbmtransfer.align.search.settings import (
    MASTER_SETTINGS,
    SearchConfig,
    check_settings,
    check_widths,
    resolve_search,
)
from rbmtransfer.guard.choice import coverage
from rbmtransfer.tasks.pair import pair_of

Array = jax.Array

MAPS = ("injective", "other", "one_to_many")
# Every non-empty subset of `MAPS`, singles first.
OPTIONS = tuple(c for r in range(1, len(MAPS) + 1) for c in itertools.combinations(MAPS, r))


def option_name(option: tuple) -> str:
    return "+".join(option)


class MapSetState(NamedTuple):
    """What `map_set_mapping(...).fit` learns (a pytree).

    Attributes:
        search: the injective search's `SearchState`.
        many: the one-to-many search's `ManyState`.
        other: the `Correspondence` of "other" (a finalist of `search.top`).
        map_scores: [3] each map's dynamics error (`MAPS` order).
        map_informative: [3] bool, each map passed its null test.
    """
    search: SearchState
    many: ManyState
    other: object
    map_scores: Array
    map_informative: Array


class MapSetDecision(NamedTuple):
    """Why `decide` kept the option it kept (`OPTIONS` order in each [7] field).

    Attributes:
        choice: [] int32 index into `OPTIONS`.
        terminal_fraction: [7] share of terminal rows of each option's set.
        teaches: [7] bool (`guard.coverage`).
        informative: [7] bool, every map of the option passed its null test.
        dynamics: [7] mean dynamics error of the option's maps.
    """
    choice: Array
    terminal_fraction: Array
    teaches: Array
    informative: Array
    dynamics: Array


class MapSetMapping(NamedTuple):
    """A `Mapping` (`name`, `fit`, `apply`) plus `decide(key, state, source) -> (triplets,
    MapSetDecision)` and `options(key, state, source) -> [7, p, 2dt+1]`, every option's set."""
    name: str
    fit: Callable
    apply: Callable
    decide: Callable
    options: Callable


def _other(state: SearchState):
    """The best finalist of `state.top` on another set of target slots (else the choice)."""
    key = lambda s: jnp.sort(s, axis=-1)
    differs = jnp.any(key(state.top.slots) != key(state.choice.slots)[None], axis=1)
    i = jnp.argmax(differs)
    pick = jnp.where(jnp.any(differs), i, 0)
    return jax.tree.map(lambda x: x[pick], state.top), jnp.where(
        jnp.any(differs), state.top_scores[pick], state.score)


def _option_sets(outs: Array) -> Array:
    """[7, p, w] every option's rows from each map's transfer `outs` [3, p, w]."""
    p = outs.shape[1]
    rows = jnp.arange(p)
    sets = []
    for opt in OPTIONS:
        idx = jnp.asarray([MAPS.index(m) for m in opt], jnp.int32)
        sets.append(outs[idx[rows % len(opt)], rows])
    return jnp.stack(sets)


def _masks() -> np.ndarray:
    return np.asarray([[m in opt for m in MAPS] for opt in OPTIONS], np.float32)


def _choose(teaches: Array, informative: Array, dynamics: Array) -> Array:
    """[] int32: the lowest `dynamics` among the informative options that teach (relaxed:
    informative, then all)."""
    both = informative & teaches
    eligible = jnp.where(jnp.any(both), both, jnp.where(jnp.any(informative), informative,
                                                         jnp.ones_like(informative)))
    return jnp.argmin(jnp.where(eligible, dynamics, jnp.inf)).astype(jnp.int32)


def _transfers(g, key: Array, state: MapSetState, src: Array) -> Array:
    """[3, p, 2dt+1] the source rows `src` through each map of `MAPS`."""
    pair, settings, model = g
    s, m = state.search, state.many
    dt, n_ta = pair.target.state_dim, _num_actions(pair.target_params)
    inj = lambda smap, steps: sm.transfer_triplets(key, smap, model, s.model, s.target_data,
                                                   src, pair.source_params,
                                                   settings.next_state, steps)
    return jnp.stack([
        inj(s.statemap, s.choice.model_steps),
        inj(to_statemap(state.other, dt, n_ta), state.other.model_steps),
        many_apply(key, m.statemap, m.choice, model, m.model, m.target_data, src,
                   pair.source_params, settings.next_state)])


def _decide(g, key: Array, state: MapSetState, src: Array):
    """(the kept set [p, 2dt+1], `MapSetDecision`)."""
    pair = g[0]
    sets = _option_sets(_transfers(g, key, state, src))
    term, _, teaches, _ = jax.vmap(lambda x: coverage(
        tasks.label(x, pair.target, pair.target_params), optimism=False))(sets)
    masks = jnp.asarray(_masks())
    informative = jnp.all(jnp.where(masks > 0, state.map_informative[None], True), axis=1)
    dynamics = masks @ state.map_scores / jnp.sum(masks, axis=1)
    choice = _choose(teaches, informative, dynamics)
    return sets[choice], MapSetDecision(choice, term, teaches, informative, dynamics)


def map_set_mapping(source, source_params=None, target=None, target_params=None,
                    settings: SearchConfig = SearchConfig(),
                    many_settings: SearchConfig = MASTER_SETTINGS, *,
                    model: DynamicsModel | None = None, name: str = "map_set"
                    ) -> MapSetMapping:
    """A transfer through the best of single maps and their unions (module docstring).

    Args:
        source, source_params, target, target_params: the two tasks (or a `TaskPair`); the
          source no wider than the target, the target with at least as many actions.
        settings: the injective search's `SearchConfig`.
        many_settings: the one-to-many search's (default `MASTER_SETTINGS`).
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name.

    Returns:
        `MapSetMapping`: `fit(key, source, target) -> MapSetState`, `apply(key, state,
        source [p, 2ds+1]) -> [p, 2dt+1]` (the kept option's rows), `decide` (with its
        `MapSetDecision`) and `options` (every option's rows).

    Raises:
        ValueError: (at once) a source wider than the target, fewer target than source
          actions, bad settings; (in `fit`) triplets of the wrong width or too few.
    """
    pair = pair_of("map_set_mapping", source, source_params, target, target_params)
    settings, many_settings = check_settings(settings), check_settings(many_settings,
                                                                        "many_settings")
    ds, dt = pair.source.state_dim, pair.target.state_dim
    if resolve_search(settings, ds, dt) != "beam" or ds > dt:
        check_widths(ds, dt)
    check_many(_num_actions(pair.source_params), _num_actions(pair.target_params))
    model = ridge_dynamics() if model is None else model
    inj = statemap_mapping(pair, search_core, (settings,), settings.next_state, model, name)
    many = statemap_mapping(pair, many_core, (many_settings,), many_settings.next_state,
                            model, name)
    g = (pair, settings, model)
    decide = _checked(_runtime.jit(lambda k, st, x: _decide(g, k, st, x)), ds)
    options = _checked(_runtime.jit(lambda k, st, x: _option_sets(_transfers(g, k, st, x))),
                       ds)
    return MapSetMapping(name, _fit_fn(inj, many), lambda *a: decide(*a)[0], decide, options)


def _fit_fn(inj, many):
    """`fit(key, source, target) -> MapSetState`: both searches, then "other"."""
    def fit(key, src, tgt):
        k_inj, k_many = jax.random.split(check_key("key", key))
        s, m = inj.fit(k_inj, src, tgt), many.fit(k_many, src, tgt)
        other, other_score = _other(s)
        return MapSetState(s, m, other, jnp.stack([s.score, other_score, m.score]),
                           jnp.stack([s.informative, s.informative, m.informative]))
    return fit


def _checked(run, ds: int):
    """`run(key, state, source)` after host checks of the key and the source rows."""
    def call(key, state, src):
        src = check_array("source", src, ndim=2, shape=(None, 2 * ds + 1), min_len=1)
        return run(check_key("key", key), state, src)
    return call


def describe_map_set(state: MapSetState, decision: MapSetDecision, source_names=None,
                     target_names=None, source_actions=None, target_actions=None) -> str:
    """The kept option, its maps and why, in words (host side, one seed)."""
    names = dict(source_names=source_names, target_names=target_names)
    dt = state.search.statemap.matrix.shape[0]
    tn = target_names or [f"t{j}" for j in range(dt)]
    sn = source_names or [f"s{i}" for i in range(len(np.asarray(state.search.choice.slots)))]
    maps = {"injective": _words(jax.tree.map(np.asarray, state.search.choice), sn, tn),
            "other": _words(jax.tree.map(np.asarray, state.other), sn, tn),
            "one_to_many": many_words(state.many.choice, source_actions=source_actions,
                                      target_actions=target_actions, **names)}
    d = jax.tree.map(np.asarray, decision)
    c = int(d.choice)
    opt = OPTIONS[c]
    lines = [f"kept {option_name(opt)!r}: " + " | ".join(f"{m}: {maps[m]}" for m in opt)]
    why = (f"its set holds {100 * float(d.terminal_fraction[c]):.3g}% terminal rows "
           f"({'it teaches' if d.teaches[c] else 'it cannot teach'}) and its maps' mean "
           f"dynamics error is {float(d.dynamics[c]):.3g}")
    rule = ("the lowest among the informative options that teach" if d.teaches[c]
            and d.informative[c] else "no informative option teaches: the lowest left")
    others = "; ".join(f"{option_name(o)}: {100 * float(t):.3g}% terminal, error {float(e):.3g}"
                       f"{'' if i else ', fails its null'}"
                       for o, t, e, i in zip(OPTIONS, d.terminal_fraction, d.dynamics,
                                             d.informative))
    return f"{lines[0]}; {why}, {rule}. Options: {others}."
