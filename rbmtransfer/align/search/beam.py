"""`beam_search`: (slots, signs) built one variable at a time, each partial assignment
scored by the dynamics on its mapped variables; polynomial in the state widths, and it also
maps a source with more state variables than the target."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer.align.search.candidates import (
    Correspondence,
    action_maps,
    with_every_action_map,
)
from rbmtransfer.align.search.scale_fit import _coarse_grid
from rbmtransfer.align.search.scoring import (
    _chunked_map,
    _lexicographic,
    _SharedRolloutScorer,
)
from rbmtransfer.align.search.settings import SearchConfig

Array = jax.Array


class Beam(NamedTuple):
    """Partial assignments of `beam_search` (slot -1: not assigned yet, or dropped)."""
    slots: Array              # [b, ds] int32
    signs: Array              # [b, ds] float32
    scores: Array             # [b] lexicographic score of the partial map


def _partial_scores(scorer: _SharedRolloutScorer, slots: Array, signs: Array, amaps: Array,
                    settings: SearchConfig) -> Array:
    """[c] lexicographic score of partial maps `slots`, `signs` [c, ds]: the coarse stage's
    score (best coarse scale of `_coarse_grid` and action map) on the mapped variables
    only."""
    c, ds = slots.shape
    grid = _coarse_grid(scorer, slots, settings.coarse_scales, settings.spread_scales)
    g = grid.shape[1]
    dyn, _, ba = _chunked_map(lambda a, b, k: scorer(a, b, k, amaps),
                              (jnp.repeat(slots, g, 0), jnp.repeat(signs, g, 0),
                               grid.reshape(c * g, ds)), 16)
    tot = _lexicographic(dyn, ba, jnp.max(ba), settings.tolerance)  # [c * g, n_am]
    return jnp.min(tot.reshape(c, g * amaps.shape[0]), axis=1)


def _beam_step(scorer: _SharedRolloutScorer, beam: Beam, t: int, width: int, amaps: Array,
               settings: SearchConfig) -> Beam:
    """Step `t`: every member takes every free option with either sign, the best `width`
    survive. With ds <= dt, source variable t takes a free target slot; else target
    variable t takes a free source variable (MASTER's direction)."""
    b, ds = beam.slots.shape
    dt = scorer.dt
    n_free = max(ds, dt) - t                  # options still free, for every member alike
    if ds <= dt:
        taken = jnp.any(beam.slots[:, :, None] == jnp.arange(dt)[None, None], axis=1)
    else:
        taken = beam.slots >= 0                                             # [b, ds]
    # Only the free options are scored, each member's in increasing order: the survivors
    # of scoring every option with the taken ones ruled out, at a fraction of the cost.
    free = jnp.argsort(taken, axis=1, stable=True)[:, :n_free]              # [b, n_free]
    opt = jnp.repeat(free.reshape(-1), 2)                                   # [b * 2 n_free]
    sign = jnp.tile(jnp.asarray([1.0, -1.0], jnp.float32), b * n_free)
    member = jnp.repeat(jnp.arange(b), 2 * n_free)
    src, tgt = (jnp.full_like(opt, t), opt) if ds <= dt else (opt, jnp.full_like(opt, t))
    rows = jnp.arange(opt.shape[0])
    slots = beam.slots[member].at[rows, src].set(tgt)
    signs = beam.signs[member].at[rows, src].set(sign)
    scores = _partial_scores(scorer, slots, signs, amaps, settings)
    _, keep = jax.lax.top_k(-scores, width)
    return Beam(slots[keep], signs[keep], scores[keep])


def _beam_widths(ds: int, dt: int, width: int) -> list:
    """The beam's size after each step (static): never more than the partial maps there are,
    so every survivor is a valid assignment."""
    n_opt, sizes, b = max(ds, dt), [], 1
    for t in range(min(ds, dt)):
        b = min(width, b * 2 * (n_opt - t))
        sizes.append(b)
    return sizes


def beam_search(scorer: _SharedRolloutScorer, ds: int, n_sa: int,
                settings: SearchConfig) -> Correspondence:
    """The (slots, signs) survivors of a beam search over partial assignments, each with
    every action map: a family (leaves [beam * n_am, ...], action maps fastest) for the
    coarse stage. Its cost grows polynomially in the state widths."""
    amaps = jnp.asarray(action_maps(n_sa, scorer.n_ta))
    beam = Beam(-jnp.ones((1, ds), jnp.int32), jnp.ones((1, ds), jnp.float32),
                jnp.zeros((1,), jnp.float32))
    for t, width in enumerate(_beam_widths(ds, scorer.dt, settings.beam_width)):
        beam = _beam_step(scorer, beam, t, width, amaps, settings)
    return with_every_action_map(beam.slots, beam.signs, amaps)
