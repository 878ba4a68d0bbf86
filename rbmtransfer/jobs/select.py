"""`rbmtransfer run select`: source selection (`guard.rank_sources`) for each target of the
transfer matrix, judged in hindsight by the matrix's own per-seed results.

Per target, per seed: every matrix source of that target is searched and guarded as the
matrix's `seed_result` does it (its setups, its keys, its random and policy triplets), so the
guard's decisions are the matrix's; `guard.rank_records` ranks them from target data only.
The matrix's per-seed control steps (`<matrix>/matrix_<pair>.json`: each pair's guarded row,
and the random row for "none") say afterwards what each choice was worth.
"""
from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import guard as _guard
from rbmtransfer import tasks, transfer
from rbmtransfer.jobs.job import DEFAULT_SEEDS, JobArgs, JobSpec, Sweep, run_chunks, run_job
from rbmtransfer.jobs.matrix_pairs import (
    PAIRS,
    SMALL,
    TARGETS,
    MatrixPreset,
    PairSetup,
    check_pairs,
    make_pair_setup,
)
from rbmtransfer.jobs.matrix_seed import source_data
from rbmtransfer.jobs.select_summary import (
    load_matrix_steps,
    report_text,
    summarise_target,
)

__all__ = ["DEFAULT_CHUNK", "RESULT_LIKE", "select_job", "select_seed", "targets_of"]

DEFAULT_CHUNK = 5
# The structure of one seed's records (`checkpoint.stack`'s template): leaves [n_sources].
RESULT_LIKE = _guard.SourceRecord(*_guard.SourceRecord._fields)._replace(
    guard=_guard.GuardDecision(*_guard.GuardDecision._fields))


def targets_of(pairs: tuple) -> dict[str, tuple[str, ...]]:
    """target -> the asked pairs into it (matrix order), for targets with at least one."""
    out: dict[str, list] = {}
    for t in TARGETS:
        ps = [p for p in pairs if PAIRS[p][1] == t]
        if ps:
            out[t] = ps
    return {t: tuple(ps) for t, ps in out.items()}


def select_seed(key: jax.Array, setups: tuple[PairSetup, ...]) -> _guard.SourceRecord:
    """The `SourceRecord` of every source of one target for one seed (leaves [n_sources]);
    jittable. The keys, sizes and triplets are `matrix_seed.seed_result`'s, so each
    source's search and guard see what they see in the matrix; every source's guard gets
    the same target data and decide key (the same model and starts)."""
    (k_src, k_tgt, k_pol, k_greedy, k_fit, k_apply, k_rand, k_order, _,
     _) = jax.random.split(key, 10)
    first = setups[0]
    tspec, (_, _, T, tp) = first.target_spec, first.pair
    tgt = tasks.to_triplets(tasks.random_transitions(
        k_tgt, T, tp, first.size(tspec.n_random), num_envs=tspec.num_envs), tp)
    n = first.size(tspec.n_samples)
    random = tasks.to_triplets(transfer.shuffle_rows(k_order, tasks.random_transitions(
        k_rand, T, tp, n, num_envs=tspec.num_envs)), tp)
    records = []
    for setup in setups:
        src, greedy = source_data(k_src, k_pol, k_greedy, setup, n)
        records.append(_guard.source_record(setup.guarded, k_fit, k_apply, src, tgt,
                                            tasks.to_triplets(greedy, setup.pair.source_params),
                                            random))
    return jax.tree.map(lambda *xs: jnp.stack(xs), *records)


_SEED_FNS: dict = {}


def _seed_fn(setups: tuple[PairSetup, ...]):
    # One function object per target's pairs and preset, so sweep.run's compile cache is
    # reused.
    k = (tuple(s.name for s in setups), setups[0].preset)
    if k not in _SEED_FNS:
        _SEED_FNS[k] = lambda key: select_seed(key, setups)
    return _SEED_FNS[k]


