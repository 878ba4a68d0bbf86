"""`search_mapping` and `master_mapping`: the search on the scored rows and on its null (the
same rows with `s'` permuted across rows: no dynamics left to match), the `SearchState` it
learns, and `describe`, its verdict in words. A fit no better than its null (or, with
`verdict="trusted"`, an ambiguous one) gives way to the fallback (`rbmtransfer.align.fallback`)."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer._checks import check_key
from rbmtransfer.align import couplings as cp
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.adapter import statemap_mapping
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.align.fallback import VERDICTS, with_fallback
from rbmtransfer.align.search.beam import beam_search
from rbmtransfer.align.search.candidates import (
    Correspondence,
    _num_actions,
    candidate_family,
    to_statemap,
)
from rbmtransfer.align.search.matched import Matched, matched_family
from rbmtransfer.align.search.ranking import SearchResult, _rank, is_ambiguous
from rbmtransfer.align.search.scale_fit import (
    _coarse_stage,
    _finalists,
    _polish,
    _sweep_plan,
    _sweep_variable,
)
from rbmtransfer.align.search.scoring import _null_rows, _scoring_setup, _SharedRolloutScorer
from rbmtransfer.align.search.settings import (
    MASTER_SETTINGS,
    SearchConfig,
    check_settings,
    check_widths,
    resolve_search,
)
from rbmtransfer.mapping import Mapping
from rbmtransfer.tasks.pair import TaskPair, pair_of

Array = jax.Array


class SearchState(NamedTuple):
    """What `search_mapping(...).fit` learns (a pytree; leading seed axis when vmapped).

    Attributes:
        choice: the chosen `Correspondence`.
        statemap: its `StateMap` (what `apply` maps with).
        score: [] its dynamics error (normalised; lower is better).
        reward_agreement: [] its balanced accuracy (0.5 = no information).
        null_score: [] the best dynamics error of the same search on `s'`-permuted rows.
        ratio: [] `score / null_score`.
        informative: [] bool, `ratio < max_null_ratio`.
        ambiguous: [] bool, a rival (`runner_up`) scores within
          `SearchConfig.ambiguity_margin` of the choice: the data cannot tell them apart,
          so the `verdict="trusted"` fallback does not transfer it.
        runner_up: the best finalist that differs from the choice in slots, signs or
          actions and is not its mirror image (the choice itself when there is none).
        runner_up_score: [] its lexicographic score (inf when there is none).
        top: `Correspondence` [n_top, ...], the best candidates after the scale fit, best
          first (matched: the invariants order the dynamics' ties; where `refined_mapping`
          starts).
        top_scores: [n_top] their lexicographic scores.
        discrete_scores: [n_discrete] best coarse-stage score per (slots, signs, actions)
          candidate, in `candidate_family` order (beam, matched: their family's order; a
          diagnostic).
        model: the fitted target `RidgeDynamics`.
        target_data: [n, 2dt+1] the real target triplets (fills and fallback).
    """
    choice: Correspondence
    statemap: sm.StateMap
    score: Array
    reward_agreement: Array
    null_score: Array
    ratio: Array
    informative: Array
    ambiguous: Array
    runner_up: Correspondence
    runner_up_score: Array
    top: Correspondence
    top_scores: Array
    discrete_scores: Array
    model: RidgeDynamics
    target_data: Array


def _candidates(scorer: _SharedRolloutScorer, ds: int, n_sa: int,
                settings: SearchConfig) -> Correspondence:
    """The discrete family the coarse stage scores: enumerated, or a beam's survivors."""
    if resolve_search(settings, ds, scorer.dt) == "exhaustive":
        return candidate_family(ds, scorer.dt, n_sa, scorer.n_ta)
    return beam_search(scorer, ds, n_sa, settings)


def _search(scorer: _SharedRolloutScorer, ds: int, n_sa: int, settings: SearchConfig,
            matched: Matched | None = None) -> SearchResult:
    """The search on one set of rows: the candidates (`matched`'s family, else
    `_candidates`), the coarse stage, then the scale fit."""
    family = _candidates(scorer, ds, n_sa, settings) if matched is None else matched.family
    coarse = _coarse_stage(scorer, family, settings.coarse_scales, settings.spread_scales,
                           settings.tolerance)
    fin = _finalists(family, coarse, settings.n_top)
    plan = _sweep_plan(family.slots.shape[1], settings.fine_octaves, settings.sweeps)
    if plan is not None:
        fin, _ = jax.lax.scan(
            lambda f, inp: (_sweep_variable(scorer, f, *inp, settings.tolerance), None),
            fin, plan)
    # The matching's mismatch of each finalist (slots and actions: no scale changes it).
    tie_break = None if matched is None else jax.vmap(cp.mismatch, (None, None, 0, 0))(
        matched.source, matched.target, fin.candidates.slots, fin.candidates.actions)
    if settings.polish_steps > 0:
        fin = _polish(scorer, fin, settings.polish_steps, settings.polish_lr,
                      settings.tolerance, tie_break)
    return _rank(fin, settings.tolerance, coarse.discrete_scores, tie_break,
                 settings.ambiguity_margin)


