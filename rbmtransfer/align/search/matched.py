"""`matched_family`: for wide states, the assignments whose scale-free coupling invariants
(`rbmtransfer.align.couplings`) match best, with their signs."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import tasks
from rbmtransfer.align import couplings as cp
from rbmtransfer.align.search.candidates import (
    Correspondence,
    _num_actions,
    action_maps,
    with_every_action_map,
)
from rbmtransfer.align.search.settings import SearchConfig

Array = jax.Array


class Matched(NamedTuple):
    """A matched family and the invariants it was matched on."""
    family: Correspondence
    source: cp.Couplings
    target: cp.Couplings


def matched_family(source: Array, target_data: Array, source_params, target_params,
                   settings: SearchConfig) -> Matched:
    """The `n_top` slot assignments whose coupling invariants agree best
    (`couplings.match`, a beam of `beam_width`), each with the signs the signed invariants
    vote for, and every action map: a family for the coarse stage, found from all source
    triplets [m, 2ds+1] and target triplets [n, 2dt+1]. The dynamics score then decides
    among them (the invariants break its ties, `_ranked`); the null search scores the same
    family."""
    n_sa, n_ta = _num_actions(source_params), _num_actions(target_params)
    src = cp.couplings(*tasks.from_triplets(source, source_params), n_sa)
    tgt = cp.couplings(*tasks.from_triplets(target_data, target_params), n_ta)
    amaps = jnp.asarray(action_maps(n_sa, n_ta))
    found = cp.match(src, tgt, amaps, settings.beam_width, settings.n_top)
    signs = jax.vmap(cp.match_signs, (None, None, 0, 0))(src, tgt, found.slots,
                                                           amaps[found.actions])
    return Matched(with_every_action_map(found.slots, signs, amaps), src, tgt)
