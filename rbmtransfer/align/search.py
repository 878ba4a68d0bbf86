"""`search_mapping`: a discrete search for the inter-task correspondence (MASTER style).

Taylor, Kuhlmann & Stone ("Autonomous transfer for reinforcement learning", AAMAS 2008) fit
a one-step model of the target task on a few random target transitions, enumerate the
mappings of state variables and actions, and keep the one under which the model best explains
the mapped source transitions. Here:

- Candidates: every injective assignment of the source state variables to target variables,
  each with a sign, and every map of source actions to target actions; or, for wide states,
  the assignments whose scale-free coupling invariants match best
  (`rbmtransfer.align.couplings`, `matched_family`), or the survivors of a beam search over
  partial assignments scored by the dynamics (`beam_search`; `SearchSettings.search`). Each
  candidate's per-variable scales are fitted for it: a coarse scale first (common to all
  variables, or that times each variable's spread ratio), then, for the `n_top` best
  candidates, coordinate descent over each variable's scale on a grid, then a gradient
  polish of the log-scales (`SearchSettings`). One source step may span 1 to
  `statemap.MAX_MODEL_STEPS` target-model steps (tasks with different time steps); each
  candidate takes the number that scores best. MASTER itself does not rescale
  (`master_mapping`).
- Score (`rbmtransfer.align.statemap`): the target model's normalised error on the mapped
  changes `s' - s`, with a collapse penalty. With `reward_aware` the choice is
  lexicographic: first the candidates whose reward agreement (source reward against the
  target's own termination/reward of the mapped transition) is within `tolerance` of the
  best, then the lowest dynamics error among them. Plain triplets carry no rewards, so the
  factory labels the source triplets with the source task's own `reward`.
- Null: the same search on the same source rows with their `s'` permuted across rows (no
  dynamics left to match). `state.informative` is `score / null_score < max_null_ratio`;
  when it is False, `describe(state)` says so and the mapping's fallback
  (`rbmtransfer.align.fallback`) replaces the transferred samples. So it does when a rival
  candidate scores as well as the choice (`state.ambiguous`).

All candidates of a stage are scored in one vmapped call; `fit` and `apply` are pure and
jittable and vmap over seeds. Every candidate family, grid and threshold is static.
"""
from __future__ import annotations

import itertools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rbmtransfer import tasks, transfer
from rbmtransfer._checks import (
    check_choice,
    check_fields,
    check_key,
    is_count,
    is_count_or_zero,
    is_number,
)
from rbmtransfer.align import couplings as cp
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.adapter import statemap_mapping
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.align.fallback import FALLBACKS, VERDICTS, with_fallback
from rbmtransfer.mapping import Mapping

Array = jax.Array

# A lexicographic loss: what a candidate outside the reward-agreement band adds to its score.
_OUT_OF_BAND = 1e6
# Scores below this fraction of the null's are near-perfect fits: the ambiguity margin is
# taken relative to this floor there, not to the (noise-sized) score itself.
NOISE_FLOOR = 0.01


class Correspondence(NamedTuple):
    """One member of the candidate family (leaves may carry a leading candidate axis).

    Attributes:
        slots: [ds] int32 target variable of each source variable.
        signs: [ds] float32 +-1.
        scales: [ds] float32 > 0.
        actions: [n_source_actions] int32 target action of each source action.
        model_steps: [] int32 target-model steps one source step spans
          (1..`statemap.MAX_MODEL_STEPS`), chosen by the score.
    """
    slots: Array
    signs: Array
    scales: Array
    actions: Array
    model_steps: Array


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
          `SearchSettings.ambiguity_margin` of the choice: the data cannot tell them apart,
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