def search_core(key: Array, source: Array, target_data: Array, pair: TaskPair,
                settings: SearchConfig, model: DynamicsModel,
                use_reward: Array | None = None) -> SearchState:
    """Pure, jittable `fit` of `search_mapping` on the `TaskPair` `pair` (no host checks).

    `use_reward` ([] bool, may be traced) switches a reward-aware search's reward agreement
    off (False gives the dynamics-only choice), so that both variants can share one vmapped
    call."""
    source_task, source_params, target, target_params = pair
    k_rows, k_null = jax.random.split(check_key("key", key))
    setup = _scoring_setup(k_rows, source, target_data, pair, settings, model, use_reward)
    scorer = setup.scorer
    matched = None
    if resolve_search(settings, source_task.state_dim, target.state_dim) == "matched":
        matched = matched_family(source, target_data, source_params, target_params, settings)
    # The real rows and the null's, searched in one vmapped call.
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), (scorer.rows, scorer.thresholds),
                        _null_rows(k_null, setup, use_reward))
    out = jax.vmap(lambda r, t: _search(scorer._replace(rows=r, thresholds=t),
                                        source_task.state_dim, _num_actions(source_params),
                                        settings, matched))(*both)
    res, null = (jax.tree.map(lambda x: x[i], out) for i in range(2))
    ratio = res.score / jnp.maximum(null.score, 1e-12)
    return SearchState(choice=res.choice, statemap=to_statemap(res.choice, target.state_dim,
                                                               scorer.n_ta),
                       score=res.score, reward_agreement=res.agreement,
                       null_score=null.score, ratio=ratio,
                       informative=ratio < settings.max_null_ratio,
                       ambiguous=is_ambiguous(res.top_scores[0], res.runner_up_score,
                                              null.score, settings.ambiguity_margin),
                       runner_up=res.runner_up,
                       runner_up_score=res.runner_up_score, top=res.top,
                       top_scores=res.top_scores, discrete_scores=res.discrete_scores,
                       model=scorer.mstate, target_data=target_data)


def search_mapping(source, source_params=None, target=None, target_params=None,
                   settings: SearchConfig = SearchConfig(), *,
                   model: DynamicsModel | None = None, name: str = "search") -> Mapping:
    """A `Mapping` that searches the candidate family for the source->target correspondence.

    Args:
        source, source_params: the source task (its `state_dim`, action values and, when
          `settings.reward_aware`, its `reward` function label the source triplets).
        target, target_params: the target task (`state_dim`, action values, `reward`,
          `terminated`).
          Or a `TaskPair` as `source` in place of the four (the rest then by keyword).
        settings: `SearchConfig`, checked whole here.
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name.

    Returns:
        `Mapping` with `fit(key, source [m, 2ds+1], target [n, 2dt+1]) -> SearchState` and
        `apply(key, state, source [p, 2ds+1]) -> [p, 2dt+1]` (physical units), wrapped by
        `with_fallback(..., settings.fallback)` with `settings.verdict`.

    Raises:
        ValueError: (at once) more source than target state variables for an exhaustive
          or matched search, bad settings; (in `fit`, before any compile) triplets of the
          wrong width, fewer than 2 source rows (matched: `couplings.min_rows`) or too few
          target rows for the model, non-finite values.
    """
    pair = pair_of("search_mapping", source, source_params, target, target_params)
    source, source_params, target, target_params = pair
    settings = check_settings(settings)
    how = resolve_search(settings, source.state_dim, target.state_dim)
    if how != "beam":
        check_widths(source.state_dim, target.state_dim)
    min_source = cp.min_rows(source.state_dim, _num_actions(source_params)) if (
        how == "matched") else 2
    model = ridge_dynamics() if model is None else model

    inner = statemap_mapping(pair, search_core, (settings,), settings.next_state, model, name,
                             min_source)
    return with_fallback(inner, target, target_params, settings.fallback, model=model,
                         decide=VERDICTS[settings.verdict])


