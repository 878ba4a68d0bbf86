"""`search_mapping`: a discrete search for the inter-task correspondence (MASTER style).

Taylor, Kuhlmann & Stone ("Autonomous transfer for reinforcement learning", AAMAS 2008) fit
a one-step model of the target task on a few random target transitions, enumerate the
mappings of state variables and actions, and keep the one under which the model best explains
the mapped source transitions. Here:

- Candidates: every injective assignment of the source state variables to target variables,
  each with a sign, and every map of source actions to target actions. Each candidate's
  per-variable scales are fitted for it: a coarse common scale first (`coarse_scales`), then,
  for the `n_top` best candidates, coordinate descent over each variable's scale: a
  half-octave grid over `fine_octaves` either side, then `sweeps - 1` sweeps of
  eighth-octave steps over half an octave either side. One source step may span 1 to
  `MAX_STEPS` target-model steps (tasks with different time steps); each candidate takes
  the number that scores best. MASTER itself does
  not rescale (`coarse_scales=(1.0,)`, `fine_octaves=0`: `master_mapping`).
- Score (`rbmtransfer.align.statemap`): the target model's normalised error on the mapped
  changes `s' - s`, with a collapse penalty. With `reward_aware=True` the choice is
  lexicographic: first the candidates whose reward agreement (source reward against the
  target's own termination/reward of the mapped transition) is within `tolerance` of the
  best, then the lowest dynamics error among them. It needs the source rewards, which plain
  triplets do not carry, so the factory takes the source task and labels the source
  triplets with its own `reward` function.
- Null: the same search on the same source rows with their `s'` permuted across rows (no
  dynamics left to match). `state.ratio = score / null_score`; `state.informative` is
  `ratio < max_null_ratio`. When it is False the mapping found nothing the null could not,
  `describe(state)` says so, and `apply` falls back instead of transferring: by default
  (`fallback="model_episodes"`) to random episodes run inside the fitted target model from
  the real target states (`rbmtransfer.align.model_task`), with `fallback="real"` to the
  real target triplets the mapping was fitted on (in order, repeated to the requested
  count); `fallback="off"` transfers anyway.

All candidates of a stage are scored in one vmapped call; `fit` and `apply` are pure and
jittable and vmap over seeds. Every candidate family, grid and threshold is static.
"""
from __future__ import annotations

import itertools
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer._checks import check_array, check_choice, check_key, check_positive, is_traced
from rbmtransfer.align import model_task
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.mapping import Mapping

Array = jax.Array

# A lexicographic loss: what a candidate outside the reward-agreement band adds to its score.
_OUT_OF_BAND = 1e6


class Correspondence(NamedTuple):
    """One member of the candidate family (leaves may carry a leading candidate axis).

    Attributes:
        slots: [ds] int32 target variable of each source variable.
        signs: [ds] float32 +-1.
        scales: [ds] float32 > 0.
        actions: [n_source_actions] int32 target action of each source action.
        steps: [] int32 target-model steps one source step spans (1..MAX_STEPS), chosen by
          the score (tasks with different time steps).
    """
    slots: Array
    signs: Array
    scales: Array
    actions: Array
    steps: Array


class SearchState(NamedTuple):
    """What `search_mapping(...).fit` learns (a pytree; leading seed axis when vmapped).

    Attributes:
        choice: the chosen `Correspondence`.
        score: [] its dynamics error (normalised; lower is better).
        reward_agreement: [] its balanced accuracy (0.5 = no information).
        null_score: [] the best dynamics error of the same search on `s'`-permuted rows.
        ratio: [] `score / null_score`.
        informative: [] bool, `ratio < max_null_ratio`.
        top: `Correspondence` [n_top, ...], the best candidates after the scale fit, best
          first (where `refined_mapping` starts).
        top_scores: [n_top] their lexicographic scores.
        discrete_scores: [n_discrete] best coarse-stage score per (slots, signs, actions)
          candidate, in `candidate_family` order (a diagnostic).
        model: the fitted target `RidgeDynamics`.
        target_data: [n, 2dt+1] the real target triplets (fills and fallback).
    """
    choice: Correspondence
    score: Array
    reward_agreement: Array
    null_score: Array
    ratio: Array
    informative: Array
    top: Correspondence
    top_scores: Array
    discrete_scores: Array
    model: RidgeDynamics
    target_data: Array


