"""`rbmtransfer.align.search`: the search recovers a known transform, is deterministic and
composable (jit, vmap), reuses its compiled program, and its core is the mapping's fit;
its bad input is refused before any compile."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol
from align_cases import (
    ACTION_PERM,
    FAST,
    PERM,
    SCALES,
    SIGNS,
    assert_recovered,
    assert_same_choice,
    scale_terms,
    score_terms,
    transformed_copy,
)

from rbmtransfer import align, tasks, transfer
from rbmtransfer.align.search import SearchConfig, to_statemap
from rbmtransfer.tasks import TaskPair


def test_search_recovers_the_inverse_transform_exactly(pair):
    base, bp, st_task, sp, src, tgt = pair
    # The common-scale grid alone (no spread ratios, no polish) holds the true scales; the
    # cubic model's own minimum of the dynamics error lies about 2% from them, where the
    # polish goes.
    m = align.search_mapping(st_task, sp, base, bp, SearchConfig(
        reward_aware=False, spread_scales=False, polish_steps=0))
    st = m.fit(jax.random.key(0), src, tgt)
    # Default settings: 600 scored rows.
    assert_recovered(st, PERM, SIGNS, ACTION_PERM, model_steps=1,
                     terms=score_terms(1500, 600, 2))
    # Equal up to float32 rounding of the grid's factors: a coarse scale (a power of 2)
    # times one factor per sweep (3 sweeps), each factor and each product rounded once.
    scale_roundings = 1 + 2 * 3
    tol.same_math(st.choice.scales, 1.0 / SCALES, terms=scale_roundings)
    assert bool(st.informative) and float(st.ratio) < 0.1
    # Mapped source triplets are the base task's own transitions.
    out = m.apply(jax.random.key(1), st, src[:50])
    d = base.state_dim
    # The scale's roundings, the map's product (a 2-term dot) and the reference's division.
    tol.same_math(out[:, :d], jax.vmap(lambda x: (x / (SIGNS * SCALES))[
        np.argsort(PERM)])(src[:50, :d]), terms=scale_roundings + 3)
    words = align.describe(st)
    assert "far better than its null" in words
    # The rule that decided, with the ratio to 2 significant digits, sides named, and what
    # apply does under the default verdict.
    assert (f"score {float(st.score):.3g} / null {float(st.null_score):.3g} = "
            f"{float(st.ratio):.2g}, below the 0.5 needed") in words
    assert "target.t" in words and "* source.s" in words and " x s" not in words
    assert words.endswith("apply transfers it (verdict='informative').")
    off = align.describe(st, settings=align.SearchSettings(fallback="off"))
    assert off.endswith("there is no fallback (fallback='off'): apply transfers it as it is.")


def test_reward_aware_search_agrees_on_the_synthetic_pair(pair):
    base, bp, st_task, sp, src, tgt = pair
    st = align.search_mapping(st_task, sp, base, bp).fit(jax.random.key(0), src, tgt)
    # Default settings: 600 scored rows.
    tol.same_choice([st.choice.slots, st.choice.actions], [PERM, ACTION_PERM],
                    best=st.top_scores[0], runner_up=st.top_scores[1],
                    terms=score_terms(1500, 600, 2))


def test_same_key_same_result_jit_equals_eager_vmap_equals_loop(pair):
    base, bp, st_task, sp, src, tgt = pair
    m = align.search_mapping(st_task, sp, base, bp,
                             SearchConfig(n_score_rows=300, n_top=2, sweeps=1))
    keys = jax.random.split(jax.random.key(5), 2)
    a = m.fit(keys[0], src, tgt)
    b = m.fit(keys[0], src, tgt)
    c = jax.jit(m.fit)(keys[0], src, tgt)
    # The same compiled fit twice: bit for bit, the whole state.
    tol.same_program(b, a)
    # Jitted by the caller, the fit is inlined into another program; 300 scored rows, the
    # default polish of 30 steps.
    terms, st_terms = score_terms(1500, 300, 2), scale_terms(1500, 300, 2, 30)
    assert_same_choice(a, c, terms=terms, scale_terms=st_terms)
    srcs = jnp.stack([src, src[::-1]])
    tgts = jnp.stack([tgt, tgt[::-1]])
    batched = jax.vmap(m.fit)(keys, srcs, tgts)
    for i in range(2):
        one = m.fit(keys[i], srcs[i], tgts[i])
        assert_same_choice(one, jax.tree.map(lambda x: x[i], batched), terms=terms,
                           scale_terms=st_terms)
    out = jax.jit(m.apply)(keys[1], a, src[:20])
    # The map's product of the same scales (a 2-term dot with a zero); the fill and the
    # action are gathered.
    tol.same_math(out, m.apply(keys[1], a, src[:20]), terms=2)


def test_fits_of_other_transforms_and_factories_reuse_one_compiled_search(pair, compiles):
    base, bp, st_task, sp, src, tgt = pair
    align.search_mapping(st_task, sp, base, bp, FAST).fit(jax.random.key(0), src, tgt)
    # Another secret transform of the same base: the same task object, other params.
    perm, signs, scales, action_perm = [0, 1], [1.0, -1.0], [1.0, 2.0], [0, 1]
    other_task, other_params = transformed_copy(base, bp, np.asarray(scales, np.float32), perm,
                                                np.asarray(signs, np.float32), action_perm)
    assert other_task is st_task
    src2 = transfer.random_triplets(jax.random.key(8), other_task, other_params, 1500)
    np.asarray(src2)
    counter = compiles()
    st = align.search_mapping(other_task, other_params, base, bp, FAST).fit(
        jax.random.key(0), src2, tgt)
    assert counter.count == 0
    # The params are the program's inputs, not constants of the first fit's program.
    assert_recovered(st, perm, signs, action_perm, terms=score_terms(1500, 300, 2))
    # Reward-free random pendulum data hold the scales up to a common factor (the first
    # transform's ratio is 0.25).
    c = jax.tree.map(np.asarray, st.choice)
    tol.within(c.scales[0] / c.scales[1], 2.0, rtol=0.1)
    # A params field that is a Python number is part of the program: a new one compiles.
    counter = compiles()
    align.search_mapping(other_task, other_params, base, bp._replace(m=1.1), FAST).fit(
        jax.random.key(0), src2, tgt)
    assert counter.count >= 1


def test_switching_the_reward_off_gives_the_dynamics_only_search(pair):
    from rbmtransfer.align import search as search_module

    base, bp, st_task, sp, src, tgt = pair
    settings = search_module.check_settings(FAST._replace(reward_aware=True))
    blind = align.search_mapping(st_task, sp, base, bp, FAST)
    a = blind.fit(jax.random.key(2), src, tgt)
    b = jax.jit(lambda k: search_module.search_core(
        k, src, tgt, TaskPair(st_task, sp, base, bp), settings, align.ridge_dynamics(),
        jnp.array(False)))(jax.random.key(2))
    # Two programs (the fit's own jit and options, and the caller's jit of the core): 300
    # scored rows, no polish.
    assert_same_choice(a, b, terms=score_terms(1500, 300, 2),
                       scale_terms=scale_terms(1500, 300, 2, 0))


def test_score_candidates_reproduces_the_search_scores(pair):
    from rbmtransfer.align import search as search_module

    base, bp, st_task, sp, src, tgt = pair
    settings = search_module.check_settings(FAST)
    st = align.search_mapping(st_task, sp, base, bp, settings).fit(jax.random.key(4), src, tgt)
    dyn, ba = jax.jit(lambda k, c: search_module.score_candidates(
        k, src, tgt, c, TaskPair(st_task, sp, base, bp), settings))(jax.random.key(4), st.top)
    # The plain path against the search's shared rollouts, each with its own model fit.
    terms = score_terms(1500, 300, 2)
    tol.same_math(dyn, st.top_scores, terms=terms)
    tol.same_math(dyn[0], st.score, terms=terms)


def test_the_state_carries_its_statemap_and_fallback_is_a_wrapper(pair):
    base, bp, st_task, sp, src, tgt = pair
    settings = FAST._replace(fallback="off")
    inner = align.search_mapping(st_task, sp, base, bp, settings)
    st = inner.fit(jax.random.key(0), src, tgt)
    # One-hot rows times sign times scale: the scales copied, negated or zeroed, no
    # rounding.
    tol.exact(st.statemap, to_statemap(st.choice, 2, 2))
    swapped = align.search.with_choice(st, jax.tree.map(lambda x: x[1], st.top))
    tol.exact(swapped.statemap, to_statemap(swapped.choice, 2, 2))
    key, x = jax.random.key(1), src[:30]
    out = inner.apply(key, st, x)
    # The verdict is a hook: True keeps the inner output, False falls back.
    keep = align.with_fallback(inner, base, bp, "real", decide=lambda s: jnp.array(True))
    drop = align.with_fallback(inner, base, bp, "real", decide=lambda s: jnp.array(False))
    tol.same_program(keep.apply(key, st, x), out)
    tol.exact(drop.apply(key, st, x), tgt[:30])
    assert keep.fit is inner.fit and keep.name == inner.name
    with pytest.raises(ValueError, match="must be an rbmtransfer.mapping.Mapping"):
        align.with_fallback(lambda k, s, x: x, base, bp)


def test_the_experiments_fit_and_apply_with_one_settings_object(pair):
    from rbmtransfer.align import search as search_module
    from rbmtransfer.jobs import aligned

    base, bp, st_task, sp, src, tgt = pair
    settings = SearchConfig(n_score_rows=300, n_top=2, sweeps=1, coarse_scales=[0.5, 1, 2])
    aset = aligned.make_align_setup(TaskPair(st_task, sp, base, bp), 8, 4, 2,
                                    search_settings=settings)
    assert aset.search_settings.coarse_scales == (0.5, 1.0, 2.0)       # checked once
    key = jax.random.key(3)
    # What `aligned.fit_states` runs (the shared core, reward switched on) is the search
    # mapping's own fit.
    core = jax.jit(lambda k: search_module.search_core(
        k, src, tgt, aset.pair, aset.search_settings, aset.model, jnp.array(True)))(key)
    fit = aset.search.fit(key, src, tgt)
    # Two programs: 300 scored rows, the default polish of 30 steps.
    assert_same_choice(fit, core, terms=score_terms(1500, 300, 2),
                       scale_terms=scale_terms(1500, 300, 2, 30))
    # An informative fit transfers the same rows with and without the fallback.
    assert bool(fit.informative)
    tol.same_program(aset.search.apply(key, fit, src[:20]),
                     aset.search_no_fallback.apply(key, fit, src[:20]))


def test_the_search_fits_on_a_method_axis_are_the_fits_one_by_one(pair):
    # The experiments' three search rows (the search, its no-dynamics control, its
    # dynamics-only variant) run as one program over a method axis (`aligned.search_fits`);
    # each row is the search run by itself on that row's inputs.
    from rbmtransfer.align import search as search_module
    from rbmtransfer.jobs import aligned

    base, bp, st_task, sp, src, tgt = pair
    settings = SearchConfig(n_score_rows=300, n_top=2, sweeps=1, coarse_scales=[0.5, 1, 2],
                            polish_steps=5)
    aset = aligned.make_align_setup(TaskPair(st_task, sp, base, bp), 8, 4, 2,
                                    search_settings=settings)
    keys = jax.random.split(jax.random.key(5), 3)
    ds = st_task.state_dim
    perm = jax.random.permutation(jax.random.key(6), src.shape[0])
    sources = jnp.stack([src, src.at[:, ds + 1:].set(src[perm, ds + 1:]), src])
    use = jnp.array([True, True, False])
    axis = jax.jit(lambda k, s, u: aligned.search_fits(k, s, u, aset, tgt))(keys, sources, use)
    one = jax.jit(lambda k, s, u: search_module.search_core(
        k, s, tgt, aset.pair, aset.search_settings, aset.model, u))
    for i in range(3):
        row = jax.tree.map(lambda x: x[i], axis)
        alone = one(keys[i], sources[i], use[i])
        assert_same_choice(row, alone, terms=score_terms(1500, 300, 2),
                           scale_terms=scale_terms(1500, 300, 2, 5))
        tol.same_math(row.null_score, alone.null_score, terms=score_terms(1500, 300, 2))
    # The rows differ: the no-dynamics control's source has no dynamics left to match.
    assert float(axis.ratio[1]) > float(axis.ratio[0])


def test_bad_input_is_rejected_before_any_compile(pair, compiles):
    base, bp, st_task, sp, src, tgt = pair
    cp, cpp = tasks.make("cartpole")
    with pytest.raises(ValueError, match="cannot map 4 source state variables"):
        align.search_mapping(cp, cpp, base, bp)
    m = align.search_mapping(st_task, sp, base, bp)
    # The bad arrays are built first (editing an array compiles small programs of its own).
    key = jax.random.key(0)
    bad_fits = (((src, src[:, :3]), "target must have shape"),
                ((src, tgt[:5]), "target must hold at least"),
                ((src.at[3, 1].set(jnp.nan), tgt), "source must be finite"),
                ((src[:1], tgt), "source must hold at least 2 rows"),
                ((src[:, :3], tgt), "source must have shape"),
                ((src, tgt.at[0, 0].set(jnp.inf)), "target must be finite"))
    counter = compiles()
    for (s, t), msg in bad_fits:
        with pytest.raises(ValueError, match=msg):
            m.fit(key, s, t)
    with pytest.raises(ValueError, match="next_state"):
        align.search_mapping(st_task, sp, base, bp, SearchConfig(next_state="oracle"))
    with pytest.raises(ValueError, match="coarse_scales"):
        align.search_mapping(st_task, sp, base, bp, SearchConfig(coarse_scales=(0.0,)))
    # An impossible settings object: the error names the field and what it expects.
    for bad, msg in ((SearchConfig(n_top=0), r"^settings\.n_top must be positive"),
                     (SearchConfig(n_top=2.0), r"^settings\.n_top must be a positive int"),
                     (SearchConfig(tolerance=0.7), r"^settings\.tolerance must be a "
                                                   r"number in \[0, 0\.5\)"),
                     (SearchConfig(reward_aware=1), r"^settings\.reward_aware must be "
                                                    "True or False"),
                     (SearchConfig(spread_scales=1), r"^settings\.spread_scales must be "
                                                     "True or False"),
                     (SearchConfig(polish_steps=-1), r"^settings\.polish_steps must be "
                                                     "a non-negative integer"),
                     (SearchConfig(polish_steps=True), r"^settings\.polish_steps"),
                     (SearchConfig(polish_lr=0.0), r"^settings\.polish_lr must be "
                                                   "positive"),
                     (SearchConfig(coarse_scales=()), r"^settings\.coarse_scales must be a "
                                                      "non-empty tuple of positive numbers"),
                     ({"n_top": 2}, "^settings must be a SearchConfig, got dict")):
        with pytest.raises(ValueError, match=msg):
            align.search_mapping(st_task, sp, base, bp, bad)
    # Host checks only: XLA built nothing.
    assert counter.count == 0
