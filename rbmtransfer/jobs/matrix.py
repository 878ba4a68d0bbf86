"""`rbmtransfer run matrix`: the guarded search on every built-in pair of tasks. The job's
spec: a resumable sweep per pair, their summaries gathered with the matrix's goals."""
from __future__ import annotations

import argparse

from rbmtransfer.jobs.job import JobArgs, JobSpec, Sweep, run_job
from rbmtransfer.jobs.matrix_pairs import (
    DEVELOPMENT,
    PAIRS,
    ROWS,
    SKIPPED,
    SMALL,
    SOURCES,
    TARGETS,
    MatrixPreset,
    PairSetup,
    SourceSpec,
    TargetSpec,
    check_pairs,
    make_pair_setup,
    missing_package,
    scaled,
)
from rbmtransfer.jobs.matrix_plot import plot
from rbmtransfer.jobs.matrix_seed import (
    RESULT_LIKE,
    SeedResult,
    run_pair,
    seed_result,
    source_policy,
)
from rbmtransfer.jobs.matrix_summary import (
    goals,
    report_text,
    success_rate,
    summarise_pair,
    wilson,
)

# Re-exported: the matrix's pieces stay reachable from the job module.
__all__ = ["DEFAULT_CHUNK", "DEVELOPMENT", "PAIRS", "RESULT_LIKE", "ROWS", "SKIPPED", "SMALL",
           "SOURCES", "TARGETS", "MatrixPreset", "PairSetup", "SeedResult", "SourceSpec",
           "TargetSpec", "check_pairs", "goals", "make_pair_setup", "matrix_job",
           "missing_package", "plot", "report_text", "run_pair", "scaled", "seed_result",
           "source_policy", "success_rate", "summarise_pair", "wilson"]

# Seeds per compiled call: a pair's progress is reported (and saved) after each chunk.
DEFAULT_CHUNK = 5


def _sweep(setup: PairSetup, i: int, n: int, a: JobArgs) -> Sweep:
    """The resumable sweep of the `i`-th of `n` pairs; its summary starts with the pair."""
    def summarise(raw: dict) -> dict:
        summary = summarise_pair(setup, raw["result"])
        summary["wall_s"] = raw["wall_s"]
        summary["seeds"] = raw["seeds"].tolist()  # of per_seed_control_steps (compare)
        return {"pair": setup.name, **summary}

    return Sweep(
        name=f"matrix_{setup.name}", desc=f"matrix {setup.name} ({i + 1}/{n})",
        config={"experiment": "matrix", "pair": setup.name, "small": a.small,
                "preset": setup.preset._asdict(), "first_seed": a.first_seed},
        run=lambda todo, **kw: run_pair(setup, todo, label=f"{setup.name}: ", **kw)["wall_s"],
        like=RESULT_LIKE, summarise=summarise)


def _gather(pairs: tuple, a: JobArgs, summaries: list, this_run_s: float) -> dict:
    """`matrix.json`: the pairs' summaries, the cells skipped with their reasons (a missing
    package, `SKIPPED`), the pairs not asked for (`--pairs`), the goals and the wall
    times."""
    by_pair = {s["pair"]: {k: v for k, v in s.items() if k != "pair"} for s in summaries}
    walls = {pair: s["wall_s"].get("total", 0.0) for pair, s in by_pair.items()}
    seeds = summaries[-1]["seeds"] if summaries else []
    skipped = {q: f"needs {missing_package(q)}" for q in PAIRS
               if q not in pairs and missing_package(q)} | dict(SKIPPED)
    return {"experiment": "matrix", "small": a.small, "n_seeds": len(seeds),
            "first_seed": a.first_seed, "seeds": seeds,
            "preset": (SMALL if a.small else MatrixPreset())._asdict(),
            "pairs": by_pair, "skipped_pairs": skipped,
            "not_asked": [q for q in PAIRS if q not in pairs and q not in skipped],
            "goals": goals(by_pair),
            "development": DEVELOPMENT,
            "wall_s": {"per_pair": walls, "total": sum(walls.values()), "this_run": this_run_s}}


def matrix_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run matrix`: the transfer matrix over `PAIRS`.

    Per seed of every pair the guarded search and its controls against random target
    samples (`matrix_seed.seed_result`). Targets whose runs end at the cap or at once
    (`TargetSpec.bimodal`, L&P) report the success rate (the share of seeds whose every
    evaluation start reaches the cap) beside the mean. Every pair runs as its own resumable
    sweep (`<out>/matrix_<pair>.json`, `--chunk`/`--resume` as the other jobs);
    `<out>/matrix.json` gathers the summaries and `matrix.png` is the heat map of paired
    differences against random.

    Options: `--pairs a,b` (default all; without gymnax installed, all but the gymnax
    pair, which `skipped_pairs` names), `--seeds` (default 20), `--out` (default
    experiments/results/matrix/), `--json`, `--quiet`, `--small` (tiny sizes: a smoke run),
    `--chunk K` (seeds per compiled call, default `DEFAULT_CHUNK`), `--resume` (continue
    each pair from `matrix_<pair>.partial.json`, or add seeds to its finished result; it
    refuses another `--first-seed`), `--first-seed N` (seeds N..N+seeds-1, default 0: seeds
    nobody tuned on, e.g. 1000),
    `--compare REFERENCE.json` (as `figures.ip_cp_job`).

    JSON layout (`matrix.json`): `pairs`: pair -> `summarise_pair`'s report (and the
    `seeds` of its per-seed values); `goals`; `first_seed` and `seeds`;
    `development` (the pairs and seeds the guard was tuned on); `n_seeds`; `preset`;
    `wall_s` (per pair and total); `environment`; `plots`. Each pair's own
    `matrix_<pair>.json` holds its per-seed raw results (`rbmtransfer.jobs.checkpoint`).
    """
    pairs = check_pairs(getattr(args, "pairs", None))

    def sweeps(a: JobArgs) -> list[Sweep]:
        p = SMALL if a.small else MatrixPreset()
        setups = [make_pair_setup(pair, p) for pair in pairs]  # gymnax missing: an error now
        return [_sweep(setup, i, len(setups), a) for i, setup in enumerate(setups)]

    return run_job(JobSpec(name="matrix", command="matrix", sweeps=sweeps, plot=plot,
                           report=report_text, chunk=DEFAULT_CHUNK, least_seeds=2,
                           refuse=("save", "load"), first_seed=True,
                           gather=lambda a, s, t: _gather(pairs, a, s, t)), args)
