"""The skeleton every `rbmtransfer run` job shares, written once: `run_job(spec, args)`.

A job is its `JobSpec` (what it differs in) and the per-seed code the spec points to; the
argument checks, planning, chunks, resume, progress, records, summary, plots and writing
are here.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import numpy as np

from rbmtransfer import sweep as _sweep
from rbmtransfer.jobs import checkpoint
from rbmtransfer.jobs.progress import ChunkClock, heartbeat
from rbmtransfer.jobs.report import read_reference, write_results

__all__ = ["DEFAULT_SEEDS", "FIXED_BYTES", "JobArgs", "JobSpec", "Sweep", "check_args",
           "default_chunk", "run_chunks", "run_job", "run_sweep"]

# Seeds a job runs when `--seeds` is not given.
DEFAULT_SEEDS = 20
# Peak resident memory of a sweep call that does not grow with its seeds (imports, compiled
# programs, the setup: measured about 1.3 GB for every job), with a margin.
FIXED_BYTES = 2.0e9


def default_chunk(seed_bytes: float, n_seeds: int | None = None) -> int:
    """Seeds per call whose estimated peak, `FIXED_BYTES + chunk * seed_bytes`, stays within
    half of physical memory (`sweep.chunk_for_memory`), evened out over `n_seeds` when
    given (20 seeds at a limit of 18 run as 2 x 10).

    >>> default_chunk(0.40e9, 1)
    1
    """
    return _sweep.chunk_for_memory(seed_bytes, fixed_bytes=FIXED_BYTES, n_seeds=n_seeds)


class JobArgs(NamedTuple):
    """A job's options, checked (`check_args`).

    Attributes:
        seeds, chunk: `--seeds`, `--chunk` (None: the defaults).
        small, resume: `--small`, `--resume`.
        first_seed: `--first-seed` (0 for a job that does not offer it).
        save, load: `--save`, `--load` (None where not given or not supported).
        out_dir: `--out`, default `experiments/results/<job name>/`.
        show: progress bars and the text report (neither `--quiet` nor `--json`).
        reference: the `--compare` result, read before any work (None without it).
    """
    seeds: int | None
    chunk: int | None
    small: bool
    resume: bool
    first_seed: int
    save: str | None
    load: str | None
    out_dir: pathlib.Path
    show: bool
    reference: dict | None


class Sweep(NamedTuple):
    """One resumable seed sweep of a job (a job has one; the matrix one per pair).

    Attributes:
        name: its result file, `<out>/<name>.json` (and `<name>.partial.json` meanwhile).
        desc: its progress bar's description.
        config: what a resumed run must match (JSON-able; not the seeds or the chunk).
        run: `run(todo, *, chunk, bar, on_chunk) -> wall_s`: the seeds `todo` in chunks of
          `chunk`, `on_chunk(block, results, wall_s)` after each, `bar` advanced by each.
        like: the structure of its per-seed results (`checkpoint.results`).
        summarise: `summarise(raw) -> dict`, the report of `raw`: `result` (the per-seed
          results of every asked seed, leaves `[n, ...]`), `seeds`, `chunk`, `wall_s`
          (summed over resumed runs) and `n_before` (seeds from an earlier run).
        start: optional `start(plan)`, once the run is planned, before any seed runs.
    """
    name: str
    desc: str
    config: dict
    run: Callable
    like: Any
    summarise: Callable[[dict], dict]
    start: Callable | None = None


class JobSpec(NamedTuple):
    """What a `run` job differs in; `run_job` does the rest.

    Attributes:
        name: the job's result (`<out>/<name>.json`), default `--out` folder and
          experiment for `--compare`, e.g. "ip_cp", "robustness_ip", "matrix".
        command: its word in `rbmtransfer run <command>` (error messages).
        sweeps: `sweeps(job_args) -> [Sweep, ...]`, the job's own checks and setup, called
          once the shared checks have passed and before any seed runs.
        plot: `plot(res, out_dir) -> [paths]`.
        report: `report(res) -> str`, the text printed unless `--quiet` or `--json`.
        seed_bytes: peak memory per seed of a sweep call: the default chunk from the memory
          budget (`default_chunk`); None: `chunk`.
        chunk: the default chunk where there is no `seed_bytes`.
        max_chunk: the largest default chunk (None: no limit), so that a chunk, and with it
          the seed counter and the partial results, ends about once a minute once compiled.
        least_seeds: the fewest seeds a run may ask for.
        refuse: the options the job does not support (e.g. "save", "load").
        first_seed: whether the job offers `--first-seed`.
        gather: None (one sweep, whose summary is the result), or `gather(job_args,
          summaries, this_run_s) -> res` for a job of several sweeps, each summary then
          written to its own result file as it finishes.
        finish: optional `finish(res)` after the plots, before the result is written.
    """
    name: str
    command: str
    sweeps: Callable[[JobArgs], Sequence[Sweep]]
    plot: Callable[[dict, pathlib.Path], list]
    report: Callable[[dict], str]
    seed_bytes: float | None = None
    chunk: int | None = None
    max_chunk: int | None = None
    least_seeds: int = 1
    refuse: tuple = ()
    first_seed: bool = False
    gather: Callable | None = None
    finish: Callable | None = None


def check_args(spec: JobSpec, args: argparse.Namespace) -> JobArgs:
    """The options every job checks, in one place: `--seeds`, the refused options,
    `--first-seed`, then the `--compare` reference (read now: a bad file fails before any
    work). Raises ValueError naming the option."""
    if args.seeds is not None and args.seeds < spec.least_seeds:
        need = ("a positive integer" if spec.least_seeds == 1
                else f"at least {spec.least_seeds} for a paired interval")
        raise ValueError(f"--seeds must be {need}, got {args.seeds}")
    for opt in spec.refuse:
        if getattr(args, opt, None):
            raise ValueError(f"--{opt} is not supported by the {spec.command} job")
    first = getattr(args, "first_seed", None) if spec.first_seed else None
    first = 0 if first is None else first
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise ValueError(f"--first-seed must be an integer >= 0, got {first!r}")
    reference = read_reference(args, spec.name)
    return JobArgs(
        seeds=args.seeds, chunk=getattr(args, "chunk", None),
        small=bool(getattr(args, "small", False)), resume=bool(getattr(args, "resume", False)),
        first_seed=first, save=getattr(args, "save", None), load=getattr(args, "load", None),
        out_dir=pathlib.Path(args.out or os.path.join("experiments", "results", spec.name)),
        show=not (args.quiet or args.json), reference=reference)


def _resumes(a: JobArgs, sweep: Sweep, several: bool) -> bool:
    """Whether this sweep resumes: with `--resume`, always for a job of one sweep (so that
    nothing to resume is an error); in a job of several, where it has a file (a sweep the
    interrupted run never reached starts fresh)."""
    path = a.out_dir / f"{sweep.name}.json"
    return a.resume and (not several or path.exists() or checkpoint.partial_path(path).exists())


def check_files(a: JobArgs, sweeps: Sequence[Sweep]) -> None:
    """Before any work: `--out` is a folder (or not there yet), and every sweep's file can be
    resumed (its partial file or result holds this configuration's seeds) or started fresh
    (no interrupted run's partial file would be overwritten). Raises ValueError."""
    if a.out_dir.exists() and not a.out_dir.is_dir():
        raise ValueError(f"--out must be a folder for the results, got the file "
                         f"{str(a.out_dir)!r}")
    several = len(sweeps) > 1
    resumed = [_resumes(a, sweep, several) for sweep in sweeps]
    if a.resume and not any(resumed):
        raise ValueError(f"--resume: nothing to resume in {str(a.out_dir)!r} (no partial "
                         f"results or result of {', '.join(s.name for s in sweeps)})")
    for sweep, resume in zip(sweeps, resumed):
        path = a.out_dir / f"{sweep.name}.json"
        if resume:
            checkpoint.load(path, sweep.config, like=sweep.like)
        else:
            checkpoint.check_fresh(path)


def run_sweep(spec: JobSpec, sweep: Sweep, a: JobArgs, resume: bool | None = None
              ) -> tuple[checkpoint.Plan, dict]:
    """One sweep: planned (fresh, or resumed from its partial file), the seeds still to do
    run in chunks, each chunk recorded on disk, then summarised. Returns `(plan, summary)`."""
    default = (spec.chunk if spec.seed_bytes is None
               else lambda n: min(default_chunk(spec.seed_bytes, n), spec.max_chunk or n))
    plan = checkpoint.plan(a.out_dir / f"{sweep.name}.json", sweep.config, seeds=a.seeds,
                           default_seeds=DEFAULT_SEEDS, chunk=a.chunk, default_chunk=default,
                           resume=a.resume if resume is None else resume,
                           first_seed=a.first_seed)
    if sweep.start is not None:
        sweep.start(plan)
    todo = checkpoint.todo(plan)
    bar = checkpoint.progress_bar(sweep.desc, plan, enabled=a.show)
    wall = {}
    if len(todo):
        wall = sweep.run(todo, chunk=plan.chunk, bar=bar,
                         on_chunk=lambda block, res, w: checkpoint.record(plan, block, res, w))
    bar.close()
    raw = {"result": checkpoint.results(plan, sweep.like), "seeds": plan.seeds,
           "chunk": plan.chunk, "wall_s": checkpoint.add_wall(plan.wall_s, wall),
           "n_before": len(plan.seeds) - len(todo)}
    return plan, sweep.summarise(raw)


def run_job(spec: JobSpec, args: argparse.Namespace) -> dict:
    """Runs the job `spec` with the CLI's options `args`; returns its result (as written).

    The shared checks (`check_args`), the job's sweeps (`spec.sweeps`), each run and
    summarised (`run_sweep`), JAX's in-memory caches cleared between them; the result is
    the one summary, or `spec.gather`'s of all; then its plots, `spec.finish`, and the
    JSON written beside them with the per-seed records of a one-sweep job
    (`report.write_results`).
    """
    a = check_args(spec, args)
    sweeps = spec.sweeps(a)  # the job's own checks and setup: errors before any seed runs
    check_files(a, sweeps)
    t0 = time.perf_counter()
    plan, summaries = None, []
    for i, sweep in enumerate(sweeps):
        if i:
            # The finished sweeps' programs are let go (the persistent cache keeps them):
            # XLA:CPU maps about 7 memory regions per compiled program, and a job of many
            # sweeps (a cold `run matrix`) builds more programs than Linux's default limit
            # of 65530 maps (vm.max_map_count) holds, where LLVM aborts the process.
            jax.clear_caches()
        plan, summary = run_sweep(spec, sweep, a, _resumes(a, sweep, len(sweeps) > 1))
        if spec.gather is not None:  # each sweep's own result, as soon as it is done
            a.out_dir.mkdir(parents=True, exist_ok=True)
            checkpoint.write_final(plan, summary)
        summaries.append(summary)
    if spec.gather is None:
        (res,) = summaries
        path = plan.path
    else:
        res = spec.gather(a, summaries, time.perf_counter() - t0)
        plan, path = None, a.out_dir / f"{spec.name}.json"
    a.out_dir.mkdir(parents=True, exist_ok=True)
    res["plots"] = spec.plot(res, a.out_dir)
    if spec.finish is not None:
        spec.finish(res)
    return write_results(res, path, spec.report, args, plan=plan, reference=a.reference)


def run_chunks(fn: Callable, seeds, *, chunk: int, bar, on_chunk: Callable | None = None,
               label: str = "", log: bool = False,
               program_key: str | None = None) -> tuple[Any, ChunkClock]:
    """`sweep.run(fn, seeds, chunk=chunk, program_key=program_key)` (one compiled call per
    chunk; `program_key` names what `fn` closes over, for the saved programs of
    `rbmtransfer._exported`) with the chunk's results handed to `on_chunk(block, results,
    wall_s)`, `bar` advanced and the heartbeat naming the chunk; `log`: a line per chunk
    with its time (not with a disabled bar).

    Returns:
        `(results, clock)`: the per-seed results as NumPy (leaves `[n_seeds, ...]`) and the
        stopped `ChunkClock` (`wall`, `chunk_wall`).
    """
    clock = ChunkClock(len(seeds), chunk, "sweep", label)

    def finish_chunk(block, out):
        took = clock.lap()
        if on_chunk is not None:
            on_chunk(block, jax.tree.map(np.asarray, out), dict(clock.wall))
        bar.update(len(block))
        if log and not getattr(bar, "disable", False):  # --quiet and --json print nothing
            bar.write(f"{label}{len(block)} seeds in {took:.0f} s", file=sys.stderr)
        clock.restart()

    with heartbeat(bar, clock.stage):
        result = _sweep.run(fn, seeds, chunk=chunk, callback=finish_chunk,
                            program_key=program_key)
    clock.stop()
    return jax.tree.map(np.asarray, result), clock