class SearchSettings(NamedTuple):
    """The static settings of `search_mapping` (hashable; the README says how they were
    chosen).

    Attributes:
        reward_aware: choose lexicographically by reward agreement, then dynamics error;
          False: dynamics error alone.
        coarse_scales: common scales every discrete candidate is scored at first.
        fine_octaves: half-width (octaves) of each variable's first half-octave scale grid
          in the second stage (0: no per-variable scale fit).
        sweeps: coordinate-descent sweeps over the variables in the second stage (after the
          first, eighth-octave steps over half an octave either side).
        n_top: discrete candidates carried into the second stage (kept in `state.top`).
        tolerance: reward-agreement band of the lexicographic choice, in [0, 0.5).
        max_null_ratio: `state.informative` is `score / null_score < max_null_ratio`.
        n_score_rows: random source triplets the candidates are scored on.
        next_state: "mapped" (the source's `s'` mapped, the unmapped target variables
          completed by the target model) or "model" (the target model's `s'`).
        fallback: what `apply` returns when the fit is not informative:
          "model_episodes", "real" or "off" (`rbmtransfer.align.fallback`).
        target_outcome: what "good in the target" means for the reward agreement:
          "terminated" (not terminated) or "reward" (reward above the data's midrange).
        ambiguity_margin: `state.ambiguous` when the runner-up's lexicographic score is
          within this fraction of the choice's (`is_ambiguous`).
        verdict: when the fallback replaces the transfer (`fallback.VERDICTS`):
          "informative" (the fit fails its null) or "trusted" (it fails its null or is
          ambiguous). The default is "informative": on IP->CP the flag trips on fits whose
          transfer works, so refusing them is the user's call.
        search: which (slots, signs) the scale fit starts from: "exhaustive" (the whole
          `candidate_family`), "matched" (`matched_family`: the `n_top` assignments whose
          coupling invariants match best, with their signs; polynomial in the state
          widths), "beam" (`beam_search`: partial assignments scored by the dynamics,
          polynomial too; also maps a source with more state variables than the target,
          dropping the rest) or "auto" (exhaustive up to `max_exhaustive` (slots, signs)
          state maps, which covers every pair of up to 4 variables, else matched; a wider
          source is refused, since dropping variables is the user's call).
        beam_width: partial assignments the beam (or the matching's beam) keeps per step
          (narrower beams lose the right one: a partial map is judged with the other
          variables unknown).
        max_exhaustive: the most (slots, signs) state maps "auto" enumerates.
        spread_scales: the coarse stage also scores every common scale times each
          variable's spread ratio (target state spread over source state spread), so that
          variables whose scales differ widely are within reach.
        polish_steps: Adam steps on the log-scales of the best finalist and its runner-up
          of their dynamics error after the grid sweeps (0: none). The grid's
          eighth-octave steps leave coupled scales (a position and its velocity) up to 20%
          off; a polished scale is kept only where the lexicographic score improves.
        polish_lr: the polish's Adam learning rate (in log-scale units).
    """
    reward_aware: bool = True
    coarse_scales: tuple = (0.25, 0.5, 1.0, 2.0, 4.0)
    fine_octaves: float = 2.0
    sweeps: int = 3
    n_top: int = 8
    tolerance: float = 0.005
    max_null_ratio: float = 0.5
    n_score_rows: int = 600
    next_state: str = "mapped"
    fallback: str = "model_episodes"
    target_outcome: str = "terminated"
    ambiguity_margin: float = 0.1
    verdict: str = "informative"
    search: str = "auto"
    beam_width: int = 64
    max_exhaustive: int = 512
    spread_scales: bool = True
    polish_steps: int = 30
    polish_lr: float = 0.05


# How the discrete candidates are found (`SearchSettings.search`).
SEARCHES = ("auto", "exhaustive", "matched", "beam")

# MASTER's own form: scale 1, dynamics error alone (`master_mapping`).
MASTER_SETTINGS = SearchSettings(reward_aware=False, coarse_scales=(1.0,), fine_octaves=0.0,
                                 spread_scales=False, polish_steps=0)


