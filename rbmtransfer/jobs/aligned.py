"""The learned-correspondence rows of the experiments (`rbmtransfer.align`) and their
controls, for one seed (`aligned_sets`)."""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import tasks, transfer
from rbmtransfer.align import paired, refine
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.dynamics import DynamicsModel, ridge_dynamics
from rbmtransfer.align.refine import RefineConfig, refined_mapping
from rbmtransfer.align.search.candidates import Correspondence, candidate_family
from rbmtransfer.align.search.search import (
    master_mapping,
    search_core,
    search_mapping,
    with_choice,
)
from rbmtransfer.align.search.settings import SearchConfig, check_settings
from rbmtransfer.mapping import Mapping
from rbmtransfer.rbm import TrainConfig, ftrrbm

Array = jax.Array

METHODS = ("search", "search_model", "search_filtered", "master",
           "refined", "ftrrbm_paired", "search_plus_target", "search_shuffled_source",
           "search_no_dynamics", "search_random_candidate", "model_only")
# Of which these are the controls.
CONTROLS = ("search_shuffled_source", "search_no_dynamics", "search_random_candidate",
            "model_only")

# A filtered sample's normalised residual bound (see `aligned_sets`).
MAX_RESIDUAL = 1.0


class AlignSetup(NamedTuple):
    """The learned mappings of one experiment and the objects they are built from (host
    side, once): what fits a state and what applies it read the same settings and model,
    on the one `TaskPair` they are built for."""
    search_settings: SearchConfig
    refine_settings: RefineConfig
    model: DynamicsModel
    search: Mapping
    search_model: Mapping
    search_no_fallback: Mapping
    master: Mapping
    refined: Mapping
    paired_rbm: Mapping
    pair: tasks.TaskPair


def make_align_setup(pair: tasks.TaskPair, n_hidden: int, n_factors: int,
                     rbm_max_epochs: int, search_settings: SearchConfig = SearchConfig(),
                     refine_settings: RefineConfig = RefineConfig(),
                     model: DynamicsModel | None = None) -> AlignSetup:
    """The `align` mappings of `pair` (docs/design.md says how their default settings were
    chosen), with the checked settings and the model they are built from."""
    model = ridge_dynamics() if model is None else model
    pair = tasks.check_pair(pair)
    search_settings = check_settings(search_settings, "search_settings")
    refine_settings = refine.check_refine_settings(refine_settings, "refine_settings")
    search = lambda st, name: search_mapping(pair, settings=st, model=model, name=name)
    return AlignSetup(
        search_settings=search_settings, refine_settings=refine_settings, model=model,
        search=search(search_settings, "search"),
        search_model=search(search_settings._replace(next_state="model"), "search_model"),
        search_no_fallback=search(search_settings._replace(fallback="off"),
                                  "search_no_fallback"),
        master=master_mapping(pair, model=model),
        refined=refined_mapping(pair, settings=refine_settings, search_settings=search_settings,
                                model=model),
        paired_rbm=paired.paired_rbm(ftrrbm, n_hidden, n_factors,
                                     TrainConfig(max_epochs=rbm_max_epochs)), pair=pair)


class AlignDiagnostics(NamedTuple):
    """Per-seed record of what the learners chose (leading seed axis when swept).

    Attributes:
        slots, signs, scales: [n_learners, ds] chosen correspondence of `search`,
          `search_dynamics_only`, `master`, `search_no_dynamics`.
        actions: [n_learners, n_sa] int32.
        model_steps: [n_learners] int32 target-model steps per source step.
        score, null_score, ratio, reward_agreement: [n_learners].
        informative: [n_learners] bool.
        refined_matrix: [dt, ds] the refined map's linear part.
        refined_actions: [n_sa] int32 its hard action map.
        filtered_kept: [] fraction of `search`'s samples kept by the residual filter.
        paired_finite: [] bool, the paired FTrRBM trained without a non-finite value.
    """
    slots: Array
    signs: Array
    scales: Array
    actions: Array
    model_steps: Array
    score: Array
    null_score: Array
    ratio: Array
    reward_agreement: Array
    informative: Array
    refined_matrix: Array
    refined_actions: Array
    filtered_kept: Array
    paired_finite: Array


