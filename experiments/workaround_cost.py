"""What the XLA:CPU crash workaround (YNN fusions off) costs: the same jobs with it and without.

    python experiments/workaround_cost.py [repeats] [out.json]
    python experiments/workaround_cost.py --summary [out.json]
    python experiments/workaround_cost.py --compare NEW.json [COMMITTED.json]

Runs `bench rbm`, `bench lspi` and `run ip-cp --seeds 4` as fresh processes, each once with
the workaround (the default) and once with `RBMTRANSFER_XLA_WORKAROUND=off`, taking turns
(the order alternates between repetitions, so a change of load falls on both alike). Records
every process's wall time and exit status (-11: SIGSEGV), the figures each bench reports, and
the environment. Default: 2 repetitions, `experiments/results/workaround_cost.json`.
`--summary` prints the comparison from that file: wall times, the benches' figures, and the
IP->CP control steps per seed next to those of the committed 20-seed run. `--compare`
compares a `run ip-cp` result JSON with the committed one (default
`experiments/results/ip_cp/ip_cp.json`) cell by cell: method x seed x sample count.
"""
import json
import os
import subprocess
import sys
import tempfile
import time

from rbmtransfer import environment_info

JOBS = {
    "bench rbm": ["bench", "rbm", "--json"],
    "bench lspi": ["bench", "lspi", "--json"],
    "run ip-cp --seeds 4": ["run", "ip-cp", "--seeds", "4", "--json", "--quiet"],
}
MODES = {"workaround": {}, "no workaround": {"RBMTRANSFER_XLA_WORKAROUND": "off"}}
DEFAULT_PATH = os.path.join("experiments", "results", "workaround_cost.json")
COMMITTED_IP_CP = os.path.join("experiments", "results", "ip_cp", "ip_cp.json")
BENCH_FIGURES = {
    "bench rbm": ("numpy_epoch_ms", "jax_epoch_ms", "jax_sweep32_per_seed_epoch_ms",
                  "ratio_single", "ratio_sweep32", "compile_s", "train_to_plateau_s"),
    "bench lspi": ("numpy_solve_ms", "jax_solve_ms", "jax_batch32_per_solve_ms",
                   "ratio_single", "ratio_batch32", "compile_single_s"),
}


def run_once(argv, extra_env, out):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(extra_env)
    t = time.perf_counter()
    # No compile cache: each process pays its own compile, as a first run does.
    proc = subprocess.run([sys.executable, "-m", "rbmtransfer", *argv, "--out", out,
                           "--no-compile-cache"], env=env,
                          capture_output=True, text=True)
    wall = round(time.perf_counter() - t, 1)
    try:
        result = json.loads(proc.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        result = None
    return {"wall_s": wall, "returncode": proc.returncode, "result": result,
            "stderr_tail": proc.stderr[-400:] if proc.returncode else ""}


def summary(path):
    with open(path) as f:
        res = json.load(f)
    for job, modes in res["runs"].items():
        print(job)
        for mode, recs in modes.items():
            walls = [r["wall_s"] for r in recs]
            codes = [r["returncode"] for r in recs]
            print(f"  {mode:14s} wall {walls} s, exit {codes}")
            for name in BENCH_FIGURES.get(job, ()):
                vals = [r["result"].get(name) if r["result"] else None for r in recs]
                print(f"    {name}: {[round(v, 3) if isinstance(v, float) else v for v in vals]}")
    with open(COMMITTED_IP_CP) as f:
        committed = json.load(f)["per_seed_values"]["control_steps"]
    for mode, recs in res["runs"]["run ip-cp --seeds 4"].items():
        for i, r in enumerate(recs):
            if r["result"]:
                print(f"ip-cp [{mode}] rep {i} against the committed run's first seeds:")
                compare_steps(r["result"]["per_seed_values"]["control_steps"], committed)


def compare_steps(new, old):
    """Prints how many control-step cells (method x seed x sample count) of `new` equal
    those of `old`'s first seeds, and the means of three rows."""
    import numpy as np

    gaps, equal = [], 0
    for m in new:
        if m in old:
            a, b = np.asarray(new[m], float), np.asarray(old[m], float)[:len(new[m])]
            ok = np.isfinite(a) & np.isfinite(b)
            gaps.extend(np.abs(a - b)[ok])
            equal += int(np.sum(a[ok] == b[ok]))
    gaps = np.asarray(gaps)
    print(f"{len(gaps)} cells: {equal} identical, {np.mean(gaps <= 5):.1%} within 5 steps, "
          f"{np.mean(gaps <= 150):.1%} within 150, largest gap {gaps.max():.0f}")
    for m in ("random", "hand_coded", "search"):
        means = np.mean(new[m], axis=0).round().tolist()
        ref = np.mean(np.asarray(old[m])[:len(new[m])], axis=0).round().tolist()
        print(f"  {m}: means {means} against {ref}")


def compare(new_path, committed_path=COMMITTED_IP_CP):
    """`compare_steps` of two `run ip-cp` result files."""
    steps = []
    for path in (new_path, committed_path):
        with open(path) as f:
            steps.append(json.load(f)["per_seed_values"]["control_steps"])
    compare_steps(*steps)


def main(argv):
    if len(argv) > 2 and argv[1] == "--compare":
        compare(*argv[2:4])
        return
    if len(argv) > 1 and argv[1] == "--summary":
        summary(argv[2] if len(argv) > 2 else DEFAULT_PATH)
        return
    repeats = int(argv[1]) if len(argv) > 1 else 2
    path = argv[2] if len(argv) > 2 else DEFAULT_PATH
    runs = {job: {mode: [] for mode in MODES} for job in JOBS}
    for rep in range(repeats):
        for job, job_argv in JOBS.items():
            order = list(MODES) if rep % 2 == 0 else list(MODES)[::-1]
            for mode in order:
                with tempfile.TemporaryDirectory() as out:
                    rec = run_once(job_argv, MODES[mode], out)
                runs[job][mode].append(rec)
                print(f"{job} [{mode}] rep {rep}: {rec['wall_s']} s, exit {rec['returncode']}",
                      file=sys.stderr, flush=True)
    res = {"repeats": repeats, "runs": runs, "environment": environment_info()}
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(path)


if __name__ == "__main__":
    main(sys.argv)