def check_settings(settings: SearchSettings) -> SearchSettings:
    """The settings, checked whole (at factory time, before any trace); `coarse_scales` as
    floats. Raises a ValueError naming the first bad field and what it expects."""
    check_fields(settings, SearchSettings, _settings_rules)
    check_choice("next_state", settings.next_state, ("mapped", "model"))
    check_choice("target_outcome", settings.target_outcome, ("terminated", "reward"))
    check_choice("fallback", settings.fallback, FALLBACKS)
    check_choice("search", settings.search, SEARCHES)
    check_choice("verdict", settings.verdict, tuple(VERDICTS))
    return settings._replace(coarse_scales=tuple(float(s) for s in settings.coarse_scales))


def _scales(x) -> tuple:
    return tuple(x) if isinstance(x, (tuple, list)) else ()


def _settings_rules(st: SearchSettings):
    return (
        ("reward_aware", isinstance(st.reward_aware, bool), "True or False"),
        ("spread_scales", isinstance(st.spread_scales, bool), "True or False"),
        ("coarse_scales", bool(_scales(st.coarse_scales))
         and all(is_number(s) and s > 0 for s in _scales(st.coarse_scales)),
         "a non-empty tuple of positive numbers"),
        ("fine_octaves", is_number(st.fine_octaves) and st.fine_octaves >= 0, "a number >= 0"),
        ("sweeps", is_count(st.sweeps), "a positive integer"),
        ("n_top", is_count(st.n_top), "a positive integer"),
        ("tolerance", is_number(st.tolerance) and 0 <= st.tolerance < 0.5,
         "a number in [0, 0.5)"),
        ("max_null_ratio", is_number(st.max_null_ratio) and st.max_null_ratio > 0,
         "a positive number"),
        ("n_score_rows", is_count(st.n_score_rows), "a positive integer"),
        ("ambiguity_margin", is_number(st.ambiguity_margin) and st.ambiguity_margin >= 0,
         "a number >= 0"),
        ("beam_width", is_count(st.beam_width), "a positive integer"),
        ("max_exhaustive", is_count(st.max_exhaustive), "a positive integer"),
        ("polish_steps", is_count_or_zero(st.polish_steps), "a non-negative integer"),
        ("polish_lr", is_number(st.polish_lr) and st.polish_lr > 0, "a positive number"),
    )


def check_widths(ds: int, dt: int) -> None:
    """Raises when `ds` source state variables cannot map injectively into `dt`."""
    if ds > dt:
        raise ValueError(f"cannot map {ds} source state variables injectively into {dt} target "
                         "variables; the source must not have more state variables than the "
                         "target, or use SearchSettings(search=\"beam\"), which maps each "
                         "target variable from one source variable and drops the rest")


def action_maps(n_sa: int, n_ta: int) -> np.ndarray:
    """[n_ta ** n_sa, n_sa] int32 every map of source actions to target actions (the last
    source action varies fastest)."""
    maps = list(itertools.product(range(n_ta), repeat=n_sa))
    return np.asarray(maps, np.int32).reshape(len(maps), n_sa)


def state_maps(ds: int, dt: int) -> int:
    """The number of (slots, signs) of `candidate_family` (0 when ds > dt): what the coarse
    stage's cost grows with, since the action maps share each state map's rollouts."""
    return math.perm(dt, ds) * 2 ** ds if ds <= dt else 0


def resolve_search(settings: SearchSettings, ds: int, dt: int) -> str:
    """"exhaustive", "matched" or "beam": what `settings.search` means for these widths."""
    if settings.search != "auto":
        return settings.search
    small = state_maps(ds, dt) <= settings.max_exhaustive
    return "exhaustive" if small or ds > dt else "matched"