def _sweep(target: str, setups: tuple, steps: dict, a: JobArgs, i: int, n: int) -> Sweep:
    """The resumable sweep of one target: its sources' records per seed, then the ranking
    and the hindsight (`summarise_target`)."""
    names = [s.name for s in setups]

    def run(todo, *, chunk, bar, on_chunk=None):
        _, clock = run_chunks(_seed_fn(setups), np.asarray(todo), chunk=chunk, bar=bar,
                              on_chunk=on_chunk, label=f"select {target}: ", log=True,
                              program_key=f"select.{','.join(names)}:{setups[0].preset!r}")
        return clock.wall

    def summarise(raw: dict) -> dict:
        summary = summarise_target(target, setups, raw["result"], raw["seeds"], steps)
        return {"target": target, **summary, "wall_s": raw["wall_s"],
                "seeds": np.asarray(raw["seeds"]).tolist()}

    return Sweep(name=f"select_{target}", desc=f"select {target} ({i + 1}/{n})",
                 config={"experiment": "select", "target": target, "pairs": names,
                         "small": a.small, "preset": setups[0].preset._asdict(),
                         "first_seed": a.first_seed},
                 run=run, like=RESULT_LIKE, summarise=summarise)


def _gather(a: JobArgs, summaries: list, this_run_s: float, matrix_dir: str) -> dict:
    by_target = {s["target"]: {k: v for k, v in s.items() if k != "target"} for s in summaries}
    walls = {t: s["wall_s"].get("total", 0.0) for t, s in by_target.items()}
    judged = [s["hindsight"]["within_best"] for s in by_target.values()]
    return {"experiment": "select", "small": a.small,
            "n_seeds": len(summaries[-1]["seeds"]) if summaries else 0,
            "first_seed": a.first_seed, "matrix": matrix_dir,
            "preset": (SMALL if a.small else MatrixPreset())._asdict(),
            "targets": by_target,
            "goal_within_best_every_target": bool(judged) and all(judged),
            "wall_s": {"per_target": walls, "total": sum(walls.values()),
                       "this_run": this_run_s}}


def select_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run select`: which source `rank_sources` picks for each matrix target,
    and whether that was the best in hindsight.

    Per target (the targets of `--pairs`, default every pair whose packages are installed),
    per seed: the records of its sources (`select_seed`), ranked by `guard.rank_records`
    (kept sources by the model return of their kept set; "none" where the guard refuses
    all). The hindsight reads the matrix's per-seed control steps (`--matrix DIR`, default
    experiments/results/matrix/, the same preset, `--small` or not, and seeds): a source's
    transfer is its pair's guarded row, "none" the random row. The best in hindsight is the
    option (a source or "none") with the most mean steps over the seeds; the choice is
    within the best when the best's paired 95% interval against random overlaps the
    interval of the chosen transfers (each seed's chosen row) against random.

    Options: `--pairs`, `--seeds` (default 20, at least 2), `--first-seed`, `--matrix`,
    `--out` (default experiments/results/select/), `--small`, `--chunk`, `--resume`,
    `--json`, `--quiet`. The matrix's files must hold every asked seed of
    every asked pair (an error says which `run matrix` to run, before any compile).

    JSON (`select.json`): `targets`: target -> `summarise_target`'s report (per-seed
    choices and reasons, choice counts, paired intervals of every option and of the choice,
    the best in hindsight, `within_best`, agreement with the matrix's guard);
    `goal_within_best_every_target`; `wall_s`.
    """
    pairs = check_pairs(getattr(args, "pairs", None))
    matrix_dir = getattr(args, "matrix", None) or os.path.join("experiments", "results",
                                                               "matrix")

    def sweeps(a: JobArgs) -> list[Sweep]:
        p = SMALL if a.small else MatrixPreset()
        seeds = list(range(a.first_seed, a.first_seed + (a.seeds or DEFAULT_SEEDS)))
        groups = targets_of(pairs)
        steps = {t: load_matrix_steps(matrix_dir, ps, seeds, p, a.small)
                 for t, ps in groups.items()}  # a missing matrix result: an error now
        setups = {t: tuple(make_pair_setup(q, p) for q in ps) for t, ps in groups.items()}
        return [_sweep(t, setups[t], steps[t], a, i, len(groups))
                for i, t in enumerate(groups)]

    return run_job(JobSpec(name="select", command="select", sweeps=sweeps, plot=lambda r, o: [],
                           report=report_text, chunk=DEFAULT_CHUNK, least_seeds=2,
                           refuse=("save", "load"), first_seed=True,
                           gather=lambda a, s, t: _gather(a, s, t, matrix_dir)), args)
