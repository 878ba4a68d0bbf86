"""The `rbmtransfer` command (also `python -m rbmtransfer`).

Every job is a function `job(args: argparse.Namespace) -> dict` in the module that owns it
(`JOBS`: `rbmtransfer <group> <name>`; `COMMANDS`: one word, `rbmtransfer info`);
this file only parses arguments and prints the result. A job prints its own human-readable
report unless `args.quiet` or `args.json` is set; with `--json` the returned dict is printed
as one JSON object on stdout (and nothing else goes to stdout). Jobs raise `ValueError` for
bad input; the CLI turns that into a message on stderr and exit status 2. A result that
holds a `comparison` (`rbmtransfer compare`, `rbmtransfer run ... --compare REF.json`;
`rbmtransfer.compare`) that does not agree gives exit status 1.

`rbmtransfer bench rbm` measures a 32-seed sweep sharded over devices, so the program
(`entry`: the console script and `python -m rbmtransfer`) runs that job with every CPU core
exposed as its own XLA host device (`use_all_cpu_cores`; XLA:CPU runs one sweep's batched
small matrix products on about one core: measured 1.7-2x faster per seed with 2 devices on the
2-core machine). The other jobs keep JAX's single CPU device: a full `run ip-cp` on 2 devices
is faster (measured 2.8 instead of 3.7 minutes), but its float results differ from the
1-device run in the last bits, which RL amplifies (see `rbmtransfer.sweep`), so the recorded
results would depend on the core count. A user's own `--xla_force_host_platform_device_count`
in `XLA_FLAGS` is always left as it is.

Every job keeps its compiled programs in JAX's persistent compilation cache
(`rbmtransfer._runtime.enable_compilation_cache`), so that running it again skips most of
its compile time, and the jobs' traced programs (`rbmtransfer._exported`), so that it skips
their tracing too; `--no-compile-cache` turns both off, `RBMTRANSFER_COMPILATION_CACHE=off`
and `RBMTRANSFER_EXPORT_CACHE=off` each one.
It also lowers JAX's threefry hash unrolled (`rbmtransfer.use_unrolled_threefry`: the same
random bits, about a fifth less compile time).
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from typing import Any, Sequence

import jax

from rbmtransfer import _exported, _runtime
from rbmtransfer._prng import use_unrolled_threefry
from rbmtransfer._version import __version__

# (group, name) -> "module:function". Imported lazily so `--help` stays fast.
JOBS: dict[tuple[str, str], str] = {
    ("bench", "tasks"): "rbmtransfer.bench.tasks:job",
    ("bench", "rbm"): "rbmtransfer.bench.rbm:job",
    ("bench", "lspi"): "rbmtransfer.bench.lspi:job",
    ("bench", "sweep"): "rbmtransfer.bench.sweep:job",
    ("validate", "lspi"): "rbmtransfer.jobs.validate:lspi_job",
    ("validate", "sarsa"): "rbmtransfer.jobs.validate:sarsa_job",
    ("validate", "mc3d"): "rbmtransfer.jobs.validate_mc3d:mc3d_job",
    ("validate", "mc"): "rbmtransfer.jobs.validate_mc:mc_job",
    ("validate", "acrobot"): "rbmtransfer.jobs.validate_acrobot:acrobot_job",
    ("run", "ip-cp"): "rbmtransfer.jobs:ip_cp_job",
    ("run", "mc-cp"): "rbmtransfer.jobs:mc_cp_job",
    ("run", "robustness"): "rbmtransfer.jobs:robustness_job",
    ("run", "matrix"): "rbmtransfer.jobs:matrix_job",
    ("run", "select"): "rbmtransfer.jobs.select:select_job",
}

# One-word commands: name -> "module:function".
COMMANDS: dict[str, str] = {
    "info": "rbmtransfer.environment:info_job",
    "compare": "rbmtransfer.compare:compare_job",
}

# One help line per job (`rbmtransfer <group> --help` lists them).
_JOB_HELP = {
    ("bench", "tasks"): "random-action Cart-Pole throughput against gymnasium and gymnax",
    ("bench", "rbm"): "the Parallel CD epoch and a training run against plain NumPy",
    ("bench", "lspi"): "the jitted LSPI against a plain NumPy LSPI of the same math",
    ("bench", "sweep"): "peak memory and wall time of a chunked IP->CP seed sweep",
    ("validate", "lspi"): "LSPI on Lagoudakis & Parr's pendulum against their published study",
    ("validate", "sarsa"): "the two SARSA source policies (pendulum, Mountain Car)",
    ("validate", "mc3d"): "LSPI on Mountain Car 3D: steps to the goal against random samples",
    ("validate", "mc"): "LSPI on Mountain Car: steps to the goal against random samples",
    ("validate", "acrobot"): "LSPI on gymnax's Acrobot: steps to the goal against random samples",
    ("run", "ip-cp"): "paper Figures 3-4: pendulum -> Cart-Pole, every mapping and control",
    ("run", "mc-cp"): "paper Figures 3-4: Mountain Car -> Cart-Pole",
    ("run", "robustness"): "paper Figures 5-6: FTrRBM against the sparse-coded mapping",
    ("run", "matrix"): "the guarded search on every built-in pair of tasks",
    ("run", "select"): "which source to transfer from, per matrix target, judged in hindsight",
}

# Jobs run with one XLA host device per CPU core (see the module docstring).
ALL_CORES_JOBS = {("bench", "rbm")}

_HELP = {
    "bench": "benchmarks against peers measured in the same run",
    "validate": "external checks of the RL solvers against published results",
    "run": "the paper's experiments (Figures 3-6) and the transfer matrix",
    "info": "versions, CPU and XLA settings of this process (for a bug report)",
    "compare": "whether a result JSON agrees with a reference one as statistics "
               "(exit 0 agrees, 1 does not)",
}


def _chunk_size(text: str) -> int:
    """argparse type of --chunk: a positive integer (argparse names the option on error)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def _option_adders() -> dict[str, Any]:
    """Every job option: name -> `add(parser)`."""
    def flag(name, **kw):
        return lambda p: p.add_argument(f"--{name.replace('_', '-')}", **kw)

    return {
        "out": flag("out", default=None, help="directory for JSON and PNG results"),
        "seeds": flag("seeds", type=int, default=None,
                      help="number of seeds (repetitions); default per job"),
        "save": flag("save", default=None, help="save the learnt mapping(s) to this path"),
        "load": flag("load", default=None, help="reuse a mapping saved with --save"),
        "source": flag("source", choices=("ip", "mc"), default="ip",
                       help="source task of the robustness study"),
        "pairs": flag("pairs", default=None, metavar="A,B",
                      help="pairs of the transfer matrix (default all; the job lists them)"),
        "first_seed": flag("first_seed", type=int, default=None, metavar="N",
                           help="run seeds N..N+seeds-1 (default 0)"),
        "small": flag("small", action="store_true",
                      help="tiny sizes (smoke run); not the paper's experiment"),
        "chunk": flag("chunk", type=_chunk_size, default=None, metavar="K",
                      help="seeds per compiled call (bounds memory; progress and partial "
                           "results are saved per chunk); default from the job's per-seed "
                           "memory estimate and half of physical memory"),
        "resume": flag("resume", action="store_true",
                       help="continue an interrupted run from its partial results "
                            "(<out>/<name>.partial.json), or add seeds to a finished one"),
        "matrix": flag("matrix", default=None, metavar="DIR",
                       help="the transfer matrix's results (run matrix --out) that judge "
                            "the choices in hindsight (default experiments/results/matrix/)"),
        "compare": flag("compare", default=None, metavar="REFERENCE.json",
                        help="read this result first, then end with whether the run agrees "
                             "with it as statistics (exit 1 when not; rbmtransfer.compare)"),
    }


