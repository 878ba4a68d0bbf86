"""`rbmtransfer run robustness`, paper section 5.3 (Figures 5 and 6): FTrRBM against the
sparse-coded inter-task mapping. The job's spec and its chunked sweep (`run`)."""
from __future__ import annotations

import argparse

import numpy as np

from rbmtransfer import sweep
from rbmtransfer.jobs.job import FIXED_BYTES, JobArgs, JobSpec, Sweep, run_chunks, run_job
from rbmtransfer.jobs.progress import bar as progress_bar
from rbmtransfer.jobs.robustness_plot import plot
from rbmtransfer.jobs.robustness_seed import (
    METHODS,
    SOURCES,
    RobustnessPreset,
    SeedResult,
    Setup,
    make_setup,
    preset,
    seed_result,
)
from rbmtransfer.jobs.robustness_summary import PAPER, report_text, summarise

# Re-exported: the study's pieces stay reachable from the job module.
__all__ = ["FIXED_BYTES", "METHODS", "PAPER", "SEED_BYTES", "RobustnessPreset", "SeedResult",
           "Setup", "make_setup", "plot", "preset", "report_text", "robustness_job", "run",
           "seed_result", "summarise"]

# Peak resident memory of one seed in a sweep call, at the paper's sizes, with a margin.
# Measured with `/usr/bin/time -v rbmtransfer run robustness --source S --seeds N --quiet`
# (one call, one CPU device): IP 1 / 4 / 8 seeds 1.47 / 1.97 / 2.62 GB (0.16 GB per seed),
# MC 1 / 4 seeds 1.54 / 2.16 GB (0.21 GB per seed); about 1.3 GB does not grow with the
# seeds (`job.FIXED_BYTES`). The margin (x1.5, rounded up) leaves room for more methods per
# seed; re-measure when the per-seed work grows.
SEED_BYTES = {"ip": 0.25e9, "mc": 0.32e9}

_SEED_FNS: dict = {}


def _seed_fn(setup: Setup):
    # One function object per preset, so sweep.run's compile cache is reused across calls.
    if setup.preset not in _SEED_FNS:
        _SEED_FNS[setup.preset] = lambda key: seed_result(key, setup)
    return _SEED_FNS[setup.preset]


def run(p: RobustnessPreset, seeds, *, chunk: int | None = None, progress: bool = True,
        on_chunk=None, bar=None) -> dict:
    """Runs the study for `seeds` in chunks of `chunk` seeds (one compiled sweep).

    Each chunk is one call of `rbmtransfer.sweep.run(..., chunk=chunk)` (vmapped, sharded
    over devices); the last chunk is padded by repeating its last seed so every call has the
    same shape (one compile), and the padding is dropped. Results do not depend on `chunk`
    (bit for bit for the same chunk size).

    Cost: every stage is vmapped but LSPI, which `offline.solve_sets` runs seed by seed,
    set by set, on each count's own slice; the job's default chunk keeps the estimated peak
    within half of physical memory (`SEED_BYTES`). Measured wall times are in the JSON
    (`wall_s`, with the machine's load average).

    Args:
        p: the preset.
        seeds: int count or list of int seeds.
        chunk: seeds per sweep call (memory and progress granularity); default all seeds in
          one call.
        progress: tqdm bar on stderr (seeds done / seeds asked), unless `bar` is given.
        on_chunk: optional `on_chunk(block_seeds [k], SeedResult [k, ...], wall_s)` after
          every chunk (`wall_s`: the times so far).
        bar: a tqdm bar to advance by the seeds of every chunk instead of a new one.

    Returns:
        dict with `result` (SeedResult of NumPy arrays `[n_seeds, ...]`), `seeds`, `chunk`,
        `wall_s` (`first_chunk_incl_compile`, `total`) and `chunk_wall_s` (per chunk).
    """
    seeds = np.arange(seeds) if isinstance(seeds, (int, np.integer)) else np.asarray(seeds)
    chunk = len(seeds) if chunk is None else sweep.check_chunk(chunk)
    fn = _seed_fn(make_setup(p))
    seeds = np.arange(seeds) if isinstance(seeds, (int, np.integer)) else np.asarray(seeds)
    chunk = len(seeds) if chunk is None else sweep.check_chunk(chunk)
    fn = _seed_fn(make_setup(p))
    own_bar = bar is None
    if own_bar:
        bar = progress_bar(f"robustness {p.source}->cp", len(seeds), progress)
    result, clock = run_chunks(fn, seeds, chunk=chunk, bar=bar, on_chunk=on_chunk,
                               program_key=f"robustness:{p!r}")
    if own_bar:
        bar.close()
    return {"result": result, "seeds": seeds, "wall_s": clock.wall,
            "chunk_wall_s": clock.chunk_wall, "chunk": chunk}