def candidate_family(ds: int, dt: int, n_sa: int, n_ta: int) -> Correspondence:
    """Every (slots, signs, actions) candidate, scales 1: leaves [n_discrete, ...] (NumPy).

    >>> fam = candidate_family(2, 4, 2, 3)
    >>> fam.slots.shape[0]        # 12 injective slot pairs x 4 signs x 9 action maps
    432
    """
    if ds > dt:
        raise ValueError(f"cannot map {ds} source state variables injectively into {dt} target "
                         "variables; the source must not have more state variables than the "
                         "target")
    slots, signs, actions = [], [], []
    for sl in itertools.permutations(range(dt), ds):
        for sg in itertools.product((1.0, -1.0), repeat=ds):
            for ac in itertools.product(range(n_ta), repeat=n_sa):
                slots.append(sl)
                signs.append(sg)
                actions.append(ac)
    n = len(slots)
    return Correspondence(np.asarray(slots, np.int32).reshape(n, ds),
                          np.asarray(signs, np.float32).reshape(n, ds),
                          np.ones((n, ds), np.float32),
                          np.asarray(actions, np.int32).reshape(n, n_sa),
                          np.ones((n,), np.int32))


def to_statemap(c: Correspondence, dt: int, n_ta: int) -> sm.StateMap:
    """The `StateMap` of one hard candidate: `matrix[slots[i], i] = signs[i] * scales[i]`."""
    onehot = jax.nn.one_hot(c.slots, dt, dtype=jnp.float32)            # [ds, dt]
    matrix = (onehot * (c.signs * c.scales)[:, None]).T                # [dt, ds]
    mapped = jnp.clip(jnp.sum(onehot, axis=0), 0.0, 1.0)
    return sm.StateMap(matrix=matrix, offset=jnp.zeros((dt,), jnp.float32), mapped=mapped,
                       action_probs=jax.nn.one_hot(c.actions, n_ta, dtype=jnp.float32))


def describe(state: SearchState, source_names=None, target_names=None) -> str:
    """The chosen correspondence and its verdict in plain words (host side, one seed), e.g.
    "t2 <- +0.771 x s0; t3 <- +0.5 x s1; actions a0 -> a2, a1 -> a0; ... far better than
    its null (...)" or "... it is NO better than its null (...)"."""
    c = jax.tree.map(np.asarray, state.choice)
    sn = source_names or [f"s{i}" for i in range(len(c.slots))]
    tn = target_names or [f"t{j}" for j in range(int(np.max(c.slots)) + 1)]
    parts = [f"{tn[int(j)]} <- {'+' if g > 0 else '-'}{k:.3g} x {sn[i]}"
             for i, (j, g, k) in enumerate(zip(c.slots, c.signs, c.scales))]
    acts = ", ".join(f"a{i} -> a{int(j)}" for i, j in enumerate(c.actions))
    ratio = float(state.ratio)
    verdict = (f"it explains the mapped source transitions far better than its null "
               f"(score {float(state.score):.3g} vs {float(state.null_score):.3g}, ratio "
               f"{ratio:.2f})" if bool(state.informative) else
               f"it is NO better than its null (score {float(state.score):.3g} vs "
               f"{float(state.null_score):.3g}, ratio {ratio:.2f}): the source's dynamics do "
               "not match the target's under any candidate; transferred samples would be "
               "noise")
    return f"{'; '.join(parts)}; actions {acts}; reward agreement " \
           f"{float(state.reward_agreement):.2f}; {verdict}."


