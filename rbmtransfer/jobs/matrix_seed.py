"""The transfer matrix's per-seed code (`seed_result`: the rows of one seed of one pair) and
its chunked sweep over a pair's seeds (`run_pair`)."""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import guard as _guard
from rbmtransfer import tasks, transfer
from rbmtransfer.jobs.job import run_chunks
from rbmtransfer.jobs.matrix_pairs import PairSetup, learner, scaled
from rbmtransfer.jobs.validate import LP_MAX_LEN
from rbmtransfer.rl import sarsa
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import lspi
from rbmtransfer.rl.policy import greedy_policy

__all__ = ["RESULT_LIKE", "SeedData", "SeedResult", "run_pair", "seed_data", "seed_result",
           "source_data", "source_policy"]

Array = jax.Array


class SeedResult(NamedTuple):
    """One seed of one pair (leading seed axis when swept).

    Attributes:
        control_steps: [n_rows] float32 mean steps of each row's greedy policy.
        converged: [n_rows] bool, LSPI converged.
        iterations: [n_rows] int32 LSPI iterations.
        guard: the guard's `GuardDecision`.
        informative: [] bool, the search's own verdict.
        ratio: [] the search's score over its null.
        source_reward: [] mean reward of the greedy source samples (policy quality).
        guarded_terminal_fraction: [] share of terminal rows in the guarded set.
    """
    control_steps: Array
    converged: Array
    iterations: Array
    guard: _guard.GuardDecision
    informative: Array
    ratio: Array
    source_reward: Array
    guarded_terminal_fraction: Array


def source_policy(key: Array, setup: PairSetup):
    """`(policy, weights)`: the source's near-optimal policy for this seed (`SourceSpec`)."""
    spec, p = setup.source_spec, setup.preset
    if spec.policy == "sarsa":
        policy, weights, _ = sarsa.source_policy(key, spec.task, num_episodes=p.sarsa_episodes)
        return policy, weights
    if spec.policy == "pump":
        return spec.pump, None
    basis, config = learner("lp", p)
    n_episodes = scaled(spec.lspi_episodes, p, least=10)
    source, source_params = setup.pair.source, setup.pair.source_params
    tr, mask = tasks.random_episodes(key, source, source_params, n_episodes, LP_MAX_LEN)
    na = int(source_params.action_values.shape[0])
    return greedy_policy(basis, na), lspi(tr, basis, na, config, mask=mask).weights


def _solve(setup: PairSetup, sets):
    """LSPI on each set (leaves [n_rows, n]), one after the other (seed by seed under a
    vmap, as `offline.solve_sets` solves: a batched loop runs as long as its slowest seed)."""
    na = int(setup.pair.target_params.action_values.shape[0])

    @jax.custom_batching.sequential_vmap
    def solve(sets):
        return jax.lax.map(lambda tr: lspi(tr, setup.basis, na, setup.lspi_config), sets)
    return solve(sets)


class SeedData(NamedTuple):
    """What one seed of one pair draws before anything is fitted (`seed_data`), with the
    keys its later steps use."""
    k_fit: Array
    k_apply: Array
    k_hand: Array
    k_eval: Array
    src: Array            # [m, 2ds+1] random source triplets
    tgt: Array            # [n_random, 2dt+1] random target triplets
    greedy: Any           # Transitions [n] of the seed's source policy
    greedy_tr: Array      # [n, 2ds+1] the same as triplets
    random: Any           # Transitions [n] random target samples, rows shuffled


def source_data(k_src: Array, k_pol: Array, k_greedy: Array, setup: PairSetup, n: int):
    """`(random source triplets [m, 2ds+1], n greedy source Transitions)` of one seed, from
    `SourceSpec.num_envs` environments (the samplers' defaults where None); `seed_data` and
    `select.select_seed` draw them alike."""
    S, sp, spec = setup.pair.source, setup.pair.source_params, setup.source_spec
    envs = {} if spec.num_envs is None else {"num_envs": spec.num_envs}
    src = transfer.random_triplets(k_src, S, sp, setup.size(spec.n_random), **envs)
    greedy = transfer.policy_transitions(k_greedy, S, sp, *source_policy(k_pol, setup), n,
                                         **envs)
    return src, greedy


def seed_data(key: Array, setup: PairSetup) -> SeedData:
    """The seed's random source and target triplets, its greedy source samples and the
    random row's samples, from its key's slots (`seed_result` step 1)."""
    (k_src, k_tgt, k_pol, k_greedy, k_fit, k_apply, k_rand, k_order, k_hand,
     k_eval) = jax.random.split(key, 10)
    tspec = setup.target_spec
    S, sp, T, tp = setup.pair
    n = setup.size(tspec.n_samples)
    src, greedy = source_data(k_src, k_pol, k_greedy, setup, n)
    tgt = tasks.to_triplets(tasks.random_transitions(
        k_tgt, T, tp, setup.size(tspec.n_random), num_envs=tspec.num_envs), tp)
    greedy_tr = tasks.to_triplets(greedy, sp)
    random = transfer.shuffle_rows(k_order, tasks.random_transitions(
        k_rand, T, tp, n, num_envs=tspec.num_envs))
    return SeedData(k_fit, k_apply, k_hand, k_eval, src, tgt, greedy, greedy_tr, random)


