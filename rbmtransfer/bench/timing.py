"""The benchmarks' shared helpers: the interleaved timer, the load average and the JSON output."""
import json
import math
import os
import sys
import time
from typing import Callable

from rbmtransfer.environment import environment_info


def write_json(args, name: str, result: dict) -> dict:
    """Adds `environment` to `result` (`environment_info()`), writes it to
    `<args.out>/bench_<name>.json` when `--out` is given, and returns it."""
    result["environment"] = environment_info()
    out = getattr(args, "out", None)
    if out:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, f"bench_{name}.json"), "w") as f:
            json.dump(result, f, indent=2)
    return result


def job_output(args) -> tuple[bool, Callable[[str], None]]:
    """`(quiet, log)` of a bench job: no report with `--json` or `--quiet`; progress messages
    on stderr unless `--quiet`."""
    quiet = bool(getattr(args, "quiet", False) or getattr(args, "json", False))
    log = (lambda msg: None) if getattr(args, "quiet", False) else (
        lambda msg: print(msg, file=sys.stderr))
    return quiet, log


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (runnable processes; 2 = both cores busy)."""
    return [round(v, 2) for v in os.getloadavg()]


def time_interleaved(runners: dict[str, Callable[[], object]], repeats: int, *,
                     min_seconds: float = 1.0, log=lambda msg: None) -> dict:
    """Times warmed-up runners, interleaved; returns seconds per call for every repetition.

    Each runner is called once to size it: a repetition then makes `calls[name] =
    ceil(min_seconds / first_call_seconds)` calls (at least 1), and the repetition's wall and
    process-CPU seconds are divided by that count.

    Args:
        runners: name -> a function running one call (already compiled: call it once before).
        repeats: repetitions per runner.
        min_seconds: least wall time of one repetition.
        log: progress messages.

    Returns:
        dict with `seconds` and `cpu_seconds` (name -> [repeats] per-call seconds), `calls`
        (name -> calls per repetition), `min_seconds`.
    """
    calls = {}
    for name, run in runners.items():
        t = time.perf_counter()
        run()
        calls[name] = max(1, math.ceil(min_seconds / max(time.perf_counter() - t, 1e-9)))
    names = list(runners)
    wall = {name: [] for name in names}
    cpu = {name: [] for name in names}
    for rep in range(repeats):
        order = names[rep % len(names):] + names[:rep % len(names)]
        for name in order:
            t, c = time.perf_counter(), time.process_time()
            for _ in range(calls[name]):
                runners[name]()
            wall[name].append((time.perf_counter() - t) / calls[name])
            cpu[name].append((time.process_time() - c) / calls[name])
        log(f"repetition {rep + 1}/{repeats}")
    return {"seconds": wall, "cpu_seconds": cpu, "calls": calls, "min_seconds": min_seconds}