LEARNERS = ("search", "search_dynamics_only", "master", "search_no_dynamics")


def residuals(model: DynamicsModel, state, triplets: Array,
              target_params) -> tuple[Array, Array]:
    """Per-row normalised residual [n] of target triplets under the search's model (over the
    model steps its choice spans, averaged over the mapped variables: the model itself
    completes the others, `statemap.row_residuals`), and whether the row lies in the
    model's data box [n]."""
    mstate = state.model
    s, a, s2 = tasks.from_triplets(triplets, target_params)
    onehot = jax.nn.one_hot(a, mstate.action_values.shape[0])
    k = state.choice.model_steps
    pred = jax.vmap(sm.rollout_change, (None, None, 0, 0, None))(model, mstate, s, onehot, k)
    res = sm.row_residuals(s2 - s, pred, mstate, state.statemap.mapped, k)
    return res, sm.box_weights(mstate, s) > 0.5


def random_candidate(key: Array, family: Correspondence, coarse: tuple) -> Correspondence:
    """A uniformly random member of the candidate family (see `aligned_sets`)."""
    k_d, k_s, k_k = jax.random.split(key, 3)
    i = jax.random.randint(k_d, (), 0, family.slots.shape[0])
    c = jax.tree.map(lambda x: jnp.asarray(x)[i], family)
    grid = jnp.asarray(coarse, jnp.float32)
    scales = grid[jax.random.randint(k_s, c.scales.shape, 0, grid.shape[0])]
    model_steps = jax.random.randint(k_k, (), 1, sm.MAX_MODEL_STEPS + 1)
    return c._replace(scales=scales, model_steps=model_steps)


class AlignKeys(NamedTuple):
    """The twelve key slots of `aligned_sets` (each use keeps its random numbers)."""
    fit: Array
    fit_dynamics_only: Array
    fit_master: Array
    fit_refined: Array
    fit_paired: Array
    no_dynamics_perm: Array
    fit_no_dynamics: Array
    apply: Array
    shuffle: Array
    random_candidate: Array
    model_only: Array
    order: Array


class AlignStates(NamedTuple):
    """The seed's fitted states."""
    search: Any
    dynamics_only: Any
    master: Any
    no_dynamics: Any
    refined: Any
    paired: Any


def search_fits(keys: Array, sources: Array, use_reward: Array, aset: AlignSetup,
                tgt: Array):
    """The search's fits on a method axis: one program for every row.

    Rows that differ only in their inputs (the key, the source triplets, whether the reward
    agreement counts) are data along a leading axis, not traced paths of their own, so the
    search compiles once however many rows use it (`aset.search`'s settings and model).

    Args:
        keys: [k] PRNG keys.
        sources: [k, m, 2ds+1] source triplets.
        use_reward: [k] bool (False: the dynamics error alone).
        aset: `make_align_setup(...)`.
        tgt: [n, 2dt+1] the target triplets every row reads.

    Returns:
        `SearchState` with a leading [k] axis.
    """
    return jax.vmap(lambda k, s, use: search_core(k, s, tgt, aset.pair, aset.search_settings,
                                                  aset.model, use))(keys, sources, use_reward)


def fit_states(ks: AlignKeys, aset: AlignSetup, src: Array, tgt: Array) -> AlignStates:
    """Every learner's fit on the seed's random triplets."""
    ds = aset.pair.source.state_dim
    perm = jax.random.permutation(ks.no_dynamics_perm, src.shape[0])
    src_nodyn = src.at[:, ds + 1:].set(src[perm, ds + 1:])
    # The search, its no-dynamics control and its dynamics-only variant (the reward agreement
    # switched off) on one method axis.
    three = search_fits(jnp.stack([ks.fit, ks.fit_no_dynamics, ks.fit_dynamics_only]),
                        jnp.stack([src, src_nodyn, src]), jnp.array([True, True, False]),
                        aset, tgt)
    st, st_nodyn, st_dyn = (jax.tree.map(lambda x: x[i], three) for i in range(3))
    # The refined map and the paired FTrRBM start from this seed's search.
    st_ref = refine.refine_from_search(ks.fit_refined, st, src, tgt, aset.pair,
                                       aset.refine_settings, aset.model)
    st_pair = paired.train_on_pairs(ks.fit_paired, aset.paired_rbm, aset.search, st, src, tgt)
    return AlignStates(st, st_dyn, aset.master.fit(ks.fit_master, src, tgt), st_nodyn, st_ref,
                       st_pair)