# The options of each job beyond --json, --quiet and --no-compile-cache: a job shows and
# accepts only its own (argparse then names any other as unrecognised).
_RUN = ("seeds", "out", "chunk", "resume", "compare", "small")
JOB_OPTIONS: dict[tuple[str, str], tuple[str, ...]] = {
    ("bench", "tasks"): ("out",),
    ("bench", "rbm"): ("out",),
    ("bench", "lspi"): ("out",),
    ("bench", "sweep"): ("out",),
    ("validate", "lspi"): ("seeds", "out"),
    ("validate", "sarsa"): ("seeds", "out"),
    ("validate", "mc3d"): ("seeds", "out"),
    ("validate", "mc"): ("seeds", "out"),
    ("validate", "acrobot"): ("seeds", "out"),
    ("run", "ip-cp"): _RUN + ("save", "load"),
    ("run", "mc-cp"): _RUN + ("save", "load"),
    ("run", "robustness"): _RUN + ("source",),
    ("run", "matrix"): _RUN + ("pairs", "first_seed"),
    # Its result is judged by the matrix's, not compared with a reference (`compare`).
    ("run", "select"): tuple(o for o in _RUN if o != "compare") + ("pairs", "first_seed",
                                                                    "matrix"),
}


def _add_options(p: argparse.ArgumentParser, job: tuple[str, str]) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bars or report")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not keep compiled or traced programs for the next run (JAX's "
                        "persistent compilation cache, default folder "
                        "$XDG_CACHE_HOME/rbmtransfer/jax; the saved traced programs, "
                        "$XDG_CACHE_HOME/rbmtransfer/export)")
    adders = _option_adders()
    for name in JOB_OPTIONS[job]:
        adders[name](p)


