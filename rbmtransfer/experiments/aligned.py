"""The learned-correspondence rows of the experiments (`rbmtransfer.align`) and their controls.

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

Every set is labelled with Cart-Pole's own reward and termination functions. The search is
also run without its reward agreement (dynamics error alone): what it chooses, and whether
it passes its null, is recorded per seed (`AlignDiagnostics`), not solved by LSPI.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import tasks, transfer
from rbmtransfer.align import paired, refine, refined_mapping, search_mapping
from rbmtransfer.align import search as _search
from rbmtransfer.align import statemap as sm
from rbmtransfer.align.search import master_mapping
from rbmtransfer.rbm import TrainConfig, ftrrbm

Array = jax.Array

METHODS = ("search", "search_model", "search_filtered", "master",
           "refined", "ftrrbm_paired", "search_plus_target", "search_shuffled_source",
           "search_no_dynamics", "search_random_candidate", "model_only")
# Of which these are the controls.
CONTROLS = ("search_shuffled_source", "search_no_dynamics", "search_random_candidate",
            "model_only")

# A filtered sample's normalised residual bound (see the module docstring).
MAX_RESIDUAL = 1.0


class AlignSetup(NamedTuple):
    """The learned mappings of one experiment (host side, once)."""
    search: Any
    search_model: Any
    master: Any
    refined: Any
    paired_rbm: Any


def make_align_setup(source, source_params, target, target_params, n_hidden: int,
                     n_factors: int, rbm_max_epochs: int) -> AlignSetup:
    """The `align` mappings with their default settings (chosen on seeds 100-103; the
    search's third sweep on 300-309)."""
    search = search_mapping(source, source_params, target, target_params)
    return AlignSetup(
        search=search,
        search_model=search_mapping(source, source_params, target, target_params,
                                    next_state="model", name="search_model"),
        master=master_mapping(source, source_params, target, target_params),
        refined=refined_mapping(source, source_params, target, target_params),
        paired_rbm=paired.paired_rbm(ftrrbm, n_hidden, n_factors,
                                     TrainConfig(max_epochs=rbm_max_epochs)))


class AlignDiagnostics(NamedTuple):
    """Per-seed record of what the learners chose (leading seed axis when swept).

    Attributes:
        slots, signs, scales: [n_learners, ds] chosen correspondence of `search`,
          `search_dynamics_only`, `master`, `search_no_dynamics`.
        actions: [n_learners, n_sa] int32.
        steps: [n_learners] int32 target steps per source step.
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
    steps: Array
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


def residuals(state, triplets: Array, dt: int) -> tuple[Array, Array]:
    """Per-row normalised residual [n] of target triplets under the search's model (over the
    steps its choice spans, averaged over the mapped variables: the model itself completes
    the others), and whether the row lies in the model's data box [n]."""
    mstate = state.model
    s, a, s2 = triplets[:, :dt], triplets[:, dt], triplets[:, dt + 1:]
    n_ta = mstate.action_values.shape[0]
    onehot = jax.nn.one_hot(sm.decode_actions(mstate.action_values, a), n_ta)
    k = _search.steps_of(state)
    pred = jax.vmap(sm.rollout_change, (None, None, 0, 0, None))(
        _MODEL, mstate, s, onehot, k)
    mapped = _search.statemap_of(state, dt, n_ta).mapped
    sq = ((s2 - s - pred) / (k * mstate.delta_std)[None, :]) ** 2
    res = jnp.sum(sq * mapped[None, :], axis=1) / jnp.maximum(jnp.sum(mapped), 1.0)
    return res, sm.box_weights(mstate, s) > 0.5


# The target model of every mapping built by `make_align_setup` (their default).
_MODEL = _search.ridge_dynamics()


def random_candidate(key: Array, family: _search.Correspondence,
                     coarse: tuple) -> _search.Correspondence:
    """A uniformly random member of the candidate family (see the module docstring)."""
    k_d, k_s, k_k = jax.random.split(key, 3)
    i = jax.random.randint(k_d, (), 0, family.slots.shape[0])
    c = jax.tree.map(lambda x: jnp.asarray(x)[i], family)
    grid = jnp.asarray(coarse, jnp.float32)
    scales = grid[jax.random.randint(k_s, c.scales.shape, 0, grid.shape[0])]
    steps = jax.random.randint(k_k, (), 1, sm.MAX_STEPS + 1)
    return c._replace(scales=scales, steps=steps)