class _Scorer(NamedTuple):
    """Scores candidates on one set of rows. The work that does not depend on the action map
    (mapping the states, the model's rollouts under each target action, the target labels)
    is done once per state map and shared by all action maps."""
    model: DynamicsModel
    mstate: RidgeDynamics
    rows: sm.Rows
    outcome: sm.Outcome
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
            rew = jax.vmap(jax.vmap(self.target.reward, (0, 0, 0, None)),
                           (None, 0, None, None))(s0, row_actions, s1,
                                                  self.target_params)   # [n_opts, n]
            term = jax.vmap(self.target.terminated, (0, None))(s1, self.target_params)
            good = sm.target_good(self.outcome, rew, term[None], self.target_outcome)
        else:
            good = jnp.zeros(row_actions.shape, bool)
        return smap.mapped, s1 - s0, sm.box_weights(self.mstate, s0), pred, good

    def __call__(self, slots, signs, scales, action_maps, per_map: bool = False):
        """(dynamics error [n_am], steps [n_am], reward agreement [n_am]) of one state map
        (slots, signs, scales [ds]) under each action map of `action_maps` [n_am, n_sa].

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
        ks = jnp.arange(1, sm.MAX_STEPS + 1)

        def one(p_am):                                                # [n, K, dt]
            errs = jax.vmap(lambda p, k: sm.normalised_error(change, p, w, self.mstate,
                                                             mapped, k),
                            (1, 0))(p_am, ks)
            return jnp.min(errs), jnp.argmin(errs).astype(jnp.int32) + 1

        dyn, steps = jax.vmap(one)(sel)
        if not self.reward_aware:
            return dyn, steps, jnp.full(dyn.shape, 0.5, jnp.float32)
        good_t = good[pick, rows[None, :]]                            # [n_am, n]
        good_s = self.rows.r_t > self.outcome.source_mid
        ba = jax.vmap(sm.balanced_accuracy, (0, None))(good_t, good_s)
        return dyn, steps, jnp.where(self.outcome.source_varies, ba, 0.5)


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
    distinct action maps."""
    n = family.slots.shape[0] // n_am
    take = lambda x: np.asarray(x)[::n_am][:n]
    return take(family.slots), take(family.signs), np.asarray(family.actions)[:n_am]


