"""`rbmtransfer run ip-cp|mc-cp`, paper Figures 3 and 4: IP -> CP and MC -> CP transfer with
LSPI, and controls. The job's spec and its `--save` / `--load` of the fitted mappings."""
from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import io
from rbmtransfer.jobs.figures_plot import plot
from rbmtransfer.jobs.figures_summary import report_text, summarise
from rbmtransfer.jobs.figures_sweep import RESULT_LIKE, run, stage_fns
from rbmtransfer.jobs.job import FIXED_BYTES, JobArgs, JobSpec, Sweep, run_job
from rbmtransfer.jobs.offline import (
    Mappings,
    OfflineResult,
    control_steps,
    fit_mappings,
    offline_seed,
    solve_sets,
    source_policy,
    transfer_sets,
)
from rbmtransfer.jobs.online import online_seed
from rbmtransfer.jobs.preset import (
    METHODS,
    PAPER,
    FigurePreset,
    Setup,
    cached_setup,
    make_setup,
    preset,
)
from rbmtransfer.jobs.report import write_results

# Re-exported: the experiment's pieces stay reachable from the job module.
__all__ = [
    "FIXED_BYTES", "MAX_CHUNK", "METHODS", "PAPER", "RESULT_LIKE", "SEED_BYTES", "FigurePreset",
    "Mappings",
    "OfflineResult", "Setup", "cached_setup", "control_steps", "fit_mappings", "ip_cp_job",
    "job", "make_setup", "mc_cp_job", "offline_seed", "online_seed", "plot", "preset",
    "report_text", "run", "solve_sets", "source_policy", "stage_fns", "summarise",
    "transfer_sets", "write_results",
]

# Peak resident memory of one seed in a sweep call, at the paper's sizes, with a margin.
# Measured with `/usr/bin/time -v rbmtransfer run <job> --seeds N --quiet` (one call, one
# CPU device), 1 vs 4 seeds: IP->CP 1.57 -> 2.25 GB (0.23 GB per seed; the 2/8/20-
# seed runs gave about 0.25), MC->CP 1.58 -> 2.73 GB (0.38 GB per seed); about 1.3 GB does not
# grow with the seeds (`job.FIXED_BYTES`). The margin (x1.5, rounded up) leaves room for
# more methods per seed; re-measure when the per-seed work grows a lot.
SEED_BYTES = {"ip_cp": 0.40e9, "mc_cp": 0.60e9}
# The largest default chunk: after the compile, a chunk of 4 IP->CP seeds ends about once a
# minute on a 2-core CPU (a seed takes 13-25 s there, quiet to loaded). Measured under load
# on the AVX2 EPYC, 20 seeds cold: chunks of 5 took 586 s and one chunk of 20 took 616 s,
# both agreeing with the committed run. MC->CP was not measured: its chunk is the memory
# budget's.
MAX_CHUNK = {"ip_cp": 4, "mc_cp": None}


class _FiguresJob:
    """What only `run ip-cp|mc-cp` does beside the skeleton: `--save` and `--load` of the
    fitted mappings (read for the planned seeds, written after the run)."""

    def __init__(self, experiment: str):
        self.experiment = experiment
        self.maps = self.new_maps = self.maps_config = None

    def spec(self) -> JobSpec:
        return JobSpec(name=self.experiment, command=self.experiment.replace("_", "-"),
                       sweeps=self.sweeps, plot=plot, report=report_text,
                       seed_bytes=SEED_BYTES[self.experiment],
                       max_chunk=MAX_CHUNK[self.experiment], finish=self.finish)

    def sweeps(self, a: JobArgs) -> list[Sweep]:
        """The job's one sweep, once `--save` is checked."""
        self.a, self.p = a, preset(self.experiment, small=a.small)
        if a.save and os.path.exists(a.save):
            raise ValueError(f"--save {a.save!r} already exists; choose a new path")
        if a.save and a.resume:
            raise ValueError("--save cannot be combined with --resume: the mappings of the "
                             "seeds finished before the interruption are not kept; run "
                             "without --resume")
        # What a resumed run must match (not the seed count or the chunk).
        config = {"experiment": self.experiment, "small": a.small, "loaded": a.load,
                  "preset": {k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in self.p._asdict().items()}}
        return [Sweep(name=self.experiment, desc=self.p.experiment, config=config,
                      run=self.run_seeds, like=RESULT_LIKE, summarise=self.summary,
                      start=self.start)]

    def start(self, plan) -> None:
        """The mappings' file config for the planned seeds; `--load`'s mappings, checked."""
        p = self.p
        self.maps_config = {"experiment": self.experiment, "small": self.a.small,
                       "n_seeds": len(plan.seeds), "n_hidden": p.n_hidden,
                       "n_factors": p.n_factors}
        if self.a.load:
            self.maps = _load_mappings(self.a.load, p, self.maps_config)

    def run_seeds(self, todo, *, chunk: int, bar, on_chunk) -> dict:
        """`figures_sweep.run` of the seeds `todo` (with their `--load`ed mappings)."""
        maps = None if self.maps is None else jax.tree.map(lambda x: x[todo], self.maps)
        new = run(self.p, todo, maps=maps, chunk=chunk, bar=bar, on_chunk=on_chunk)
        self.new_maps = new["maps"]
        return new["wall_s"]

    def summary(self, raw: dict) -> dict:
        """`figures_summary.summarise` of the sweep, with its chunk and resumed seeds."""
        res = summarise(self.p, {**raw["result"], "seeds": raw["seeds"],
                                 "wall_s": raw["wall_s"]})
        res["machine"]["seed_chunk"] = raw["chunk"]
        res["seeds_from_an_earlier_run"] = raw["n_before"]
        return res

    def finish(self, res: dict) -> None:
        """Writes `--save`'s mappings; the result names them and `--load`'s."""
        if self.a.save:
            io.save(self.a.save, self.new_maps, kind="transfer_mappings",
                    config=self.maps_config)
            res["saved"] = str(self.a.save)
        res["loaded"] = self.a.load


