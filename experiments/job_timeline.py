"""Where a job's first (or second) run goes: JAX's tracing, lowering and XLA compiles, in order.

    python experiments/job_timeline.py [--cache DIR] [--min-s S] -- run ip-cp --seeds 1

Runs the `rbmtransfer` command after `--` in this process (with `--quiet` and a temporary
`--out` added), listening to JAX's monitoring events. Prints every trace, lowering and
compile longer than `--min-s` seconds (default 0.5) with the wall clock at its end, the sums
of each kind, the job's own wall time and the CPU time the process used (user + system: on
2 cores, a job that kept both busy would use twice its wall time). The compilation cache is
a fresh temporary folder, removed at the end (a first run), unless `--cache DIR` names one
(run twice with the same folder to time a second run).
"""
import argparse
import collections
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time

EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}


def main(argv) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", help="compilation cache folder (default: a fresh one)")
    ap.add_argument("--min-s", type=float, default=0.5, help="shortest event printed")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- then the rbmtransfer command")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command or command[0] != "run":
        ap.error("give a job after --, for example: -- run ip-cp --seeds 1")
    own = args.cache is None
    cache = tempfile.mkdtemp(prefix="rbmtransfer-timeline-") if own else args.cache
    out = tempfile.mkdtemp(prefix="rbmtransfer-timeline-out-")
    os.environ["RBMTRANSFER_COMPILATION_CACHE"] = cache
    try:
        _timeline(command, out, args.min_s)
    finally:
        shutil.rmtree(out, ignore_errors=True)
        if own:
            shutil.rmtree(cache, ignore_errors=True)


def _timeline(command, out: str, min_s: float) -> None:
    import jax

    from rbmtransfer import cli

    t0 = time.perf_counter()
    events = []

    def listen(event, duration, *a, **k):
        if event in EVENTS:
            events.append((time.perf_counter() - t0, EVENTS[event], duration))

    jax.monitoring.register_event_duration_secs_listener(listen)
    cpu0 = time.process_time()
    cli.main([*command, "--quiet", "--out", out])
    wall = time.perf_counter() - t0
    used = time.process_time() - cpu0
    for end, kind, d in events:
        if d >= min_s:
            print(f"ends at {end:7.1f} s  {kind:8s} {d:6.2f} s")
    sums = collections.Counter()
    for _, kind, d in events:
        sums[kind] += d
    job = sorted(pathlib.Path(out).rglob("*.json"))
    job_wall = json.loads(job[0].read_text()).get("wall_s", {}).get("total") if job else None
    print("sums: " + ", ".join(f"{k} {sums[k]:.1f} s" for k in ("trace", "lower", "compile")))
    print(f"process wall {wall:.1f} s, CPU {used:.1f} s; the job's own clock {job_wall} s")


if __name__ == "__main__":
    main(sys.argv[1:])