def master_mapping(source, source_params=None, target=None, target_params=None,
                   settings: SearchConfig = MASTER_SETTINGS, *,
                   model: DynamicsModel | None = None, name: str = "master") -> Mapping:
    """MASTER's own form: variables copied with a sign and no rescaling (scale 1). `settings`
    give the rest (default `MASTER_SETTINGS`: dynamics error alone); its scale fields are
    set to `coarse_scales=(1.0,)`, `fine_octaves=0`, `spread_scales=False`,
    `polish_steps=0`. A `TaskPair` as `source` may replace the four task arguments."""
    pair = pair_of("master_mapping", source, source_params, target, target_params)
    settings = check_settings(settings)._replace(coarse_scales=(1.0,), fine_octaves=0.0,
                                                 spread_scales=False, polish_steps=0)
    return search_mapping(*pair, settings, model=model, name=name)


def with_choice(state: SearchState, choice: Correspondence) -> SearchState:
    """`state` with another `choice` and the `StateMap` that goes with it (the two never
    drift apart)."""
    dt, n_ta = state.statemap.matrix.shape[0], state.statemap.action_probs.shape[1]
    return state._replace(choice=choice, statemap=to_statemap(choice, dt, n_ta))


def _words(c: Correspondence, sn, tn) -> str:
    """One hard candidate in words: "target.t2 <- +0.771 * source.s0; ...; actions source.a0
    -> target.a2, ..." (source variables without a slot are left out)."""
    parts = [f"target.{tn[int(j)]} <- {'+' if g > 0 else '-'}{k:.3g} * source.{sn[i]}"
             for i, (j, g, k) in enumerate(zip(c.slots, c.signs, c.scales)) if j >= 0]
    acts = ", ".join(f"source.a{i} -> target.a{int(j)}" for i, j in enumerate(c.actions))
    return f"{'; '.join(parts)}; actions {acts}"


def _null_verdict(state: SearchState, threshold: float) -> str:
    """The null test's sentence, with the rule that decided it."""
    rule = (f"score {float(state.score):.3g} / null {float(state.null_score):.3g} = "
            f"{float(state.ratio):.2g}")
    if bool(state.informative):
        return (f"it explains the mapped source transitions far better than its null "
                f"({rule}, below the {threshold:.2g} needed)")
    return (f"it is no better than its null ({rule}, not below the {threshold:.2g} needed): "
            "the source's dynamics do not match the target's under any candidate; "
            "transferred samples would be noise")


def _fallback_words(state: SearchState, settings: SearchConfig) -> str:
    """What `apply` does with this fit under `settings` (`fallback.VERDICTS`)."""
    if settings.fallback == "off":
        return "there is no fallback (fallback='off'): apply transfers it as it is"
    distrusted = not bool(state.informative) or (
        settings.verdict == "trusted" and bool(state.ambiguous))
    if distrusted:
        return (f"apply hands the fallback's samples instead (fallback={settings.fallback!r}, "
                f"verdict={settings.verdict!r})")
    return f"apply transfers it (verdict={settings.verdict!r})"


def describe(state: SearchState, source_names=None, target_names=None,
             settings: SearchConfig | None = None) -> str:
    """The chosen correspondence, its verdict and what `apply` does with it, in plain words
    (host side, one seed), e.g. "target.t2 <- +0.771 * source.s0; ...; it explains the mapped
    source transitions far better than its null (score 0.05 / null 0.41 = 0.12, below the
    0.5 needed); apply transfers it (verdict='informative')".

    Args:
        state: one seed's `SearchState`.
        source_names, target_names: the state variables' names (default s0.., t0..).
        settings: the `SearchConfig` the search ran with (default `SearchConfig()`): its
          `max_null_ratio`, `fallback` and `verdict` are stated.
    """
    st = SearchConfig() if settings is None else check_settings(settings)
    c, ru = (jax.tree.map(np.asarray, x) for x in (state.choice, state.runner_up))
    sn = source_names or [f"s{i}" for i in range(len(c.slots))]
    tn = target_names or [f"t{j}" for j in range(state.statemap.matrix.shape[0])]
    text = (f"{_words(c, sn, tn)}; reward agreement {float(state.reward_agreement):.2f}; "
            f"{_null_verdict(state, st.max_null_ratio)}")
    if bool(state.ambiguous):
        best = float(state.top_scores[0])
        gap = 100.0 * (float(state.runner_up_score) - best) / max(abs(best), 1e-12)
        text += (f"; ambiguous: the runner-up ({_words(ru, sn, tn)}) scores within "
                 f"{gap:.2g}% of it, so the data cannot tell the two apart")
    return f"{text}; {_fallback_words(state, st)}."