def _load_mappings(path: str, p: FigurePreset, config: dict) -> Mappings:
    """The mappings saved with `--save` at `path`, checked against this run's `config`."""
    setup = cached_setup(p)  # built outside the trace: its arrays must stay concrete
    shapes = jax.eval_shape(lambda: jax.vmap(lambda k: fit_mappings(k, setup)[0])(
        jax.vmap(jax.random.key)(jnp.arange(config["n_seeds"], dtype=jnp.uint32))))
    template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
    try:
        maps, meta = io.load(path, kind="transfer_mappings", like=template)
    except ValueError as err:  # name the option: the file may hold another seed count
        raise ValueError(f"--load {path!r}: {err}") from None
    got = {k: meta["config"].get(k) for k in config}
    if got != config:
        raise ValueError(f"--load {path!r} was saved for {got}, not {config}")
    return maps


def job(experiment: str, args: argparse.Namespace) -> dict:
    """The `rbmtransfer run ip-cp|mc-cp` job (see `ip_cp_job`)."""
    return run_job(_FiguresJob(experiment).spec(), args)


def ip_cp_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run ip-cp`: Inverted Pendulum -> Cart-Pole (paper Figure 3) + controls.

    For every seed, the offline experiment (`rbmtransfer.jobs.offline`: mappings,
    transferred sets per method, LSPI on each, transition fidelity) and then online LSPI in
    the real target task from the first `online_init` FTrRBM-transferred samples versus
    from nothing (`rbmtransfer.jobs.online`): learning curves of control steps against real
    target samples used, the wall time per round, and Taylor & Stone's transfer metrics on
    them. Sizes in `rbmtransfer.jobs.preset`, the sweep in `figures_sweep`, the report in
    `figures_summary`, the plots in `figures_plot`.

    Options: `--seeds` (default 20), `--out` (default experiments/results/ip_cp/), `--json`,
    `--quiet`, `--small` (tiny sizes, a smoke run), `--save PATH.npz` (the fitted FTrRBM and
    TrRBM mappings of every seed), `--load PATH.npz` (reuse them; same --seeds and --small),
    `--chunk K` (seeds per compiled call; default `job.default_chunk`: within half of
    physical memory by `SEED_BYTES`, and at most `MAX_CHUNK`), `--resume` (continue from
    `<out>/ip_cp.partial.json`, written after every chunk, or add seeds to a finished
    `ip_cp.json`; seed count and chunk from the file unless given; not with `--save`),
    `--compare REFERENCE.json` (read first; the run ends with whether it agrees with that
    result as statistics, stored under `comparison`; `rbmtransfer.compare`).

    JSON layout: `samples` [n_sizes]; `lspi_iterations`, `control_steps`: method ->
    `{"mean": [n_sizes], "ci95": [n_sizes]}` (95% Student-t half-widths over seeds) or None
    where not applicable (see `not_applicable`); `converged_fraction`: method ->
    `{"mean": [n_sizes]}`; `transition_fidelity`: method -> `{"normalised_error": {"mean",
    "ci95"}, "rmse": {dim: mean}}`; `transfer_metrics` (Taylor & Stone, online LSPI from the
    FTrRBM batch vs from nothing); `online` (the curves); `mappings` (RBM reconstruction
    errors, epochs); `source_policy`; `paper` (the paper's numbers); `wall_s` (summed over
    chunks and resumed runs); `machine` (with `seed_chunk`); `environment`
    (`rbmtransfer.environment_info()` of the run that wrote the file; `earlier_environments`
    lists the resumed runs' where they differ); `config`, `chunk`, `partial` (false),
    `dtypes` and `per_seed` (seed -> the raw per-seed results, what `--resume` reads;
    `rbmtransfer.jobs.checkpoint`).
    """
    return job("ip_cp", args)


def mc_cp_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run mc-cp`: Mountain Car -> Cart-Pole (paper Figure 4) + controls.

    As `ip_cp_job` (default --out experiments/results/mc_cp/); the hand-coded control is
    reported as not applicable.
    """
    return job("mc_cp", args)