def _search(scorer: _Scorer, family: Correspondence, coarse: tuple, fine_octaves: float,
            sweeps: int, n_top: int, tolerance: float):
    """The two-stage search on one set of rows. Returns (choice, dyn, ba, top, top_scores,
    discrete_scores)."""
    n_disc, ds = family.slots.shape
    n_am = scorer.n_ta ** family.actions.shape[1]
    st_slots, st_signs, amaps = _state_family(family, n_am)
    n_state, g = st_slots.shape[0], len(coarse)
    amaps = jnp.asarray(amaps)
    # Stage 1: every (slots, signs) at every common coarse scale, all action maps at once.
    sl = jnp.repeat(jnp.asarray(st_slots), g, 0)
    sg = jnp.repeat(jnp.asarray(st_signs), g, 0)
    sc = jnp.tile(jnp.asarray(coarse, jnp.float32), n_state)[:, None] * jnp.ones((1, ds))
    dyn1, k1, ba1 = _chunked_map(lambda a, b, c: scorer(a, b, c, amaps), (sl, sg, sc), 16)
    # [n_state * g, n_am] -> [n_disc, g] in family order (state-major, action maps fastest).
    per = lambda x: x.reshape(n_state, g, n_am).transpose(0, 2, 1).reshape(n_disc, g)
    dyn1, k1, ba1 = per(dyn1), per(k1), per(ba1)
    ba_ref = jnp.max(ba1)
    tot1 = _lexicographic(dyn1, ba1, ba_ref, tolerance)
    best_g = jnp.argmin(tot1, axis=1)
    disc_scores = jnp.min(tot1, axis=1)
    k = min(n_top, n_disc)
    _, top_idx = jax.lax.top_k(-disc_scores, k)
    pick = lambda x: jnp.asarray(x)[top_idx]
    gi = best_g[top_idx]
    cur = Correspondence(pick(family.slots), pick(family.signs),
                         jnp.asarray(coarse, jnp.float32)[gi][:, None] * jnp.ones((1, ds)),
                         pick(family.actions), k1[top_idx, gi])
    cur_dyn, cur_ba = dyn1[top_idx, gi], ba1[top_idx, gi]

    # Stage 2: coordinate descent over each variable's scale: a half-octave grid over
    # +-fine_octaves on the first sweep, then eighth-octave steps over +-half an octave.
    n_steps = int(round(2 * fine_octaves))
    if n_steps > 0:
        coarse_f = 2.0 ** (np.arange(-n_steps, n_steps + 1) / 2.0)
        fine_f = 2.0 ** (np.arange(-4, 5) / 8.0)
        grids = [coarse_f] + [fine_f] * (sweeps - 1)
        nf = max(len(f) for f in grids)
        # Every sweep's factors padded to one length (repeating 1.0) so one scan runs them.
        table = np.stack([np.concatenate([f, np.ones(nf - len(f))]) for f in grids])
        plan_f = jnp.asarray(np.repeat(table, ds, axis=0), jnp.float32)    # [sweeps*ds, nf]
        plan_i = jnp.asarray(np.tile(np.arange(ds), sweeps))

        def step(carry, inp):
            cur, cur_dyn, cur_ba, ba_ref = carry
            i, factors = inp
            scales = jnp.repeat(cur.scales[:, None, :], nf, axis=1)
            col = jnp.arange(ds) == i
            scales = scales * jnp.where(col[None, None, :], factors[None, :, None], 1.0)
            rep = lambda x: jnp.repeat(x[:, None], nf, 1).reshape((k * nf,) + x.shape[1:])
            # One chunk for the default n_top * nf = 72 candidates: padding to two chunks
            # of 64 cost almost half of each sweep.
            dyn, st, ba = _chunked_map(
                lambda a, b, c, d: jax.tree.map(lambda x: x[0],
                                                scorer(a, b, c, d[None], per_map=True)),
                (rep(cur.slots), rep(cur.signs), scales.reshape(k * nf, ds),
                 rep(cur.actions)), 128)
            dyn, st, ba = dyn.reshape(k, nf), st.reshape(k, nf), ba.reshape(k, nf)
            ba_ref = jnp.maximum(ba_ref, jnp.max(ba))
            j = jnp.argmin(_lexicographic(dyn, ba, ba_ref, tolerance), axis=1)
            r = jnp.arange(k)
            cur = cur._replace(scales=scales[r, j], steps=st[r, j])
            return (cur, dyn[r, j], ba[r, j], ba_ref), None

        (cur, cur_dyn, cur_ba, ba_ref), _ = jax.lax.scan(
            step, (cur, cur_dyn, cur_ba, ba_ref), (plan_i, plan_f))
    tot = _lexicographic(cur_dyn, cur_ba, ba_ref, tolerance)
    order = jnp.argsort(tot)
    top = jax.tree.map(lambda x: x[order], cur)
    best = order[0]
    choice = jax.tree.map(lambda x: x[best], cur)
    return choice, cur_dyn[best], cur_ba[best], top, tot[order], disc_scores


def check_triplets(source, target, ds: int, dt: int, min_source: int, min_target: int):
    """Host-side checks of `fit`'s inputs (shapes always; values when concrete)."""
    source = check_array("source", source, ndim=2, shape=(None, 2 * ds + 1), min_len=min_source)
    target = check_array("target", target, ndim=2, shape=(None, 2 * dt + 1), min_len=min_target)
    return source, target


def _target_labels(target, target_params, data: Array, dt: int):
    values = jnp.asarray(target_params.action_values, jnp.float32)
    a = sm.decode_actions(values, data[:, dt])
    s, s2 = data[:, :dt], data[:, dt + 1:]
    r = jax.vmap(target.reward, (0, 0, 0, None))(s, a, s2, target_params)
    term = jax.vmap(target.terminated, (0, None))(s2, target_params)
    return r.astype(jnp.float32), term


# What `apply` returns when a fit is not informative (see `search_mapping`).
FALLBACKS = ("model_episodes", "real", "off")


class SearchSettings(NamedTuple):
    """The static settings of `search_mapping` (hashable)."""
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