def candidate_family(ds: int, dt: int, n_sa: int, n_ta: int) -> Correspondence:
    """Every (slots, signs, actions) candidate, scales 1: leaves [n_discrete, ...] (NumPy).

    >>> fam = candidate_family(2, 4, 2, 3)
    >>> fam.slots.shape[0]        # 12 injective slot pairs x 4 signs x 9 action maps
    432
    """
    check_widths(ds, dt)
    maps = action_maps(n_sa, n_ta)
    states = [(sl, sg) for sl in itertools.permutations(range(dt), ds)
              for sg in itertools.product((1.0, -1.0), repeat=ds)]
    n_state, n_am = len(states), maps.shape[0]
    slots = np.asarray([sl for sl, _ in states], np.int32).reshape(n_state, ds)
    signs = np.asarray([sg for _, sg in states], np.float32).reshape(n_state, ds)
    n = n_state * n_am
    return Correspondence(np.repeat(slots, n_am, 0), np.repeat(signs, n_am, 0),
                          np.ones((n, ds), np.float32), np.tile(maps, (n_state, 1)),
                          np.ones((n,), np.int32))


def to_statemap(c: Correspondence, dt: int, n_ta: int) -> sm.StateMap:
    """The `StateMap` of one hard candidate: `matrix[slots[i], i] = signs[i] * scales[i]`."""
    onehot = jax.nn.one_hot(c.slots, dt, dtype=jnp.float32)            # [ds, dt]
    matrix = (onehot * (c.signs * c.scales)[:, None]).T                # [dt, ds]
    mapped = jnp.clip(jnp.sum(onehot, axis=0), 0.0, 1.0)
    return sm.StateMap(matrix=matrix, offset=jnp.zeros((dt,), jnp.float32), mapped=mapped,
                       action_probs=jax.nn.one_hot(c.actions, n_ta, dtype=jnp.float32))


def with_choice(state: SearchState, choice: Correspondence) -> SearchState:
    """`state` with another `choice` and the `StateMap` that goes with it (the two never
    drift apart)."""
    dt, n_ta = state.statemap.matrix.shape[0], state.statemap.action_probs.shape[1]
    return state._replace(choice=choice, statemap=to_statemap(choice, dt, n_ta))


def _words(c: Correspondence, sn, tn) -> str:
    """One hard candidate in words: "t2 <- +0.771 x s0; ...; actions a0 -> a2, ..."
    (source variables without a slot are left out)."""
    parts = [f"{tn[int(j)]} <- {'+' if g > 0 else '-'}{k:.3g} x {sn[i]}"
             for i, (j, g, k) in enumerate(zip(c.slots, c.signs, c.scales)) if j >= 0]
    acts = ", ".join(f"a{i} -> a{int(j)}" for i, j in enumerate(c.actions))
    return f"{'; '.join(parts)}; actions {acts}"


def describe(state: SearchState, source_names=None, target_names=None) -> str:
    """The chosen correspondence and its verdict in plain words (host side, one seed), e.g.
    "t2 <- +0.771 x s0; t3 <- +0.5 x s1; actions a0 -> a2, a1 -> a0; ... far better than
    its null (...)" or "... it is NO better than its null (...)", and, when the fit is
    ambiguous, "ambiguous: the runner-up ... scores within X% of it"."""
    c, ru = (jax.tree.map(np.asarray, x) for x in (state.choice, state.runner_up))
    sn = source_names or [f"s{i}" for i in range(len(c.slots))]
    tn = target_names or [f"t{j}" for j in range(state.statemap.matrix.shape[0])]
    ratio = float(state.ratio)
    verdict = (f"it explains the mapped source transitions far better than its null "
               f"(score {float(state.score):.3g} vs {float(state.null_score):.3g}, ratio "
               f"{ratio:.2f})" if bool(state.informative) else
               f"it is NO better than its null (score {float(state.score):.3g} vs "
               f"{float(state.null_score):.3g}, ratio {ratio:.2f}): the source's dynamics do "
               "not match the target's under any candidate; transferred samples would be "
               "noise")
    text = f"{_words(c, sn, tn)}; reward agreement {float(state.reward_agreement):.2f}; " \
           f"{verdict}"
    if bool(state.ambiguous):
        best = float(state.top_scores[0])
        gap = 100.0 * (float(state.runner_up_score) - best) / max(abs(best), 1e-12)
        text += (f"; ambiguous: the runner-up ({_words(ru, sn, tn)}) scores within "
                 f"{gap:.1f}% of it, so the data cannot tell the two apart and the "
                 "fallback does not trust it")
    return text + "."


