"""Each candidate's per-variable scales: a coarse common scale (or it times each
variable's spread ratio), then, for the `n_top` finalists, coordinate descent over each
variable's scale on a grid and an Adam polish of the log-scales. One source step may span 1
to `statemap.MAX_MODEL_STEPS` target-model steps; each candidate takes the best number."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rbmtransfer.align import statemap as sm
from rbmtransfer.align.search.candidates import Correspondence, _state_family, to_statemap
from rbmtransfer.align.search.ranking import Finalists, _ranked
from rbmtransfer.align.search.scoring import (
    _chunked_map,
    _lexicographic,
    _SharedRolloutScorer,
)

Array = jax.Array


class CoarseStage(NamedTuple):
    """Stage 1: every discrete candidate at every common coarse scale ([n_disc, g])."""
    dyn: Array                # [n_disc, g] dynamics error
    model_steps: Array        # [n_disc, g] int32
    agreement: Array          # [n_disc, g] reward agreement
    best_agreement: Array     # [] the best agreement seen (the lexicographic band's top)
    best_scale: Array         # [n_disc] int32 index of each candidate's best coarse scale
    discrete_scores: Array    # [n_disc] each candidate's best lexicographic score
    scales: Array             # [n_state, g, ds] the scales of each state map's coarse grid


def _spread_ratios(scorer: _SharedRolloutScorer) -> Array:
    """[ds, dt] each target variable's spread over each source variable's (the target
    data's state standard deviation over the scored source rows'): the scale that matches
    their ranges."""
    src = jnp.std(scorer.rows.s_tm1, axis=0)
    return scorer.mstate.s_scale[None, :] / jnp.where(src > 1e-8, src, 1.0)[:, None]


def _coarse_grid(scorer: _SharedRolloutScorer, slots: Array, coarse: tuple,
                 spread: bool) -> Array:
    """[n_state, g, ds] the coarse stage's scales for state maps `slots` [n_state, ds]: every
    common scale, and with `spread` also every common scale times each variable's spread
    ratio to its slot (scales that differ widely between variables are out of reach of one
    common scale)."""
    common = jnp.asarray(coarse, jnp.float32)[None, :, None] * jnp.ones(slots.shape)[:, None]
    if not spread:
        return common
    ratio = _spread_ratios(scorer)[jnp.arange(slots.shape[1])[None, :], slots]  # [n_state, ds]
    return jnp.concatenate([common, common * ratio[:, None, :]], axis=1)


def _coarse_stage(scorer: _SharedRolloutScorer, family: Correspondence, coarse: tuple,
                  spread: bool, tolerance: float) -> CoarseStage:
    """Every (slots, signs) at every coarse scale (`_coarse_grid`), all action maps at
    once."""
    n_disc, ds = family.slots.shape
    n_am = scorer.n_ta ** family.actions.shape[1]
    st_slots, st_signs, amaps = _state_family(family, n_am)
    grid = _coarse_grid(scorer, jnp.asarray(st_slots), coarse, spread)
    n_state, g = grid.shape[:2]
    amaps = jnp.asarray(amaps)
    sl = jnp.repeat(jnp.asarray(st_slots), g, 0)
    sg = jnp.repeat(jnp.asarray(st_signs), g, 0)
    dyn, k, ba = _chunked_map(lambda a, b, c: scorer(a, b, c, amaps),
                              (sl, sg, grid.reshape(n_state * g, ds)), 16)
    # [n_state * g, n_am] -> [n_disc, g] in family order (state-major, action maps fastest).
    per = lambda x: x.reshape(n_state, g, n_am).transpose(0, 2, 1).reshape(n_disc, g)
    dyn, k, ba = per(dyn), per(k), per(ba)
    ba_ref = jnp.max(ba)
    tot = _lexicographic(dyn, ba, ba_ref, tolerance)
    return CoarseStage(dyn, k, ba, ba_ref, jnp.argmin(tot, axis=1), jnp.min(tot, axis=1),
                       grid)


def _finalists(family: Correspondence, stage: CoarseStage, n_top: int) -> Finalists:
    """The `n_top` best discrete candidates, each at its best coarse scale."""
    k = min(n_top, family.slots.shape[0])
    _, top_idx = jax.lax.top_k(-stage.discrete_scores, k)
    pick = lambda x: jnp.asarray(x)[top_idx]
    gi = stage.best_scale[top_idx]
    n_am = family.slots.shape[0] // stage.scales.shape[0]
    cur = Correspondence(pick(family.slots), pick(family.signs),
                         stage.scales[top_idx // n_am, gi], pick(family.actions),
                         stage.model_steps[top_idx, gi])
    return Finalists(cur, stage.dyn[top_idx, gi], stage.agreement[top_idx, gi],
                     stage.best_agreement)


def _sweep_plan(ds: int, fine_octaves: float, sweeps: int):
    """(variable [sweeps*ds], factors [sweeps*ds, nf]) of the coordinate descent: a
    half-octave grid over +-fine_octaves on the first sweep, then eighth-octave steps over
    +-half an octave; None when `fine_octaves` is 0."""
    n_half_octaves = int(round(2 * fine_octaves))
    if n_half_octaves == 0:
        return None
    coarse_f = 2.0 ** (np.arange(-n_half_octaves, n_half_octaves + 1) / 2.0)
    fine_f = 2.0 ** (np.arange(-4, 5) / 8.0)
    grids = [coarse_f] + [fine_f] * (sweeps - 1)
    nf = max(len(f) for f in grids)
    # Every sweep's factors padded to one length (repeating 1.0) so one scan runs them.
    table = np.stack([np.concatenate([f, np.ones(nf - len(f))]) for f in grids])
    return (jnp.asarray(np.tile(np.arange(ds), sweeps)),
            jnp.asarray(np.repeat(table, ds, axis=0), jnp.float32))


def _sweep_variable(scorer: _SharedRolloutScorer, fin: Finalists, i: Array, factors: Array,
                    tolerance: float) -> Finalists:
    """One coordinate-descent step: variable `i`'s scale times each of `factors` [nf], every
    finalist keeping its best."""
    cur = fin.candidates
    k, ds = cur.scales.shape
    nf = factors.shape[0]
    scales = jnp.repeat(cur.scales[:, None, :], nf, axis=1)
    col = jnp.arange(ds) == i
    scales = scales * jnp.where(col[None, None, :], factors[None, :, None], 1.0)
    rep = lambda x: jnp.repeat(x[:, None], nf, 1).reshape((k * nf,) + x.shape[1:])
    # One chunk for the default n_top * nf = 72 candidates: padding to two chunks of 64
    # cost almost half of each sweep.
    dyn, st, ba = _chunked_map(
        scorer.one, (rep(cur.slots), rep(cur.signs), scales.reshape(k * nf, ds),
                     rep(cur.actions)), 128)
    dyn, st, ba = dyn.reshape(k, nf), st.reshape(k, nf), ba.reshape(k, nf)
    ba_ref = jnp.maximum(fin.best_agreement, jnp.max(ba))
    j = jnp.argmin(_lexicographic(dyn, ba, ba_ref, tolerance), axis=1)
    r = jnp.arange(k)
    cur = cur._replace(scales=scales[r, j], model_steps=st[r, j])
    return Finalists(cur, dyn[r, j], ba[r, j], ba_ref)


def _polish(scorer: _SharedRolloutScorer, fin: Finalists, steps: int, lr: float,
            tolerance: float, tie_break: Array | None = None) -> Finalists:
    """Adam on the log-scales of the best finalist and its runner-up (what the choice and
    the ambiguity flag rest on), and with `tie_break` [k] of the finalist it ranks first
    too, of their dynamics error (`statemap.dynamics_error`, model steps held); each keeps
    whichever of its grid and polished scales scores better lexicographically (the polish
    sees no reward agreement)."""
    opt = optax.adam(lr)

    def loss(log_scales, c):
        smap = to_statemap(c._replace(scales=jnp.exp(log_scales)), scorer.dt, scorer.n_ta)
        return sm.dynamics_error(scorer.model, scorer.mstate, smap, scorer.rows, c.model_steps)

    def descend(c):
        def step(carry, _):
            x, o = carry
            u, o = opt.update(jax.grad(loss)(x, c), o)
            return (x + u, o), None
        x0 = jnp.log(c.scales)
        return jnp.exp(jax.lax.scan(step, (x0, opt.init(x0)), None, length=steps)[0][0])

    ranked = _ranked(fin, tolerance)
    idx = ranked.order[jnp.stack([0, ranked.runner_up])]
    if tie_break is not None:
        # The grid leaves coupled scales off, which can bury the invariants' favourite.
        idx = jnp.concatenate([idx, jnp.argmin(tie_break)[None]])
    cur = jax.tree.map(lambda x: x[idx], fin.candidates)
    scales = jax.vmap(descend)(cur)
    dyn, st, ba = jax.vmap(scorer.one)(cur.slots, cur.signs, scales, cur.actions)
    ba_ref = jnp.maximum(fin.best_agreement, jnp.max(ba))
    better = (_lexicographic(dyn, ba, ba_ref, tolerance)
              < _lexicographic(fin.dyn[idx], fin.agreement[idx], ba_ref, tolerance))
    put = lambda old, new: old.at[idx].set(
        jnp.where(better.reshape((-1,) + (1,) * (new.ndim - 1)), new, old[idx]))
    cand = fin.candidates._replace(scales=put(fin.candidates.scales, scales),
                                   model_steps=put(fin.candidates.model_steps, st))
    return Finalists(cand, put(fin.dyn, dyn), put(fin.agreement, ba), ba_ref)