def check_settings(st: SearchSettings) -> SearchSettings:
    """Clear errors for bad settings (at factory time, before any trace)."""
    if not isinstance(st.reward_aware, bool):
        raise ValueError(f"reward_aware must be True or False, got {st.reward_aware!r}")
    scales = tuple(st.coarse_scales)
    if not scales or any(not (isinstance(s, (int, float)) and s > 0) for s in scales):
        raise ValueError(f"coarse_scales must be a non-empty tuple of positive numbers, got "
                         f"{st.coarse_scales!r}")
    if not (isinstance(st.fine_octaves, (int, float)) and st.fine_octaves >= 0):
        raise ValueError(f"fine_octaves must be a number >= 0, got {st.fine_octaves!r}")
    check_positive("sweeps", st.sweeps, integer=True)
    check_positive("n_top", st.n_top, integer=True)
    check_positive("n_score_rows", st.n_score_rows, integer=True)
    if not (isinstance(st.tolerance, (int, float)) and 0 <= st.tolerance < 0.5):
        raise ValueError(f"tolerance must be in [0, 0.5), got {st.tolerance!r}")
    if not (isinstance(st.max_null_ratio, (int, float)) and st.max_null_ratio > 0):
        raise ValueError(f"max_null_ratio must be a positive number, got {st.max_null_ratio!r}")
    check_choice("next_state", st.next_state, ("mapped", "model"))
    check_choice("target_outcome", st.target_outcome, ("terminated", "reward"))
    check_choice("fallback", st.fallback, FALLBACKS)
    return st._replace(coarse_scales=tuple(float(s) for s in scales))


def _num_actions(params) -> int:
    return int(np.shape(params.action_values)[0])


def _scorer(key, source, target_data, source_task, source_params, target, target_params,
            settings: SearchSettings, model: DynamicsModel, use_reward=None):
    """The fitted target model and the rows a search scores its candidates on."""
    dt = target.state_dim
    s_vals = jnp.asarray(source_params.action_values, jnp.float32)
    t_vals = jnp.asarray(target_params.action_values, jnp.float32)
    mstate = model.fit(target_data, t_vals)
    reward = None
    if settings.reward_aware:
        reward = lambda s, a, s2: source_task.reward(s, a, s2, source_params)
    rows = sm.score_rows(key, source, target_data, settings.n_score_rows, s_vals, reward)
    r_t, _ = _target_labels(target, target_params, target_data, dt)
    outcome = sm.fit_outcome(rows.r_t, r_t)
    if use_reward is not None:
        outcome = outcome._replace(source_varies=outcome.source_varies & use_reward)
    scorer = _Scorer(model, mstate, rows, outcome, target, target_params, dt, t_vals.shape[0],
                     settings.reward_aware, settings.target_outcome)
    return scorer, reward, r_t


def score_candidates(key: Array, source: Array, target_data: Array, candidates: Correspondence,
                     source_task, source_params, target, target_params,
                     settings: SearchSettings = SearchSettings(),
                     model: DynamicsModel | None = None) -> tuple[Array, Array]:
    """(dynamics error [c], reward agreement [c]) of given candidates (leaves [c, ...]) on
    the rows `search_core` with the same key scores on (its `key` before the split: pass
    the key `fit` got). Each candidate's own `steps` are used. A diagnostic: the search
    itself never calls it."""
    model = ridge_dynamics() if model is None else model
    k_rows, _ = jax.random.split(check_key("key", key))
    scorer, _, _ = _scorer(k_rows, source, target_data, source_task, source_params, target,
                           target_params, settings, model)
    n_ta = scorer.n_ta

    def one(c):
        smap = to_statemap(c, scorer.dt, n_ta)
        dyn = sm.dynamics_error(model, scorer.mstate, smap, scorer.rows, c.steps)
        if not settings.reward_aware:
            return dyn, jnp.float32(0.5)
        ba = sm.reward_agreement(smap, scorer.rows, scorer.outcome, target, target_params,
                                 settings.target_outcome)
        return dyn, ba

    return jax.vmap(one)(candidates)