class _SharedRolloutScorer(NamedTuple):
    """The search's fast evaluation of `statemap.normalised_error` and the reward agreement:
    the work that does not depend on the action map (mapping the states, the model's
    rollouts under each target action, the target labels) is done once per state map and
    shared by all action maps. Tested equal to `statemap.dynamics_error` and
    `statemap.reward_agreement`."""
    model: DynamicsModel
    mstate: RidgeDynamics
    rows: sm.ScoredTransitions
    thresholds: sm.RewardThresholds
    target: Any
    target_params: Any
    dt: int
    n_ta: int
    reward_aware: bool
    target_outcome: str

    def state_part(self, slots, signs, scales, row_actions):
        """The mapped rows under one state map, with the model's rollouts and the target
        labels for each option of `row_actions` [n_opts, n] (a target action per row)."""
        smap = to_statemap(Correspondence(slots, signs, scales, jnp.zeros((1,), jnp.int32), 1),
                           self.dt, self.n_ta)
        ms = jax.vmap(sm.map_states, (None, 0, 0))
        s0 = ms(smap, self.rows.s_tm1, self.rows.fill_tm1)
        s1 = ms(smap, self.rows.s_t, self.rows.fill_t)
        onehot = jax.nn.one_hot(row_actions, self.n_ta, dtype=jnp.float32)
        roll = jax.vmap(jax.vmap(sm.rollout_changes, (None, None, 0, 0)),
                        (None, None, None, 0))
        pred = roll(self.model, self.mstate, s0, onehot)             # [n_opts, n, K, dt]
        if self.reward_aware:
            rew, term = jax.vmap(lambda a: sm.target_outcomes(
                self.target, self.target_params, s0, a, s1))(row_actions)   # [n_opts, n]
            good = sm.target_good(self.thresholds, rew, term, self.target_outcome)
        else:
            good = jnp.zeros(row_actions.shape, bool)
        return smap.mapped, s1 - s0, sm.box_weights(self.mstate, s0), pred, good

    def __call__(self, slots, signs, scales, action_maps, per_map: bool = False):
        """(dynamics error [n_am], model steps [n_am], reward agreement [n_am]) of one state
        map (slots, signs, scales [ds]) under each action map of `action_maps` [n_am, n_sa].

        The model is rolled out under every target action once and shared by the action
        maps, or with `per_map` under each map's own actions (cheaper for one or two maps)."""
        n_am, n = action_maps.shape[0], self.rows.a_tm1.shape[0]
        ta = action_maps[:, self.rows.a_tm1]                          # [n_am, n]
        if per_map:
            opts, pick = ta, jnp.broadcast_to(jnp.arange(n_am)[:, None], (n_am, n))
        else:
            opts, pick = jnp.broadcast_to(jnp.arange(self.n_ta)[:, None], (self.n_ta, n)), ta
        mapped, change, w, pred, good = self.state_part(slots, signs, scales, opts)
        rows = jnp.arange(n)
        sel = pred[pick, rows[None, :]]                               # [n_am, n, K, dt]
        ks = jnp.arange(1, sm.MAX_MODEL_STEPS + 1)

        def one(p_am):                                                # [n, K, dt]
            errs = jax.vmap(lambda p, k: sm.normalised_error(change, p, w, self.mstate,
                                                             mapped, k),
                            (1, 0))(p_am, ks)
            return jnp.min(errs), jnp.argmin(errs).astype(jnp.int32) + 1

        dyn, model_steps = jax.vmap(one)(sel)
        if not self.reward_aware:
            return dyn, model_steps, jnp.full(dyn.shape, 0.5, jnp.float32)
        good_t = good[pick, rows[None, :]]                            # [n_am, n]
        ba = jax.vmap(sm.agreement, (0, None, None))(good_t, self.rows, self.thresholds)
        return dyn, model_steps, ba

    def one(self, slots, signs, scales, actions):
        """([] dynamics error, [] model steps, [] reward agreement) of one candidate under
        its own action map `actions` [n_sa]."""
        return jax.tree.map(lambda x: x[0],
                            self(slots, signs, scales, actions[None], per_map=True))