def transferred(ks: AlignKeys, aset: AlignSetup, states: AlignStates, greedy_tr: Array
                ) -> dict:
    """method -> [n, 2dt+1] triplets of the mappings' own sets (every one applied with the
    same key)."""
    apply = lambda m, st, x: m.apply(ks.apply, st, x)
    pair = aset.pair
    family = candidate_family(pair.source.state_dim, pair.target.state_dim,
                              int(np.shape(pair.source_params.action_values)[0]),
                              int(np.shape(pair.target_params.action_values)[0]))
    cand = random_candidate(ks.random_candidate, family, aset.search_settings.coarse_scales)
    return {
        "search": apply(aset.search, states.search, greedy_tr),
        "search_model": apply(aset.search_model, states.search, greedy_tr),
        "master": apply(aset.master, states.master, greedy_tr),
        "refined": apply(aset.refined, states.refined, greedy_tr),
        "ftrrbm_paired": apply(aset.paired_rbm, states.paired.rbm, greedy_tr),
        "search_shuffled_source": apply(aset.search, states.search,
                                        transfer.shuffle_columns(ks.shuffle, greedy_tr)),
        "search_no_dynamics": apply(aset.search, states.no_dynamics, greedy_tr),
        # A random candidate is transferred whatever its verdict: no fallback.
        "search_random_candidate": apply(aset.search_no_fallback,
                                         with_choice(states.search, cand), greedy_tr),
    }


def filtered(aset: AlignSetup, state, triplets: Array, labelled, target_params):
    """(`search`'s set with the rows the model cannot explain last, its valid mask, the
    kept mask [n]) of the residual filter."""
    res, in_box = residuals(aset.model, state, triplets, target_params)
    keep = jnp.logical_or(~in_box, res <= MAX_RESIDUAL)
    # Kept rows first (in their random order), so a prefix of the set holds kept rows.
    order = jnp.argsort(~keep, stable=True)
    return jax.tree.map(lambda x: x[order], labelled), keep[order], keep


def model_only(ks: AlignKeys, aset: AlignSetup, state, n: int):
    """Random target `(s, a)` with `s'` from the search's target model (labelled, shuffled)."""
    tt, tp = aset.pair.target, aset.pair.target_params
    rand = tasks.random_transitions(ks.model_only, tt, tp, n)
    rand_tr = tasks.to_triplets(rand, tp)
    onehot = jax.nn.one_hot(rand.a_tm1, int(np.shape(tp.action_values)[0]))
    pred = jax.vmap(sm.rollout_change, (None, None, 0, 0, None))(
        aset.model, state.model, rand.s_tm1, onehot, 1)
    model_tr = rand_tr.at[:, tt.state_dim + 1:].set(rand.s_tm1 + pred)
    return transfer.shuffle_rows(ks.order, transfer.label(model_tr, tt, tp))


def diagnostics(states: AlignStates, keep: Array) -> AlignDiagnostics:
    """The learners' choices (`LEARNERS` order) and the refined and paired records."""
    learners = (states.search, states.dynamics_only, states.master, states.no_dynamics)
    stack = lambda f: jnp.stack([f(s) for s in learners])
    smap = states.refined.statemap
    return AlignDiagnostics(
        slots=stack(lambda s: s.choice.slots), signs=stack(lambda s: s.choice.signs),
        scales=stack(lambda s: s.choice.scales), actions=stack(lambda s: s.choice.actions),
        model_steps=stack(lambda s: s.choice.model_steps), score=stack(lambda s: s.score),
        null_score=stack(lambda s: s.null_score), ratio=stack(lambda s: s.ratio),
        reward_agreement=stack(lambda s: s.reward_agreement),
        informative=stack(lambda s: s.informative), refined_matrix=smap.matrix,
        refined_actions=jnp.argmax(smap.action_probs, axis=1).astype(jnp.int32),
        filtered_kept=jnp.mean(keep), paired_finite=states.paired.rbm.history.finite)


