"""What the XLA:CPU crash workaround (YNN fusions off) costs: the same jobs with it and without.

    python experiments/workaround_cost.py [repeats] [out.json]

Runs `bench rbm`, `bench lspi` and `run ip-cp --seeds 4` as fresh processes, each once with
the workaround (the default) and once with `RBMTRANSFER_XLA_WORKAROUND=off`, taking turns
(the order alternates between repetitions, so a change of load falls on both alike). Records
every process's wall time and exit status (-11: SIGSEGV), the figures each bench reports, and
the environment. Default: 2 repetitions, `experiments/results/workaround_cost.json`.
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


def main(argv):
    repeats = int(argv[1]) if len(argv) > 1 else 2
    path = argv[2] if len(argv) > 2 else os.path.join("experiments", "results",
                                                      "workaround_cost.json")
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