def seed_result(key: Array, setup: PairSetup) -> SeedResult:
    """The matrix's rows for one seed of one pair; jittable.

    Each pair (`PAIRS`) is a source with a validated near-optimal policy and a target with its
    validated learner. Per seed (`seed_result`, one jittable function of the key, vmapped over
    seeds by `rbmtransfer.sweep.run`):

    1. random source and target triplets (the target's drawn from few environments where many
       would stop before the task fails: `TargetSpec.num_envs`), and `n` greedy source triplets
       of the seed's source policy;
    2. the search (`align.search_mapping`, default settings, its fallback on) wrapped by the
       guard (`guard.guarded_mapping`, default `GuardConfig`), fitted once; the guard's
       target-data fallback is the `random` row's own samples (`target_samples`), so a refusal
       hands LSPI exactly what the no-transfer row gets at the same budget;
    3. the sets LSPI learns from, `n` rows each (`ROWS`):
       - `random`: random target samples (no transfer; the baseline every row is paired with);
       - `guarded`: the set the guard keeps (transferred, real target data or model episodes);
       - `unguarded`: the search's transfer with no fallback and no guard;
       - `search_plus_target`: the real target triplets the mapping used, then the search's
         transfer (fallback on, guard off);
       - `hand_coded`: the greedy source triplets through a hand-coded map, where one exists;
    4. the target's LSPI on each set and the greedy policy's mean steps from `n_eval_starts`
       real target starts (the same starts for every row of a seed).

    Only random target triplets and the fitted target model reach the guard; the real
    evaluation judges the rows, never chooses them.
    """
    d = seed_data(key, setup)
    k_fit, k_apply, k_hand, k_eval = d.k_fit, d.k_apply, d.k_hand, d.k_eval
    src, tgt, greedy, greedy_tr, random = d.src, d.tgt, d.greedy, d.greedy_tr, d.random
    _, _, T, tp = setup.pair
    n = setup.size(setup.target_spec.n_samples)
    state = setup.guarded.fit(k_fit, src, tgt)
    # The guard's target-data fallback is the random row itself (n rows: no tiling), so a
    # refusal to target data gives the no-transfer result at the same budget.
    kept, decision = setup.guarded.decide(k_apply, state, greedy_tr,
                                          tasks.to_triplets(random, tp))
    label = lambda x: transfer.label(x, T, tp)
    searched = label(setup.search.apply(k_apply, state.inner, greedy_tr))
    sets = {
        "random": random,
        "guarded": label(kept),
        "unguarded": label(setup.unguarded.apply(k_apply, state.inner, greedy_tr)),
        "search_plus_target": jax.tree.map(lambda a, b: jnp.concatenate([a, b])[:n],
                                           label(tgt), searched),
    }
    if setup.hand_coded is not None:
        hstate = setup.hand_coded.fit(None, greedy_tr, tgt)
        sets["hand_coded"] = label(setup.hand_coded.apply(k_hand, hstate, greedy_tr))
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[sets[r] for r in setup.rows])
    res = _solve(setup, stacked)
    na = int(tp.action_values.shape[0])
    p = setup.preset
    steps = jax.vmap(lambda w: jnp.mean(evaluate(
        k_eval, T, tp, greedy_policy(setup.basis, na), w, p.n_eval_starts,
        cap=p.cap).steps.astype(jnp.float32)))(res.weights)
    return SeedResult(
        control_steps=steps, converged=res.converged, iterations=res.iterations,
        guard=decision, informative=state.inner.informative, ratio=state.inner.ratio,
        source_reward=jnp.mean(greedy.r_t),
        guarded_terminal_fraction=jnp.mean(sets["guarded"].terminated_t.astype(jnp.float32)))


_SEED_FNS: dict = {}


def _seed_fn(setup: PairSetup):
    # One function object per pair and preset, so sweep.run's compile cache is reused.
    k = (setup.name, setup.preset)
    if k not in _SEED_FNS:
        _SEED_FNS[k] = lambda key: seed_result(key, setup)
    return _SEED_FNS[k]


def run_pair(setup: PairSetup, seeds, *, chunk: int, bar, on_chunk=None, label: str = "") -> dict:
    """Sweeps `seed_result` of one pair over `seeds` in chunks, reporting each chunk.

    Returns:
        dict with `result` (SeedResult of NumPy arrays `[n_seeds, ...]`) and `wall_s`
        (`first_chunk_incl_compile`, `total`).
    """
    # The pair's name and preset determine its setup (`make_pair_setup`).
    result, clock = run_chunks(_seed_fn(setup), np.asarray(seeds), chunk=chunk, bar=bar,
                               on_chunk=on_chunk, label=label, log=True,
                               program_key=f"matrix.{setup.name}:{setup.preset!r}")
    return {"result": result, "wall_s": clock.wall}


# The structure of a `SeedResult` (`checkpoint.stack`'s template).
RESULT_LIKE = SeedResult(*SeedResult._fields)._replace(
    guard=_guard.GuardDecision(*_guard.GuardDecision._fields))
