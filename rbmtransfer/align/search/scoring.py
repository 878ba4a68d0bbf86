"""How the candidates are scored (`rbmtransfer.align.statemap`): the target model's
normalised error on the mapped changes `s' - s` with a collapse penalty and, with
`reward_aware`, a lexicographic choice: the candidates whose reward agreement is within
`tolerance` of the best first, then the lowest dynamics error among them."""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import tasks
from rbmtransfer._checks import check_key
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.align.search.candidates import Correspondence, _num_actions, to_statemap
from rbmtransfer.align.search.settings import SearchConfig
from rbmtransfer.tasks.pair import TaskPair

Array = jax.Array

# A lexicographic loss: what a candidate outside the reward-agreement band adds to its score.
_OUT_OF_BAND = 1e6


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


class ScoringSetup(NamedTuple):
    """The fitted target model and the rows a search scores its candidates on."""
    scorer: _SharedRolloutScorer
    source_reward: Any        # (s, a, s') -> r, or None when not reward-aware
    target_rewards: Array     # [n] the real target triplets' rewards


def _scoring_setup(key, source, target_data, pair: TaskPair, settings: SearchConfig,
                   model: DynamicsModel, use_reward=None) -> ScoringSetup:
    """Fits the target model and draws the rows (their reward thresholds included)."""
    source_task, source_params, target, target_params = pair
    mstate = model.fit(target_data, jnp.asarray(target_params.action_values, jnp.float32))
    reward = None
    if settings.reward_aware:
        reward = lambda s, a, s2: source_task.reward(s, a, s2, source_params)
    rows = sm.scored_transitions(key, source, target_data, settings.n_score_rows,
                                 source_params, reward)
    r_t = tasks.label(target_data, target, target_params).r_t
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
                     pair: TaskPair, settings: SearchConfig = SearchConfig(),
                     model: DynamicsModel | None = None) -> tuple[Array, Array]:
    """(dynamics error [c], reward agreement [c]) of given candidates (leaves [c, ...]) on
    the rows `search_core` with the same key scores on (its `key` before the split: pass
    the key `fit` got), by the plain path (`statemap.dynamics_error`). Each candidate's own
    `model_steps` are used (`pair`: the `TaskPair`). A diagnostic: the search itself never
    calls it."""
    model = ridge_dynamics() if model is None else model
    k_rows, _ = jax.random.split(check_key("key", key))
    sc = _scoring_setup(k_rows, source, target_data, pair, settings, model).scorer

    def one(c):
        smap = to_statemap(c, sc.dt, sc.n_ta)
        dyn = sm.dynamics_error(model, sc.mstate, smap, sc.rows, c.model_steps)
        if not settings.reward_aware:
            return dyn, jnp.float32(0.5)
        return dyn, sm.reward_agreement(smap, sc.rows, sc.thresholds, pair.target,
                                        pair.target_params,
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