def _sweeps(source: str, a: JobArgs) -> list[Sweep]:
    """The study's one sweep for `source`."""
    p = preset(source, small=a.small)

    def summary(raw: dict) -> dict:
        res = summarise(p, raw)
        res["small"] = a.small
        res["seeds_from_an_earlier_run"] = raw["n_before"]
        return res

    return [Sweep(name=f"robustness_{source}", desc=f"robustness {source}->cp",
                  config={"experiment": f"robustness_{source}", "small": a.small,
                          "preset": p._asdict()},
                  run=lambda todo, **kw: run(p, todo, **kw)["wall_s"],
                  like=SeedResult(*SeedResult._fields), summarise=summary)]


def robustness_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run robustness`: paper section 5.3, Figures 5 (IP->CP) and 6 (MC->CP).

    FTrRBM against the sparse-coded inter-task mapping, source Inverted Pendulum (`--source
    ip`) or Mountain Car (`--source mc`), target Cart-Pole; per seed `seed_result`
    (`robustness_seed`), the report in `robustness_summary`, the plot in `robustness_plot`.

    Options: `--source ip|mc` (default ip), `--seeds` (default 20), `--out` (default
    experiments/results/robustness_<source>/), `--json`, `--quiet`, `--small` (tiny sizes, a
    smoke run, not the paper's experiment), `--chunk K` (seeds per compiled call; default
    `job.default_chunk` of `SEED_BYTES`), `--resume` (continue from
    `robustness_<source>.partial.json`, written after every chunk, or add seeds to a finished
    result; as `figures.ip_cp_job`),
    `--compare REFERENCE.json` (as `figures.ip_cp_job`).

    JSON layout: `samples` [n_sizes] (transferred sample counts); `target_counts`;
    `control_steps` and `lspi_iterations`: "<source>/<n_target>/<method>" ->
    `{"mean": [n_sizes], "ci95": [n_sizes]}` (95% Student-t half-widths over seeds; methods
    `ftrrbm`, `sparse_coding`, `random`, and `hand_coded` for ip; `random`/`hand_coded` do not
    depend on the target count and repeat the same values, see `shared_across_target_counts`);
    `paired_difference_ftrrbm_minus_sparse`: "<source>/<n_target>" -> {"mean", "ci95"} of the
    per-seed difference; `ftrrbm_training`; `source_policy`; `paper`; `wall_s` (summed over
    resumed runs); `machine`; `environment` (as `figures.ip_cp_job`); `plots`; `json`;
    `config`, `chunk`, `partial` (false), `dtypes` and `per_seed` (the raw per-seed results;
    `rbmtransfer.jobs.checkpoint`).
    """
    source = getattr(args, "source", None) or "ip"
    if source not in SOURCES:
        raise ValueError(f"--source must be 'ip' or 'mc', got {source!r}")
    return run_job(JobSpec(name=f"robustness_{source}", command="robustness",
                           sweeps=lambda a: _sweeps(source, a), plot=plot, report=report_text,
                           seed_bytes=SEED_BYTES[source], refuse=("save", "load")), args)