def _chunked_map(fn, xs, chunk: int):
    """`vmap(fn)(*xs)` over the leading axis of the tuple `xs`, in chunks of `chunk`
    (lax.map over the chunks: bounds the memory of large candidate sets)."""
    n = jax.tree.leaves(xs)[0].shape[0]
    c = min(chunk, n)
    n_chunks = -(-n // c)
    pad = n_chunks * c - n
    padded = jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]), xs)
    chunks = jax.tree.map(lambda x: x.reshape((n_chunks, c) + x.shape[1:]), padded)
    out = jax.lax.map(lambda c: jax.vmap(fn)(*c), chunks)
    return jax.tree.map(lambda x: x.reshape((n_chunks * c,) + x.shape[2:])[:n], out)


def _lexicographic(dyn: Array, ba: Array, ba_ref: Array, tolerance: float) -> Array:
    return dyn + _OUT_OF_BAND * (ba < ba_ref - tolerance)


def _state_family(family: Correspondence, n_am: int):
    """The distinct (slots, signs) of `family` (its action maps vary fastest) and the
    distinct action maps (the leaves may be traced: a beam's survivors)."""
    n = family.slots.shape[0] // n_am
    # Indexed as they come: an enumerated family stays NumPy (constants in the program).
    take = lambda x: x[::n_am][:n]
    return take(family.slots), take(family.signs), family.actions[:n_am]


class Beam(NamedTuple):
    """Partial assignments of `beam_search` (slot -1: not assigned yet, or dropped)."""
    slots: Array              # [b, ds] int32
    signs: Array              # [b, ds] float32
    scores: Array             # [b] lexicographic score of the partial map


def _partial_scores(scorer: _SharedRolloutScorer, slots: Array, signs: Array, amaps: Array,
                    settings: SearchSettings) -> Array:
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
               settings: SearchSettings) -> Beam:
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
                settings: SearchSettings) -> Correspondence:
    """The (slots, signs) survivors of a beam search over partial assignments, each with
    every action map: a family (leaves [beam * n_am, ...], action maps fastest) for the
    coarse stage. Its cost grows polynomially in the state widths."""
    amaps = jnp.asarray(action_maps(n_sa, scorer.n_ta))
    beam = Beam(-jnp.ones((1, ds), jnp.int32), jnp.ones((1, ds), jnp.float32),
                jnp.zeros((1,), jnp.float32))
    for t, width in enumerate(_beam_widths(ds, scorer.dt, settings.beam_width)):
        beam = _beam_step(scorer, beam, t, width, amaps, settings)
    return with_every_action_map(beam.slots, beam.signs, amaps)


def with_every_action_map(slots: Array, signs: Array, amaps: Array) -> Correspondence:
    """The family of state maps `slots`, `signs` [b, ds], each with every action map of
    `amaps` [n_am, n_sa] (leaves [b * n_am, ...], action maps fastest), scales 1."""
    (b, ds), n_am = slots.shape, amaps.shape[0]
    return Correspondence(jnp.repeat(slots, n_am, 0), jnp.repeat(signs, n_am, 0),
                          jnp.ones((b * n_am, ds), jnp.float32), jnp.tile(amaps, (b, 1)),
                          jnp.ones((b * n_am,), jnp.int32))