def search_core(key: Array, source: Array, target_data: Array, source_task, source_params,
                target, target_params, settings: SearchSettings,
                model: DynamicsModel, use_reward: Array | None = None) -> SearchState:
    """Pure, jittable `fit` of `search_mapping` (no host checks).

    `use_reward` ([] bool, may be traced) switches a reward-aware search's reward agreement
    off (False gives the dynamics-only choice), so that both variants can share one vmapped
    call."""
    ds, dt = source_task.state_dim, target.state_dim
    k_rows, k_null = jax.random.split(check_key("key", key))
    scorer, reward, r_t = _scorer(k_rows, source, target_data, source_task, source_params,
                                  target, target_params, settings, model, use_reward)
    rows, mstate = scorer.rows, scorer.mstate
    family = candidate_family(ds, dt, _num_actions(source_params), scorer.n_ta)
    args = (family, settings.coarse_scales, settings.fine_octaves, settings.sweeps,
            settings.n_top, settings.tolerance)
    # The null: the same rows with s' permuted across rows (rewards relabelled to match),
    # searched in the same vmapped call as the real rows.
    perm = jax.random.permutation(k_null, rows.s_t.shape[0])
    s_t_null = rows.s_t[perm]
    r_null = rows.r_t if reward is None else jax.vmap(reward)(rows.s_tm1, rows.a_tm1, s_t_null)
    null_rows = rows._replace(s_t=s_t_null, r_t=jnp.asarray(r_null, jnp.float32))
    null_outcome = sm.fit_outcome(null_rows.r_t, r_t)
    if use_reward is not None:
        null_outcome = null_outcome._replace(
            source_varies=null_outcome.source_varies & use_reward)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), (rows, scorer.outcome),
                        (null_rows, null_outcome))
    out = jax.vmap(lambda r, o: _search(scorer._replace(rows=r, outcome=o), *args))(*both)
    choice, dyn, ba, top, top_scores, disc = jax.tree.map(lambda x: x[0], out)
    null_dyn = out[1][1]
    ratio = dyn / jnp.maximum(null_dyn, 1e-12)
    return SearchState(choice=choice, score=dyn, reward_agreement=ba, null_score=null_dyn,
                       ratio=ratio, informative=ratio < settings.max_null_ratio, top=top,
                       top_scores=top_scores, discrete_scores=disc, model=mstate,
                       target_data=target_data)


def search_mapping(source, source_params, target, target_params, *,
                   reward_aware: bool = True, coarse_scales: tuple = (0.25, 0.5, 1.0, 2.0, 4.0),
                   fine_octaves: float = 2.0, sweeps: int = 3, n_top: int = 8,
                   tolerance: float = 0.005, max_null_ratio: float = 0.5,
                   n_score_rows: int = 600, next_state: str = "mapped",
                   fallback: str = "model_episodes", target_outcome: str = "terminated",
                   model: DynamicsModel | None = None, name: str = "search") -> Mapping:
    """A `Mapping` that searches the candidate family for the source->target correspondence.

    Args:
        source, source_params: the source task (its `state_dim`, action values and, when
          `reward_aware`, its `reward` function label the source triplets).
        target, target_params: the target task (`state_dim`, action values, `reward`,
          `terminated`).
        reward_aware: choose lexicographically by reward agreement, then dynamics error
          (module docstring); False: dynamics error alone.
        coarse_scales: common scales every discrete candidate is scored at first.
        fine_octaves: half-width (octaves) of each variable's first half-octave scale grid
          in the second stage (0: no per-variable scale fit).
        sweeps: coordinate-descent sweeps over the variables in the second stage (3: on
          development seeds 300-309 of IP->CP a third sweep moved the angular velocity's
          scale of 1 seed in 10, from 0.39 to 0.55, a fourth only that seed's again, to 0.60;
          2 had been chosen on seeds 100-103).
        n_top: discrete candidates carried into the second stage (and kept in `state.top`).
        tolerance: reward-agreement band of the lexicographic choice.
        max_null_ratio: `state.informative` is `score / null_score < max_null_ratio`.
        n_score_rows: random source triplets the candidates are scored on.
        next_state: "mapped" (the source's `s'` mapped, the unmapped target variables
          completed by the target model) or "model" (the target model's `s'`).
        fallback: what `apply` returns when the fit is not informative: "model_episodes"
          (uniform-random-action episodes in the fitted target model, started at the real
          target states and ended by the target's own `terminated`, rows shuffled), "real"
          (the real target triplets, in order, repeated) or "off" (the transferred ones).
        target_outcome: what "good in the target" means for the reward agreement:
          "terminated" (not terminated) or "reward" (reward above the data's midrange).
        model: the target dynamics model (default `ridge_dynamics()`).
        name: the mapping's name.

    Returns:
        `Mapping` with `fit(key, source [m, 2ds+1], target [n, 2dt+1]) -> SearchState` and
        `apply(key, state, source [p, 2ds+1]) -> [p, 2dt+1]` (physical units).

    Raises:
        ValueError: (at once) more source than target state variables, bad settings; (in
          `fit`, before any compile) triplets of the wrong width, fewer than 2 source rows or
          too few target rows for the model, non-finite values.
    """
    settings = check_settings(SearchSettings(
        reward_aware, coarse_scales, fine_octaves, sweeps, n_top, tolerance, max_null_ratio,
        n_score_rows, next_state, fallback, target_outcome))
    model = ridge_dynamics() if model is None else model
    return hard_mapping(source, source_params, target, target_params, settings, model, name,
                         search_core)


