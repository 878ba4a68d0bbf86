"""What a user waits for: `run ip-cp` as fresh processes on a cold compile cache, timed.

    python experiments/compile_time.py first-run [repeats] [out.json]
    python experiments/compile_time.py chunks [repeats] [out.json]

`first-run`: `run ip-cp --seeds 1` twice in a row on a fresh compile-cache folder (the first
run compiles, the second loads the cache), with JAX's threefry hash lowered unrolled (the
command's default, `rbmtransfer.use_unrolled_threefry`) and rolled
(`RBMTRANSFER_ROLLED_THREEFRY=1`, JAX's own CPU lowering), taking turns (the order alternates
between repetitions). The random bits are the same in both modes, so each pair's control
steps must be identical; the file says whether they are.

`chunks`: `run ip-cp` on its default 20 seeds, cold, in one chunk (`--chunk 20`) and in its
default chunks of 4 (`rbmtransfer.jobs.figures.MAX_CHUNK`), taking turns; the seconds from
the start at which each chunk's partial results reached the disk (when the seed counter
moves), and whether the result agrees with the committed one (`--compare`).

Records every process's wall time, its CPU seconds (user + system, from the kernel's
accounting of the child), the load average before it, and the environment. Default: 3
repetitions (first-run) or 1 (chunks), `experiments/results/compile_time.json` or
`experiments/results/chunk_time.json`.
"""
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

from rbmtransfer import environment_info

COMMITTED_IP_CP = os.path.join("experiments", "results", "ip_cp", "ip_cp.json")
MODES = {
    "first-run": {"unrolled": ([], {}),
                  "rolled": ([], {"RBMTRANSFER_ROLLED_THREEFRY": "1"})},
    "chunks": {"one chunk of 20": (["--chunk", "20"], {}), "chunks of 4 (the default)": ([], {})},
}
ARGV = {"first-run": ["run", "ip-cp", "--seeds", "1", "--json", "--quiet"],
        "chunks": ["run", "ip-cp", "--json", "--quiet", "--compare", COMMITTED_IP_CP]}
DEFAULT_PATH = {"first-run": os.path.join("experiments", "results", "compile_time.json"),
                "chunks": os.path.join("experiments", "results", "chunk_time.json")}


def _watch(folder: pathlib.Path, start: float, stop: threading.Event, seen: list) -> None:
    """Appends the seconds since `start` at which a partial-results file in `folder` changed."""
    last = None
    while not stop.wait(0.5):
        for path in folder.glob("*.partial.json"):
            stamp = path.stat().st_mtime_ns
            if stamp != last:
                last = stamp
                seen.append(round(time.time() - start, 1))


def run_once(argv: list, extra_env: dict, cache: str, out: str, keep_steps: bool) -> dict:
    """One fresh `python -m rbmtransfer` process on the compile-cache folder `cache`."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(extra_env, RBMTRANSFER_COMPILATION_CACHE=cache)
    load = os.getloadavg()[0]
    before = os.times()
    stop, partials = threading.Event(), []
    t = time.time()
    watcher = threading.Thread(target=_watch, args=(pathlib.Path(out), t, stop, partials))
    watcher.start()
    proc = subprocess.run([sys.executable, "-m", "rbmtransfer", *argv, "--out", out], env=env,
                          capture_output=True, text=True)
    wall = round(time.time() - t, 1)
    stop.set()
    watcher.join()
    after = os.times()
    cpu = (after.children_user - before.children_user) + (
        after.children_system - before.children_system)
    try:
        result = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        result = None
    rec = {"wall_s": wall, "cpu_s": round(cpu, 1), "load_before": round(load, 2),
           "returncode": proc.returncode, "partial_written_at_s": partials,
           "stderr_tail": proc.stderr[-400:] if proc.returncode else ""}
    if result is not None:
        if keep_steps:
            rec["control_steps"] = result["per_seed_values"]["control_steps"]
        rec["job_wall_s"] = result.get("wall_s")
        if "comparison" in result:
            rec["agrees"] = result["comparison"].get("agrees")
    return rec


def one_repetition(job: str, rep: int) -> dict:
    order = list(MODES[job]) if rep % 2 == 0 else list(MODES[job])[::-1]
    recs = {}
    for mode in order:
        extra_argv, extra_env = MODES[job][mode]
        with tempfile.TemporaryDirectory() as cache:
            runs = ("first", "second") if job == "first-run" else ("first",)
            recs[mode] = {}
            for name in runs:
                with tempfile.TemporaryDirectory() as out:
                    rec = run_once(ARGV[job] + extra_argv, extra_env, cache, out,
                                   keep_steps=job == "first-run")
                recs[mode][name] = rec
                print(f"{job} [{mode}] rep {rep} {name}: {rec['wall_s']} s wall, "
                      f"{rec['cpu_s']} s CPU, exit {rec['returncode']}", file=sys.stderr,
                      flush=True)
    if job == "first-run":
        steps = [recs[m]["first"].get("control_steps") for m in MODES[job]]
        recs["same_control_steps"] = steps[0] is not None and steps[0] == steps[1]
    return recs


def main(argv):
    job = argv[1] if len(argv) > 1 else "first-run"
    if job not in MODES:
        sys.exit(f"the job must be one of {sorted(MODES)}, got {job!r}")
    repeats = int(argv[2]) if len(argv) > 2 else (3 if job == "first-run" else 1)
    path = argv[3] if len(argv) > 3 else DEFAULT_PATH[job]
    reps = [one_repetition(job, rep) for rep in range(repeats)]
    res = {"job": job, "argv": ARGV[job], "modes": {m: a for m, (a, _) in MODES[job].items()},
           "repeats": repeats, "runs": reps, "environment": environment_info()}
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(path)


if __name__ == "__main__":
    main(sys.argv)