def aligned_sets(key: Array, setup, aset: AlignSetup, src: Array, tgt: Array,
                 greedy_tr: Array, n: int) -> tuple[dict, dict, AlignDiagnostics]:
    """The seed's sample sets of `METHODS` (Transitions [n]), their valid-row masks and the
    diagnostics.

    Args:
        key: PRNG key.
        setup: the experiment's `Setup` (tasks).
        aset: `make_align_setup(...)`.
        src, tgt: the random source [m, 2ds+1] and target [n_t, 2dt+1] triplets.
        greedy_tr: [n, 2ds+1] the greedy source triplets every mapping transfers.
        n: samples per set.

    Returns:
        `(sets, valid, diagnostics)`: method -> `Transitions` [n] (rows in random order,
        except `search_plus_target`, real rows first); method -> [n] bool rows LSPI may use.
    """
    (k_fit, k_fit_dyn, k_fit_master, k_fit_ref, k_fit_pair, k_nodyn_perm, k_fit_nodyn,
     k_apply, k_shuffle, k_rand_cand, k_model_only, k_order) = jax.random.split(key, 12)
    tt, tp = setup.target, setup.target_params
    dt = tt.state_dim
    ds = setup.source.state_dim
    perm = jax.random.permutation(k_nodyn_perm, src.shape[0])
    src_nodyn = src.at[:, ds + 1:].set(src[perm, ds + 1:])
    # The search, its no-dynamics control and its dynamics-only variant (the reward agreement
    # switched off) in one vmapped call: one compiled search.
    fit3 = jax.vmap(lambda k, s, use: _search.search_core(
        k, s, tgt, setup.source, setup.source_params, tt, tp, _search.SearchSettings(),
        _MODEL, use))
    three = fit3(jnp.stack([k_fit, k_fit_nodyn, k_fit_dyn]), jnp.stack([src, src_nodyn, src]),
                 jnp.array([True, True, False]))
    st, st_nodyn, st_dyn = (jax.tree.map(lambda x: x[i], three) for i in range(3))
    st_master = aset.master.fit(k_fit_master, src, tgt)
    # The refined map and the paired FTrRBM start from this seed's search.
    st_ref = refine.refine_from_search(k_fit_ref, st, src, tgt, setup.source,
                                       setup.source_params, tt, tp)
    st_pair = paired.train_on_pairs(k_fit_pair, aset.paired_rbm, aset.search, st, src, tgt)

    label = lambda v: transfer.label(v, tt, tp)
    out = {
        "search": aset.search.apply(k_apply, st, greedy_tr),
        "search_model": aset.search_model.apply(k_apply, st, greedy_tr),
        "master": aset.master.apply(k_apply, st_master, greedy_tr),
        "refined": aset.refined.apply(k_apply, st_ref, greedy_tr),
        "ftrrbm_paired": aset.paired_rbm.apply(k_apply, st_pair.rbm, greedy_tr),
        "search_shuffled_source": aset.search.apply(
            k_apply, st, transfer.shuffle_columns(k_shuffle, greedy_tr)),
        "search_no_dynamics": aset.search.apply(k_apply, st_nodyn, greedy_tr),
    }
    family = _search.candidate_family(ds, dt, int(np.shape(setup.source_params.action_values)[0]),
                                      int(np.shape(tp.action_values)[0]))
    cand = random_candidate(k_rand_cand, family, _search.SearchSettings().coarse_scales)
    out["search_random_candidate"] = aset.search.apply(
        k_apply, st._replace(choice=cand, informative=jnp.array(True)), greedy_tr)
    sets = {m: label(v) for m, v in out.items()}
    valid = {m: jnp.ones((n,), bool) for m in sets}

    res, in_box = residuals(st, out["search"], dt)
    keep = jnp.logical_or(~in_box, res <= MAX_RESIDUAL)
    # Kept rows first (in their random order), so a prefix of the set holds kept rows.
    order = jnp.argsort(~keep, stable=True)
    sets["search_filtered"] = jax.tree.map(lambda x: x[order], sets["search"])
    valid["search_filtered"] = keep[order]

    real = label(tgt)
    sets["search_plus_target"] = jax.tree.map(lambda a, b: jnp.concatenate([a, b])[:n],
                                              real, sets["search"])

    rand = tasks.random_transitions(k_model_only, tt, tp, n)
    rand_tr = tasks.to_triplets(rand, tp)
    onehot = jax.nn.one_hot(rand.a_tm1, int(np.shape(tp.action_values)[0]))
    pred = jax.vmap(sm.rollout_change, (None, None, 0, 0, None))(
        _MODEL, st.model, rand.s_tm1, onehot, 1)
    model_tr = rand_tr.at[:, dt + 1:].set(rand.s_tm1 + pred)
    sets["model_only"] = transfer.shuffle_rows(k_order, label(model_tr))

    states = (st, st_dyn, st_master, st_nodyn)
    stack = lambda f: jnp.stack([f(s) for s in states])
    diag = AlignDiagnostics(
        slots=stack(lambda s: s.choice.slots), signs=stack(lambda s: s.choice.signs),
        scales=stack(lambda s: s.choice.scales), actions=stack(lambda s: s.choice.actions),
        steps=stack(lambda s: s.choice.steps), score=stack(lambda s: s.score),
        null_score=stack(lambda s: s.null_score), ratio=stack(lambda s: s.ratio),
        reward_agreement=stack(lambda s: s.reward_agreement),
        informative=stack(lambda s: s.informative),
        refined_matrix=st_ref.statemap.matrix,
        refined_actions=jnp.argmax(st_ref.statemap.action_probs, axis=1).astype(jnp.int32),
        filtered_kept=jnp.mean(keep), paired_finite=st_pair.rbm.history.finite)
    return sets, valid, diag
