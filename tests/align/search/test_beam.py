"""`rbmtransfer.align.search.beam` (and the matched family): the beam and the matching
equal the enumeration where both run, a beam step keeps the best free options, and the
beam under vmap equals a loop."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol
from align_cases import (
    SMALL,
    assert_same_ambiguity,
    assert_same_choice,
    assert_transform_recovered,
    asymmetric_pendulum,
    same_small_choice,
    same_small_choice_up_to_the_mirror,
    scale_terms,
    score_terms,
    synthetic_pair,
)

from rbmtransfer import align, tasks, transfer
from rbmtransfer.align import search as search_module
from rbmtransfer.align.search import SearchConfig
from rbmtransfer.align.search import beam as beam_module
from rbmtransfer.tasks import transformed as tf


@pytest.mark.parametrize("source", ["pendulum", "mountain_car"])
def test_beam_and_matching_equal_the_enumeration_on_the_jobs_pairs(source):
    src_task, sp = tasks.make(source)
    cp, cpp = tasks.make("cartpole")
    k1, k2, k3 = jax.random.split(jax.random.key(0), 3)
    src = transfer.random_triplets(k1, src_task, sp, 1500)
    tgt = transfer.random_triplets(k2, cp, cpp, 2000)
    fits = [align.search_mapping(src_task, sp, cp, cpp, SMALL._replace(search=s)).fit(
        k3, src, tgt) for s in ("exhaustive", "beam", "matched")]
    terms = score_terms(2000, 300, 4)          # 2000 Cart-Pole rows, 300 scored rows
    if source == "pendulum":
        same_small_choice(fits[0], fits[1], 2000, 4)
        # The matching votes each proposal's signs from its action map's effects
        # (`couplings.match_signs`). Pushing Cart-Pole left and right has the same
        # |invariants| up to sampling noise, so the pole's best action map may send both
        # torques to one force, whose two effects cancel exactly: then the sign it proposes
        # is float rounding's, and the matched family holds the enumeration's choice or its
        # mirror image (as on a CPU whose rounding differs).
        same_small_choice_up_to_the_mirror(fits[0], fits[2], 2000, 4)
    else:
        # MC->CP: the best candidates lie within rounding of each other (the fit flags them
        # ambiguous), so which one wins is rounding's choice, not the search's: the beam
        # finds the enumeration's best score and the same verdicts.
        tol.same_math(fits[1].score, fits[0].score, terms=terms)
        assert_same_ambiguity(fits[0], fits[1], margin=SMALL.ambiguity_margin, terms=terms)
        # Both refused (below), the matching picks a different map no better than its null.
        assert not bool(fits[2].informative)
    if source == "pendulum":
        # IP->CP's best rival (its mirror image aside) is far behind: not ambiguous.
        assert bool(fits[0].informative) and not bool(fits[0].ambiguous)
        assert "ambiguous" not in align.describe(fits[0])
    else:
        # MC->CP: no candidate beats its null, whichever way the family is searched.
        assert not bool(fits[0].informative) and not bool(fits[1].informative)


def test_auto_enumerates_small_families_and_matches_wide_ones():
    st = search_module.check_settings(SearchConfig())
    assert search_module.state_maps(2, 4) == 48                                # IP->CP
    assert search_module.state_maps(4, 4) == 384
    assert search_module.resolve_search(st, 2, 4) == "exhaustive"
    assert search_module.resolve_search(st, 4, 4) == "exhaustive"
    assert search_module.resolve_search(st, 5, 5) == "matched"                 # 3840
    assert search_module.resolve_search(st, 8, 8) == "matched"
    # A wider source is the user's call: refused unless the beam is asked for.
    assert search_module.resolve_search(st, 4, 2) == "exhaustive"
    assert search_module.resolve_search(st._replace(search="beam"), 4, 2) == "beam"
    assert search_module._beam_widths(2, 4, 16) == [8, 16]
    assert search_module._beam_widths(4, 2, 16) == [8, 16]
    with pytest.raises(ValueError, match=r"^unknown settings\.search .sinkhorn."):
        search_module.check_settings(SearchConfig(search="sinkhorn"))
    with pytest.raises(ValueError, match=r"^settings\.beam_width must be positive"):
        search_module.check_settings(SearchConfig(beam_width=0))


def _brute_force_beam_step(slots, signs, t, width, dt, score):
    """Every option with either sign, the taken ones ruled out, the best `width` kept (ties
    to the earlier candidate): what `_beam_step` must return."""
    ds = slots.shape[1]
    cands = []
    for m in range(slots.shape[0]):
        for o in range(max(ds, dt)):
            for sg in (1.0, -1.0):
                sl, si = slots[m].copy(), signs[m].copy()
                src, tgt = (t, o) if ds <= dt else (o, t)
                if sl[src] >= 0 or tgt in sl:
                    continue
                sl[src], si[src] = tgt, sg
                cands.append((score(sl, si), len(cands), sl, si))
    best = sorted(cands, key=lambda c: (c[0], c[1]))[:width]
    return np.stack([c[2] for c in best]), np.stack([c[3] for c in best])


@pytest.mark.parametrize("ds,dt", [(3, 4), (4, 4), (4, 2)])
def test_a_beam_step_scores_only_the_free_options_and_keeps_the_best(monkeypatch, ds, dt):
    # A stand-in score of the partial map with many ties, so that the test checks the
    # enumeration and its order (ties go to the earlier candidate) alone. Never -0.0: top_k
    # orders -0.0 below +0.0, and XLA's fast math (make test-rounding) may give either sign
    # to a zero product, which would decide a tie.
    score = lambda sl, si: float(np.sum(np.where(sl >= 0, (sl % 2) * (si + 2.0), 0.0)))
    seen = []

    def fake_scores(scorer, slots, signs, amaps, settings):
        seen.append(slots.shape[0])
        return jnp.sum(jnp.where(slots >= 0, (slots % 2) * (signs + 2.0), 0.0), axis=1)

    # `_beam_step` looks `_partial_scores` up in its own module, not in the package.
    monkeypatch.setattr(beam_module, "_partial_scores", fake_scores)
    scorer = _TargetWidth(dt)
    beam = search_module.Beam(-jnp.ones((1, ds), jnp.int32), jnp.ones((1, ds), jnp.float32),
                              jnp.zeros((1,), jnp.float32))
    step = jax.jit(search_module._beam_step, static_argnums=(0, 2, 3, 4, 5))
    for t, width in enumerate(search_module._beam_widths(ds, dt, 5)):
        want = _brute_force_beam_step(np.asarray(beam.slots), np.asarray(beam.signs), t,
                                      width, dt, score)
        n_before = beam.slots.shape[0]
        beam = step(scorer, beam, t, width, None, None)
        assert seen[-1] == n_before * 2 * (max(ds, dt) - t)     # the free options only
        # Integer-valued stand-in scores: no rounding decides the order.
        tol.exact(beam.slots, want[0])
        tol.exact(beam.signs, want[1])


class _TargetWidth(NamedTuple):
    """What `_beam_step` reads of a scorer."""
    dt: int


def test_beam_and_matching_equal_the_enumeration_on_the_pendulum_pair():
    base, bp = asymmetric_pendulum()
    tr = tf.Transform(np.array([1, 0]), np.array([-1.0, 1.0], np.float32),
                         np.array([2.0, 0.5], np.float32), np.array([1, 0]))
    src_task, sp, src, tgt = synthetic_pair(base, bp, tr, 7, 1500, 1500)
    fits = [align.search_mapping(src_task, sp, base, bp, SMALL._replace(search=s))
            .fit(jax.random.key(0), src, tgt) for s in ("exhaustive", "beam", "matched")]
    same_small_choice(fits[0], fits[1], 1500, 2)
    same_small_choice(fits[0], fits[2], 1500, 2)
    assert_transform_recovered(fits[1], tr, 1500, 300, 2)


def test_the_beam_under_vmap_equals_a_loop():
    base, bp = asymmetric_pendulum()
    tr = tf.Transform(np.array([1, 0]), np.array([-1.0, 1.0], np.float32),
                         np.array([2.0, 0.5], np.float32), np.array([1, 0]))
    src_task, sp, src, tgt = synthetic_pair(base, bp, tr, 8, 800, 800)
    m = align.search_mapping(src_task, sp, base, bp, SMALL._replace(
        search="beam", beam_width=4, n_score_rows=200, reward_aware=False))
    keys = jax.random.split(jax.random.key(9), 2)
    batched = jax.vmap(m.fit, (0, None, None))(keys, src, tgt)
    # 800 target rows, 200 scored rows, no polish.
    terms = score_terms(800, 200, 2)
    for i in range(2):
        one, row = m.fit(keys[i], src, tgt), jax.tree.map(lambda x: x[i], batched)
        assert_same_choice(one, row, terms=terms,
                           scale_terms=scale_terms(800, 200, 2, 0))
        assert_same_ambiguity(one, row, margin=SMALL.ambiguity_margin, terms=terms)
