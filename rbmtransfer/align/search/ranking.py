"""The finalists ranked: the choice, its runner-up (the best rival that is not its mirror
image) and whether the data can tell the two apart (`is_ambiguous`)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer.align.search.candidates import Correspondence
from rbmtransfer.align.search.scoring import _lexicographic

Array = jax.Array

# Scores below this fraction of the null's are near-perfect fits: the ambiguity margin is
# taken relative to this floor there, not to the (noise-sized) score itself.
NOISE_FLOOR = 0.01


class Finalists(NamedTuple):
    """The `n_top` candidates of the scale fit, with their scores."""
    candidates: Correspondence  # leaves [k, ...]
    dyn: Array                  # [k]
    agreement: Array            # [k]
    best_agreement: Array       # [] the lexicographic band's top


class SearchResult(NamedTuple):
    """What the two-stage search on one set of rows finds."""
    choice: Correspondence
    score: Array              # [] the choice's dynamics error
    agreement: Array          # [] its reward agreement
    top: Correspondence       # leaves [k, ...], best first
    top_scores: Array         # [k] lexicographic
    discrete_scores: Array    # [n_disc]
    runner_up: Correspondence
    runner_up_score: Array    # [] lexicographic; inf when no finalist is a rival


def _rivals(top: Correspondence) -> Array:
    """[k] bool: finalist i differs from the best (`top` row 0) in slots, signs or actions
    and is not its mirror image (same slots, every sign flipped: a mirror-symmetric target
    explains both equally, and either transfers as well)."""
    best = jax.tree.map(lambda x: x[0], top)
    differs = lambda x, y: jnp.any(x != y[None], axis=1)
    mirror = (jnp.all(top.slots == best.slots[None], axis=1)
              & jnp.all(top.signs == -best.signs[None], axis=1))
    return (differs(top.slots, best.slots) | differs(top.signs, best.signs)
            | differs(top.actions, best.actions)) & ~mirror


class _Ranking(NamedTuple):
    scores: Array             # [k] lexicographic, in finalist order
    order: Array              # [k] finalist indices, best first
    top: Correspondence       # leaves [k, ...], the finalists in `order`
    runner_up: Array          # [] position in `order` of the best rival (0 when none)
    runner_up_score: Array    # [] its score (inf when none)


def _ranked(fin: Finalists, tolerance: float, tie_break: Array | None = None,
            margin: float = 0.0) -> _Ranking:
    """The finalists' order and the best one's runner-up (`_rivals`). With `tie_break` [k]
    (the matching's invariant mismatch), the finalists within `margin` of the best score,
    which the dynamics cannot tell apart, come first in its order."""
    tot = _lexicographic(fin.dyn, fin.agreement, fin.best_agreement, tolerance)
    if tie_break is None:
        order = jnp.argsort(tot)
    else:
        tied = tot <= jnp.min(tot) + margin * jnp.abs(jnp.min(tot))
        order = jnp.lexsort((jnp.where(tied, tie_break, tot), ~tied))
    top = jax.tree.map(lambda x: x[order], fin.candidates)
    rival_scores = jnp.where(_rivals(top), tot[order], jnp.inf)
    ru = jnp.argmin(rival_scores)
    return _Ranking(tot, order, top, ru, rival_scores[ru])


def _rank(fin: Finalists, tolerance: float, discrete_scores: Array,
          tie_break: Array | None = None, margin: float = 0.0) -> SearchResult:
    """The finalists best first, the best of them, and its runner-up (`_ranked`)."""
    r = _ranked(fin, tolerance, tie_break, margin)
    best = r.order[0]
    return SearchResult(choice=jax.tree.map(lambda x: x[best], fin.candidates),
                        score=fin.dyn[best], agreement=fin.agreement[best],
                        top=r.top, top_scores=r.scores[r.order],
                        discrete_scores=discrete_scores,
                        runner_up=jax.tree.map(lambda x: x[r.runner_up], r.top),
                        runner_up_score=r.runner_up_score)


def is_ambiguous(best: Array, runner_up: Array, null: Array, margin: float) -> Array:
    """[] bool: the runner-up's score is within `margin` of the best's, the best counted as
    at least `NOISE_FLOOR` of the null's score (below it, gaps are fitting noise)."""
    ref = jnp.maximum(jnp.abs(best), NOISE_FLOOR * jnp.abs(null))
    return runner_up <= best + margin * ref