class Matched(NamedTuple):
    """A matched family and the invariants it was matched on."""
    family: Correspondence
    source: cp.Couplings
    target: cp.Couplings


def matched_family(source: Array, target_data: Array, source_params, target_params,
                   settings: SearchSettings) -> Matched:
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


class CoarseStage(NamedTuple):
    """Stage 1: every discrete candidate at every common coarse scale ([n_disc, g])."""
    dyn: Array                # [n_disc, g] dynamics error
    model_steps: Array        # [n_disc, g] int32
    agreement: Array          # [n_disc, g] reward agreement
    best_agreement: Array     # [] the best agreement seen (the lexicographic band's top)
    best_scale: Array         # [n_disc] int32 index of each candidate's best coarse scale
    discrete_scores: Array    # [n_disc] each candidate's best lexicographic score
    scales: Array             # [n_state, g, ds] the scales of each state map's coarse grid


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


def _candidates(scorer: _SharedRolloutScorer, ds: int, n_sa: int,
                settings: SearchSettings) -> Correspondence:
    """The discrete family the coarse stage scores: enumerated, or a beam's survivors."""
    if resolve_search(settings, ds, scorer.dt) == "exhaustive":
        return candidate_family(ds, scorer.dt, n_sa, scorer.n_ta)
    return beam_search(scorer, ds, n_sa, settings)