def aligned_sets(key: Array, aset: AlignSetup, src: Array, tgt: Array, greedy_tr: Array,
                 n: int) -> tuple[dict, dict, AlignDiagnostics]:
    """The seed's sample sets of `METHODS` (Transitions [n]), their valid-row masks and the
    diagnostics.

    For one seed, from the same random source and target triplets the RBMs learn from and the
    same greedy source triplets they transfer:

    - `search`: `search_mapping` (reward-aware, `s'` mapped from the source and completed by the
      target model where unmapped; when it is no better than its null it falls back to random
      episodes in the target model);
    - `search_model`: the same search, `s'` from the target model;
    - `search_filtered`: `search`'s samples without those the target model, inside its data
      box, cannot explain (normalised residual above 1: an error as large as a typical change);
    - `master`: MASTER's own form, scale 1, dynamics error alone;
    - `refined`: `refined_mapping` from the search's best candidates;
    - `ftrrbm_paired`: the paper's FTrRBM trained on the search's proposed pairs;
    - `search_plus_target`: the real target triplets the mapping used, then `search`'s
      transferred samples (at a count `n`: the `n_target_random` real ones and `n -
      n_target_random` transferred ones; below `n_target_random`, real ones only);

    and the controls that would expose a fake gain:

    - `search_shuffled_source`: the fitted search applied to column-shuffled greedy triplets;
    - `search_no_dynamics`: the search fitted on source triplets whose `s'` is permuted across
      rows (no dynamics left to match), applied to the greedy triplets;
    - `search_random_candidate`: a uniformly random member of the candidate family (slots,
      signs and actions uniform, each scale uniform on the coarse grid, steps uniform);
    - `model_only`: random target `(s, a)` with `s'` from the same target model, the
      augmentation a model alone gives without any mapping.

    Every mapping is built once (`make_align_setup`) from one `SearchConfig`, one
    `RefineConfig` and one target model, and the fits and the transfers read those same
    objects. Every set is labelled with Cart-Pole's own reward and termination functions.
    The search is also run without its reward agreement (dynamics error alone): what it
    chooses, and whether it passes its null, is recorded per seed (`AlignDiagnostics`), not
    solved by LSPI.

    Args:
        key: PRNG key.
        aset: `make_align_setup(...)` (its `pair` holds the tasks).
        src, tgt: the random source [m, 2ds+1] and target [n_t, 2dt+1] triplets.
        greedy_tr: [n, 2ds+1] the greedy source triplets every mapping transfers.
        n: samples per set.

    Returns:
        `(sets, valid, diagnostics)`: method -> `Transitions` [n] (rows in random order,
        except `search_plus_target`, real rows first); method -> [n] bool rows LSPI may use.
    """
    ks = AlignKeys(*jax.random.split(key, 12))
    tt, tp = aset.pair.target, aset.pair.target_params
    states = fit_states(ks, aset, src, tgt)
    out = transferred(ks, aset, states, greedy_tr)
    sets = {m: transfer.label(v, tt, tp) for m, v in out.items()}
    valid = {m: jnp.ones((n,), bool) for m in sets}
    sets["search_filtered"], valid["search_filtered"], keep = filtered(
        aset, states.search, out["search"], sets["search"], tp)
    sets["search_plus_target"] = jax.tree.map(lambda a, b: jnp.concatenate([a, b])[:n],
                                              transfer.label(tgt, tt, tp), sets["search"])
    sets["model_only"] = model_only(ks, aset, states.search, n)
    return sets, valid, diagnostics(states, keep)
