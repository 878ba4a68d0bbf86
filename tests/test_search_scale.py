"""The scalable search: the beam equals the enumeration where both run, synthetic 4- and
8-variable pairs behind a secret transform are recovered (or flagged ambiguous), a source
wider than the target is mapped, and a tie between rivals is flagged."""
import functools
import importlib.util
import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import align, tasks, transfer
from rbmtransfer.align import search as search_module
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.search import Correspondence, SearchConfig
from rbmtransfer.align.search import beam as beam_module
from rbmtransfer.tasks import transformed as tf
from rbmtransfer.tasks._base import make_task


@functools.cache
def _test_align():
    # The suite imports test files by path (--import-mode=importlib), so load the sibling
    # module that holds the transform the same way.
    path = pathlib.Path(__file__).with_name("test_align.py")
    spec = importlib.util.spec_from_file_location("_test_align_helpers", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def synthetic_pair(base, bp, tr: tf.Transform, seed: int, n_src: int, n_tgt: int):
    src_task, sp = tf.transformed(base, bp, tr)
    k1, k2 = jax.random.split(jax.random.key(seed))
    return (src_task, sp, transfer.random_triplets(k1, src_task, sp, n_src),
            transfer.random_triplets(k2, base, bp, n_tgt))


# Small settings: the tests compare searches and check recovery, not the tuned defaults.
# No scale polish (about half of a search's compile): the tests that check scales keep it.
SMALL = SearchConfig(n_score_rows=300, n_top=4, sweeps=1, coarse_scales=(0.5, 1.0, 2.0),
                       fine_octaves=1.0, polish_steps=0)


def _same_choice(a, b, n_target: int, d: int):
    """Two searches' fits (`SearchState`s) with `SMALL` (300 scored rows, no polish) on
    `n_target` target rows of `d` variables: the same choice (margin-checked against `a`'s
    runner-up), score and scales (`test_align.assert_same_choice`)."""
    ta = _test_align()
    ta.assert_same_choice(a, b, terms=ta.score_terms(n_target, 300, d),
                          scale_terms=ta.scale_terms(n_target, 300, d, 0))


def _same_choice_up_to_the_mirror(a, b, n_target: int, d: int):
    """`_same_choice`, or `b` is `a`'s mirror image: the same slots with every sign flipped
    (with the action map that goes with it), margin-checked against each side's runner-up
    finalist."""
    if np.asarray(b.choice.signs)[0] == np.asarray(a.choice.signs)[0]:
        _same_choice(a, b, n_target, d)
        return
    terms = _test_align().score_terms(n_target, 300, d)
    for st in (a, b):
        tol.same_choice([b.choice.slots, b.choice.signs], [a.choice.slots, -a.choice.signs],
                        best=st.top_scores[0], runner_up=st.top_scores[1], terms=terms)


def _assert_recovered(st, tr: tf.Transform, n_target: int, n_rows: int, d: int,
                      scale_rtol: float | None = None):
    """A search's choice is the secret transform's inverse (`tf.recovered`): slots, signs and
    actions margin-checked against the runner-up finalist's score (`test_align`'s
    `assert_recovered`), and with `scale_rtol` every scale within it of the truth."""
    ta = _test_align()
    ta.assert_recovered(st, tr.perm, tr.signs, tr.action_perm,
                        terms=ta.score_terms(n_target, n_rows, d))
    if scale_rtol is not None:
        tol.within(np.asarray(st.choice.scales), 1.0 / tr.scales, rtol=scale_rtol)


@pytest.mark.parametrize("source", ["pendulum", "mountain_car"])
def test_beam_and_matching_equal_the_enumeration_on_the_jobs_pairs(source):
    src_task, sp = tasks.make(source)
    cp, cpp = tasks.make("cartpole")
    k1, k2, k3 = jax.random.split(jax.random.key(0), 3)
    src = transfer.random_triplets(k1, src_task, sp, 1500)
    tgt = transfer.random_triplets(k2, cp, cpp, 2000)
    fits = [align.search_mapping(src_task, sp, cp, cpp, SMALL._replace(search=s)).fit(
        k3, src, tgt) for s in ("exhaustive", "beam", "matched")]
    ta = _test_align()
    terms = ta.score_terms(2000, 300, 4)          # 2000 Cart-Pole rows, 300 scored rows
    if source == "pendulum":
        _same_choice(fits[0], fits[1], 2000, 4)
        # The matching votes each proposal's signs from its action map's effects
        # (`couplings.match_signs`). Pushing Cart-Pole left and right has the same
        # |invariants| up to sampling noise, so the pole's best action map may send both
        # torques to one force, whose two effects cancel exactly: then the sign it proposes
        # is float rounding's, and the matched family holds the enumeration's choice or its
        # mirror image (as on a CPU whose rounding differs).
        _same_choice_up_to_the_mirror(fits[0], fits[2], 2000, 4)
    else:
        # MC->CP: the best candidates lie within rounding of each other (the fit flags them
        # ambiguous), so which one wins is rounding's choice, not the search's: the beam
        # finds the enumeration's best score and the same verdicts.
        tol.same_math(fits[1].score, fits[0].score, terms=terms)
        ta.assert_same_ambiguity(fits[0], fits[1], margin=SMALL.ambiguity_margin, terms=terms)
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
    # enumeration and its order (ties go to the earlier candidate) alone.
    score = lambda sl, si: float(np.sum(np.where(sl >= 0, (sl % 2) * si, 0.0)))
    seen = []

    def fake_scores(scorer, slots, signs, amaps, settings):
        seen.append(slots.shape[0])
        return jnp.sum(jnp.where(slots >= 0, (slots % 2) * signs, 0.0), axis=1)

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


def twin_decays():
    """Two identical, independent decaying variables pushed by one force: swapping them
    explains the data exactly as well, so the search cannot tell the two apart."""
    def dynamics(key, s, a, p):
        return 0.9 * s + 0.05 * p.action_values[a]

    box = jnp.ones((2,), jnp.float32)
    return (make_task("twin_decays", 2, dynamics, lambda s, a, s2, p: jnp.float32(0.0),
                      lambda s2, p: jnp.bool_(False)),
            tf.TwinParams(jnp.array([-1.0, 0.0, 0.5], jnp.float32), 50, -box, box))


def test_a_tie_between_rivals_is_flagged_and_not_trusted():
    task, p = twin_decays()
    k1, k2 = jax.random.split(jax.random.key(1))
    src = transfer.random_triplets(k1, task, p, 1000)
    tgt = transfer.random_triplets(k2, task, p, 1000)
    m = align.search_mapping(task, p, task, p, SMALL._replace(reward_aware=False,
                                                               fallback="real",
                                                               verdict="trusted"))
    st = m.fit(jax.random.key(2), src, tgt)
    assert bool(st.informative) and bool(st.ambiguous)
    slots = {tuple(np.asarray(st.choice.slots)), tuple(np.asarray(st.runner_up.slots))}
    assert slots == {(0, 1), (1, 0)}
    assert "ambiguous: the runner-up" in align.describe(st)
    # The "trusted" verdict does not transfer an ambiguous fit.
    tol.exact(m.apply(jax.random.key(3), st, src[:20]), tgt[:20])


def _finalists(scores, slots, signs, actions):
    n = len(scores)
    c = Correspondence(jnp.asarray(slots, jnp.int32), jnp.asarray(signs, jnp.float32),
                       jnp.ones((n, 2)), jnp.asarray(actions, jnp.int32), jnp.ones(n, jnp.int32))
    return search_module.Finalists(c, jnp.asarray(scores, jnp.float32), jnp.full(n, 0.5),
                                   jnp.float32(0.5))


def test_the_runner_up_is_the_best_rival_and_the_mirror_is_no_rival():
    # Row 1 is row 0's mirror image (every sign flipped) at the same score; row 2 differs in
    # its actions only, 5% behind; row 3 swaps the slots.
    slots = [[0, 1], [0, 1], [0, 1], [1, 0]]
    signs = [[1, -1], [-1, 1], [1, -1], [1, -1]]
    actions = [[0, 1], [1, 0], [0, 0], [0, 1]]
    res = search_module._rank(_finalists([1.0, 1.0, 1.05, 1.5], slots, signs, actions),
                              0.005, jnp.zeros(4))
    # The scores are written here: the ranking only orders and copies them (plus 0 out of
    # band), so no rounding touches the runner-up or its score.
    tol.exact(res.runner_up_score, np.float32(1.05))
    tol.exact(res.runner_up.actions, np.array([0, 0]))
    # Only the mirror is left: no rival at all.
    res = search_module._rank(_finalists([1.0, 1.0], slots[:2], signs[:2], actions[:2]),
                              0.005, jnp.zeros(2))
    tol.exact(res.runner_up_score, np.inf)
    tol.exact(res.runner_up, jax.tree.map(lambda x: x[0], res.top))


def test_ambiguity_margin_by_hand():
    amb = lambda b, r, n: bool(search_module.is_ambiguous(jnp.float32(b), jnp.float32(r),
                                                          jnp.float32(n), 0.1))
    assert amb(1.0, 1.05, 100.0) and not amb(1.0, 1.2, 100.0)       # within 10% of 1.0
    assert not amb(1.0, np.inf, 100.0)
    # A near-perfect fit (1e-4, null 1): the margin is 10% of the floor 0.01 = 1e-3.
    assert amb(1e-4, 9e-4, 1.0) and not amb(1e-4, 1.2e-3, 1.0)


def pendulum_with_a_passenger():
    """The asymmetric pendulum with a third variable that decays on its own: a source wider
    than the pendulum, whose extra variable has no target counterpart."""
    pend, p = tasks.make("pendulum")
    p = p._replace(action_values=jnp.array([-10.0, 4.0], jnp.float32))
    box = jnp.concatenate([p.reset_high, jnp.ones((1,), jnp.float32)])

    def dynamics(key, s, a, pp):
        own = pend.dynamics(key, s[:2], a, p._replace(action_values=pp.action_values))
        return jnp.concatenate([own, 0.5 * s[2:]])

    task = make_task("pendulum_passenger", 3, dynamics,
                     lambda s, a, s2, pp: pend.reward(s[:2], a, s2[:2], p),
                     lambda s2, pp: pend.terminated(s2[:2], p))
    return task, tf.TwinParams(p.action_values, p.max_steps, -box, box), pend, p


def test_a_wider_source_maps_each_target_variable_from_one_source_variable():
    base3, p3, pend, pp = pendulum_with_a_passenger()
    tr = tf.Transform(np.array([2, 0, 1]), np.array([1.0, -1.0, 1.0], np.float32),
                         np.array([1.0, 2.0, 0.5], np.float32), np.array([1, 0]))
    src_task, sp = tf.transformed(base3, p3, tr)
    k1, k2 = jax.random.split(jax.random.key(4))
    src = transfer.random_triplets(k1, src_task, sp, 1500)
    tgt = transfer.random_triplets(k2, pend, pp, 1500)
    with pytest.raises(ValueError, match='search="beam"'):
        align.search_mapping(src_task, sp, pend, pp)
    # Scales are not checked: without the reward, the nearly linear random pendulum data
    # hold both variables' scales only up to a common factor.
    m = align.search_mapping(src_task, sp, pend, pp, SMALL._replace(search="beam",
                                                                     reward_aware=False))
    st = m.fit(jax.random.key(5), src, tgt)
    # Source variable 0 is the passenger (dropped); 1 and 2 are the pendulum's 0 and 1.
    # 1500 pendulum target rows, 300 scored rows.
    tol.same_choice([st.choice.slots, st.choice.signs[1:], st.choice.actions],
                    [np.array([-1, 0, 1]), tr.signs[1:], tr.action_perm],
                    best=st.top_scores[0], runner_up=st.top_scores[1],
                    terms=_test_align().score_terms(1500, 300, 2))
    assert bool(st.informative) and " * source.s0" not in align.describe(st)
    assert m.apply(jax.random.key(6), st, src[:7]).shape == (7, 5)


def test_beam_and_matching_equal_the_enumeration_on_the_pendulum_pair():
    base, bp = _test_align().asymmetric_pendulum()
    tr = tf.Transform(np.array([1, 0]), np.array([-1.0, 1.0], np.float32),
                         np.array([2.0, 0.5], np.float32), np.array([1, 0]))
    src_task, sp, src, tgt = synthetic_pair(base, bp, tr, 7, 1500, 1500)
    fits = [align.search_mapping(src_task, sp, base, bp, SMALL._replace(search=s))
            .fit(jax.random.key(0), src, tgt) for s in ("exhaustive", "beam", "matched")]
    _same_choice(fits[0], fits[1], 1500, 2)
    _same_choice(fits[0], fits[2], 1500, 2)
    _assert_recovered(fits[1], tr, 1500, 300, 2)


def confidently_wrong(st, tr: tf.Transform) -> bool:
    """The fit would be transferred (informative, not ambiguous) yet its slots, signs or
    actions are wrong: what the ambiguity flag exists to prevent."""
    return bool(st.informative & ~st.ambiguous) and not tf.recovered(st.choice, tr)[0]


@pytest.mark.parametrize("search", ["exhaustive", "matched", "beam"])
def test_cartpole_behind_a_secret_transform_is_recovered(search):
    base, bp = tf.asymmetric_cartpole()
    tr = tf.random_transform(1, 4, 3)
    src_task, sp, src, tgt = synthetic_pair(base, bp, tr, 1, 3000, 2000)
    st = align.search_mapping(src_task, sp, base, bp, SearchConfig(search=search)).fit(
        jax.random.key(1), src, tgt)
    # Slots, signs and actions exact, every scale within 10% of the truth (2000 target
    # rows, the default 600 scored rows).
    _assert_recovered(st, tr, 2000, 600, 4, scale_rtol=0.1)
    assert bool(st.informative)


def test_only_a_two_valued_source_reward_switches_the_agreement_on():
    th = lambda r: sm.reward_thresholds(jnp.asarray(r, jnp.float32), jnp.zeros(3))
    binary = [1.0] * 50 + [-1.0] * 50
    assert bool(th(binary).source_varies)
    tol.exact(th(binary).source_mid, 0.0)                 # half of -1 + 1: exact
    # A third value (a continuous reward): its midrange is an arbitrary level, so no.
    assert not bool(th(binary[:-1] + [0.5]).source_varies)
    # Two values, but one on fewer than 1% of the rows.
    assert not bool(th([1.0] * 200 + [-1.0]).source_varies)


class _Rows(NamedTuple):
    s_tm1: jax.Array


class _Model(NamedTuple):
    s_scale: jax.Array


class _Spreads(NamedTuple):
    """What `_coarse_grid` reads of a scorer."""
    rows: _Rows
    mstate: _Model


def test_the_coarse_grid_by_hand():
    # Source spreads (std) 2 and 0.5; target spreads 1, 4, 10.
    scorer = _Spreads(_Rows(jnp.array([[-2.0, 0.5], [2.0, -0.5]], jnp.float32)),
                      _Model(jnp.array([1.0, 4.0, 10.0], jnp.float32)))
    slots = jnp.array([[0, 1], [2, 0]], jnp.int32)
    grid = search_module._coarse_grid(scorer, slots, (0.5, 2.0), spread=True)
    assert grid.shape == (2, 4, 2)
    # Common scales, then times each variable's target/source spread ratio: a standard
    # deviation of 2 rows, a division and a product, a few roundings each.
    tol.same_math(grid[0], np.array([[0.5, 0.5], [2.0, 2.0], [0.25, 4.0], [1.0, 16.0]]),
                  terms=8)
    tol.same_math(grid[1], np.array([[0.5, 0.5], [2.0, 2.0], [2.5, 1.0], [10.0, 4.0]]),
                  terms=8)
    # The common scales times ones: copies.
    tol.exact(search_module._coarse_grid(scorer, slots, (0.5, 2.0), False), grid[:, :2])


def test_twin_cartpoles_behind_a_secret_transform_are_recovered():
    # 8 variables: 8! x 2^8 x 27 candidates; auto proposes from the coupling invariants.
    base, bp = tf.twin_cartpole()
    tr = tf.random_transform(0, 8, 3)
    src_task, sp, src, tgt = synthetic_pair(base, bp, tr, 0, 3000, 2000)
    st = align.search_mapping(src_task, sp, base, bp, SMALL).fit(jax.random.key(0), src, tgt)
    # Slots, signs and actions exact (SMALL has no scale polish: scales within 25%); 2000
    # target rows, 300 scored rows.
    _assert_recovered(st, tr, 2000, 300, 8, scale_rtol=0.25)
    assert bool(st.informative)


def test_the_twin_cartpole_built_first_inside_a_jit_keeps_concrete_params(monkeypatch):
    # A fresh cache, so this call builds the pair; the cache must not keep the trace's values.
    monkeypatch.setattr(tf, "_twin_cartpole", functools.cache(tf._twin_cartpole.__wrapped__))
    out = jax.jit(lambda x: x + tf.twin_cartpole()[1].reset_high.sum())(jnp.float32(1.0))
    task, params = tf.twin_cartpole()
    assert task is tf.twin_cartpole()[0]
    for leaf in jax.tree.leaves(params):
        assert not isinstance(leaf, jax.core.Tracer)
    # A sum of 8 float32 0.05s and 1.
    tol.same_math(out, 1.0 + 8 * 0.05, terms=9)
    tol.exact(params.reset_low, -params.reset_high)


def test_the_beam_under_vmap_equals_a_loop():
    base, bp = _test_align().asymmetric_pendulum()
    tr = tf.Transform(np.array([1, 0]), np.array([-1.0, 1.0], np.float32),
                         np.array([2.0, 0.5], np.float32), np.array([1, 0]))
    src_task, sp, src, tgt = synthetic_pair(base, bp, tr, 8, 800, 800)
    m = align.search_mapping(src_task, sp, base, bp, SMALL._replace(
        search="beam", beam_width=4, n_score_rows=200, reward_aware=False))
    keys = jax.random.split(jax.random.key(9), 2)
    batched = jax.vmap(m.fit, (0, None, None))(keys, src, tgt)
    ta = _test_align()
    # 800 target rows, 200 scored rows, no polish.
    terms = ta.score_terms(800, 200, 2)
    for i in range(2):
        one, row = m.fit(keys[i], src, tgt), jax.tree.map(lambda x: x[i], batched)
        ta.assert_same_choice(one, row, terms=terms,
                              scale_terms=ta.scale_terms(800, 200, 2, 0))
        ta.assert_same_ambiguity(one, row, margin=SMALL.ambiguity_margin, terms=terms)