def _search(scorer: _SharedRolloutScorer, ds: int, n_sa: int, settings: SearchSettings,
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


def _num_actions(params) -> int:
    return int(np.shape(params.action_values)[0])


class ScoringSetup(NamedTuple):
    """The fitted target model and the rows a search scores its candidates on."""
    scorer: _SharedRolloutScorer
    source_reward: Any        # (s, a, s') -> r, or None when not reward-aware
    target_rewards: Array     # [n] the real target triplets' rewards


def _scoring_setup(key, source, target_data, source_task, source_params, target,
                   target_params, settings: SearchSettings, model: DynamicsModel,
                   use_reward=None) -> ScoringSetup:
    """Fits the target model and draws the rows (their reward thresholds included)."""
    mstate = model.fit(target_data, jnp.asarray(target_params.action_values, jnp.float32))
    reward = None
    if settings.reward_aware:
        reward = lambda s, a, s2: source_task.reward(s, a, s2, source_params)
    rows = sm.scored_transitions(key, source, target_data, settings.n_score_rows,
                                 source_params, reward)
    r_t = transfer.label(target_data, target, target_params).r_t
    thresholds = _thresholds(rows, r_t, use_reward)
    scorer = _SharedRolloutScorer(model, mstate, rows, thresholds, target, target_params,
                                  target.state_dim, _num_actions(target_params),
                                  settings.reward_aware, settings.target_outcome)
    return ScoringSetup(scorer, reward, r_t)


def _thresholds(rows: sm.ScoredTransitions, target_rewards: Array, use_reward):
    """The rows' reward thresholds; `use_reward` False switches the agreement off."""
    th = sm.reward_thresholds(rows.r_t, target_rewards)
    if use_reward is not None:
        th = th._replace(source_varies=th.source_varies & use_reward)
    return th


def score_candidates(key: Array, source: Array, target_data: Array, candidates: Correspondence,
                     source_task, source_params, target, target_params,
                     settings: SearchSettings = SearchSettings(),
                     model: DynamicsModel | None = None) -> tuple[Array, Array]:
    """(dynamics error [c], reward agreement [c]) of given candidates (leaves [c, ...]) on
    the rows `search_core` with the same key scores on (its `key` before the split: pass
    the key `fit` got), by the plain path (`statemap.dynamics_error`). Each candidate's own
    `model_steps` are used. A diagnostic: the search itself never calls it."""
    model = ridge_dynamics() if model is None else model
    k_rows, _ = jax.random.split(check_key("key", key))
    sc = _scoring_setup(k_rows, source, target_data, source_task, source_params, target,
                        target_params, settings, model).scorer

    def one(c):
        smap = to_statemap(c, sc.dt, sc.n_ta)
        dyn = sm.dynamics_error(model, sc.mstate, smap, sc.rows, c.model_steps)
        if not settings.reward_aware:
            return dyn, jnp.float32(0.5)
        return dyn, sm.reward_agreement(smap, sc.rows, sc.thresholds, target, target_params,
                                        settings.target_outcome)

    return jax.vmap(one)(candidates)


def _null_rows(key, setup: ScoringSetup, use_reward):
    """The null's rows: `s'` permuted across rows (rewards relabelled to match)."""
    rows = setup.scorer.rows
    perm = jax.random.permutation(key, rows.s_t.shape[0])
    s_t_null = rows.s_t[perm]
    reward = setup.source_reward
    r_null = rows.r_t if reward is None else jax.vmap(reward)(rows.s_tm1, rows.a_tm1, s_t_null)
    null_rows = rows._replace(s_t=s_t_null, r_t=jnp.asarray(r_null, jnp.float32))
    return null_rows, _thresholds(null_rows, setup.target_rewards, use_reward)


def search_core(key: Array, source: Array, target_data: Array, source_task, source_params,
                target, target_params, settings: SearchSettings,
                model: DynamicsModel, use_reward: Array | None = None) -> SearchState:
    """Pure, jittable `fit` of `search_mapping` (no host checks).

    `use_reward` ([] bool, may be traced) switches a reward-aware search's reward agreement
    off (False gives the dynamics-only choice), so that both variants can share one vmapped
    call."""
    k_rows, k_null = jax.random.split(check_key("key", key))
    setup = _scoring_setup(k_rows, source, target_data, source_task, source_params, target,
                           target_params, settings, model, use_reward)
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


def search_mapping(source, source_params, target, target_params,
                   settings: SearchSettings = SearchSettings(), *,
                   model: DynamicsModel | None = None, name: str = "search") -> Mapping:
    """A `Mapping` that searches the candidate family for the source->target correspondence.

    Args:
        source, source_params: the source task (its `state_dim`, action values and, when
          `settings.reward_aware`, its `reward` function label the source triplets).
        target, target_params: the target task (`state_dim`, action values, `reward`,
          `terminated`).
        settings: `SearchSettings`, checked whole here.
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
    settings = check_settings(settings)
    how = resolve_search(settings, source.state_dim, target.state_dim)
    if how != "beam":
        check_widths(source.state_dim, target.state_dim)
    min_source = cp.min_rows(source.state_dim, _num_actions(source_params)) if (
        how == "matched") else 2
    model = ridge_dynamics() if model is None else model

    inner = statemap_mapping(source, source_params, target, target_params, search_core,
                             (settings,), settings.next_state, model, name, min_source)
    return with_fallback(inner, target, target_params, settings.fallback, model=model,
                         decide=VERDICTS[settings.verdict])


def master_mapping(source, source_params, target, target_params,
                   settings: SearchSettings = MASTER_SETTINGS, *,
                   model: DynamicsModel | None = None, name: str = "master") -> Mapping:
    """MASTER's own form: variables copied with a sign and no rescaling (scale 1). `settings`
    give the rest (default `MASTER_SETTINGS`: dynamics error alone); its scale fields are
    set to `coarse_scales=(1.0,)`, `fine_octaves=0`, `spread_scales=False`,
    `polish_steps=0`."""
    settings = check_settings(settings)._replace(coarse_scales=(1.0,), fine_octaves=0.0,
                                                 spread_scales=False, polish_steps=0)
    return search_mapping(source, source_params, target, target_params, settings,
                          model=model, name=name)