def master_mapping(source, source_params, target, target_params, **kwargs) -> Mapping:
    """MASTER's own form: variables copied with a sign and no rescaling (scale 1), dynamics
    error alone. `kwargs` go to `search_mapping` (e.g. `next_state`, `fallback`)."""
    kwargs.setdefault("reward_aware", False)
    kwargs.setdefault("name", "master")
    return search_mapping(source, source_params, target, target_params, coarse_scales=(1.0,),
                          fine_octaves=0.0, **kwargs)


def min_target_rows(dt: int) -> int:
    """Fewest target triplets `fit` accepts: twice the cubic model's coefficients per output."""
    return 2 * len(list(itertools.combinations_with_replacement(range(dt + 1), 3)))


def hard_mapping(source, source_params, target, target_params, settings, model, name,
                  core) -> Mapping:
    """The `Mapping` around `core(key, source, target_data, tasks..., settings, model) ->
    state` (the search's or the refinement's): host checks before any compile, one jitted
    fit per factory, and an `apply` that maps with the state's hard `StateMap`
    (`statemap_of`) and falls back to the real target triplets when the state is not
    informative."""
    ds, dt = source.state_dim, target.state_dim
    n_ta = int(np.shape(target_params.action_values)[0])
    candidate_family(ds, dt, 1, 1)          # raises at once when the widths cannot map
    min_t = min_target_rows(dt)
    s_vals = jnp.asarray(source_params.action_values, jnp.float32)

    def fit_core(key, src, tgt):
        return core(key, src, tgt, source, source_params, target, target_params, settings,
                    model)

    fit_jit = jax.jit(fit_core)
    episodes = model_task.model_task(target, model)

    def fit(key, src, tgt):
        key = check_key("key", key)  # before the jit: one compile for both key kinds
        src, tgt = check_triplets(src, tgt, ds, dt, 2, min_t)
        if is_traced(key, src, tgt):
            return fit_core(key, src, tgt)
        return fit_jit(key, src, tgt)

    def apply(key, state, src):
        key = check_key("key", key)
        chex.assert_rank(src, 2)
        chex.assert_axis_dimension(src, 1, 2 * ds + 1)
        smap = statemap_of(state, dt, n_ta)
        out = sm.transfer_triplets(key, smap, model, state.model, state.target_data, src,
                                   s_vals, settings.next_state, steps_of(state))
        if settings.fallback == "off":
            return out
        if settings.fallback == "real":
            instead = sm.tile_rows(state.target_data, src.shape[0])
        else:
            instead = model_task.episode_triplets(jax.random.fold_in(key, 1), episodes,
                                                  target_params, state.model,
                                                  state.target_data, src.shape[0])
        return jnp.where(state.informative, out, instead)

    return Mapping(name=name, fit=fit, apply=apply)


def steps_of(state) -> Array:
    """[] int32 target steps per source step of a fitted search or refined state."""
    return state.choice.steps


def statemap_of(state, dt: int, n_ta: int) -> sm.StateMap:
    """The hard `StateMap` a fitted search or refined state applies."""
    smap = getattr(state, "statemap", None)
    if smap is not None:
        return smap
    return to_statemap(state.choice, dt, n_ta)