def _add_compare(p: argparse.ArgumentParser) -> None:
    p.add_argument("new", metavar="NEW.json", help="the result to check (a re-run)")
    p.add_argument("reference", metavar="REFERENCE.json", help="the result to check against")
    p.add_argument("--level", type=float, default=0.05,
                   help="family-wise level of the paired tests over all cells (default 0.05)")


# Arguments of the one-word commands beyond --json.
_COMMAND_ARGS = {"compare": _add_compare}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rbmtransfer",
        description="Automatically mapped transfer between RL tasks via three-way RBMs.")
    parser.add_argument("--version", action="version", version=f"rbmtransfer {__version__}")
    groups = parser.add_subparsers(dest="group", required=True)
    sub: dict[str, Any] = {}
    for (group, name) in JOBS:
        if group not in sub:
            g = groups.add_parser(group, help=_HELP[group])
            sub[group] = g.add_subparsers(dest="name", required=True)
        p = sub[group].add_parser(name, help=_JOB_HELP[(group, name)],
                                  description=_JOB_HELP[(group, name)])
        _add_options(p, (group, name))
    for command in COMMANDS:
        p = groups.add_parser(command, help=_HELP[command])
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        if command in _COMMAND_ARGS:
            _COMMAND_ARGS[command](p)
    return parser


def _resolve(group: str, name: str | None):
    module, func = (COMMANDS[group] if name is None else JOBS[(group, name)]).split(":")
    return getattr(importlib.import_module(module), func)


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if not argv:  # bare: what there is to run, not argparse's "arguments are required"
        parser.print_help(sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # argparse's one-line error (status 2), --help or --version
        return int(stop.code or 0)
    seeds = getattr(args, "seeds", None)
    if seeds is not None and seeds < 1:
        print(f"rbmtransfer: error: --seeds must be a positive integer, got {seeds}",
              file=sys.stderr)
        return 2
    out = getattr(args, "out", None)
    if out is not None and os.path.exists(out) and not os.path.isdir(out):
        print(f"rbmtransfer: error: --out must be a folder for the results, got the file "
              f"{out!r}", file=sys.stderr)
        return 2
    if not getattr(args, "no_compile_cache", False):
        _runtime.enable_compilation_cache()
        _exported.enable_export_cache()
    use_unrolled_threefry()
    try:
        result = _resolve(args.group, getattr(args, "name", None))(args)
    except ValueError as err:
        print(f"rbmtransfer: error: {err}", file=sys.stderr)
        return 2
    if args.json:
        json.dump(result, sys.stdout, indent=None, default=float)
        sys.stdout.write("\n")
    comparison = result if args.group == "compare" else (
        result.get("comparison") if isinstance(result, dict) else None)
    if isinstance(comparison, dict) and comparison.get("agrees") is False:
        return 1
    return 0


_DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def use_all_cpu_cores() -> bool:
    """Asks JAX for one host (CPU) device per available core; True if it did.

    Only possible before JAX starts its CPU backend (it reads `jax_num_cpu_devices` then):
    does nothing if the backend is already up, if `XLA_FLAGS` sets the device count or
    `jax_num_cpu_devices` is already set, or on a single-core host. Other platforms (GPU)
    are unaffected.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if (_DEVICE_COUNT_FLAG in flags or jax.config.jax_num_cpu_devices >= 0
            or (cores or 1) < 2):
        return False
    try:
        jax.config.update("jax_num_cpu_devices", cores)
    except RuntimeError:  # JAX refuses once the backend is up: too late for this process
        return False
    return True


def entry() -> None:
    """The program: `main()` on `sys.argv` (after `use_all_cpu_cores()` for the jobs in
    `ALL_CORES_JOBS`), exiting with its status."""
    argv = sys.argv[1:]
    if tuple(argv[:2]) in ALL_CORES_JOBS:
        use_all_cpu_cores()
    sys.exit(main(argv))


if __name__ == "__main__":
    entry()
