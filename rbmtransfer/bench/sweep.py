"""`rbmtransfer bench sweep`: peak memory and wall time of a chunked IP->CP seed sweep.

Runs a reduced IP->CP experiment (`PRESET`: the `--small` sizes of
`rbmtransfer.jobs.figures` with 1000/2000 transferred samples and 1000 random source
and target triplets, so that a seed's memory is visible; the whole per-seed pipeline:
mappings, SARSA, transfer, LSPI, evaluation, online LSPI) for `COUNTS` seeds in chunks of
`CHUNK`, each count in a fresh Python process, so its peak resident set size
(`resource.getrusage(RUSAGE_SELF).ru_maxrss`, read by the child at the end) belongs to that
count alone; the chunked sweep is compared with all seeds in one call (`chunk` = the seed
count). Wall time is the child's `figures.run` (compile included, interpreter start-up and
imports excluded), and the compile-free per-seed time is the wall time beyond the first
chunk divided by the seeds beyond it.

Goals (issue "Seed sweeps in bounded memory"): peak RSS flat beyond the chunk size (128 seeds
within 10% of 32) and wall time linear in the seeds. The CPU may be shared: the JSON keeps
`os.getloadavg()` before and after.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

from rbmtransfer.bench.timing import job_output, write_json

COUNTS = (8, 32, 128)
CHUNK = 8
GOALS = {"rss_128_over_32_max": 1.10}

# Keyword overrides of figures.preset("ip_cp", small=True).
PRESET = dict(sizes=(1000, 2000), n_source_random=1000, n_target_random=1000,
              online_init=1000)

_CHILD = textwrap.dedent("""
    import json, resource, sys, time
    from rbmtransfer.jobs import figures
    n, chunk, preset = int(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3])
    p = figures.preset("ip_cp", small=True)._replace(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in preset.items()})
    t = time.perf_counter()
    raw = figures.run(p, n, chunk=chunk, progress=False)
    wall = time.perf_counter() - t
    print(json.dumps({"wall_s": wall, "chunk_wall_s": raw["chunk_wall_s"],
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "mean_control_steps": float(raw["offline"].control_steps.mean())}))
""")


def _child(n: int, chunk: int, timeout: float = 1800) -> dict:
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(n), str(chunk), json.dumps(PRESET)],
                          capture_output=True, text=True, env=env, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"bench sweep child ({n} seeds, chunk {chunk}) failed:\n"
                           f"{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure(counts=COUNTS, chunk: int = CHUNK, log=print) -> dict:
    """Runs every seed count chunked and unchunked, each in a fresh process; returns the table.

    Returns:
        dict with `rows` (one per count and mode: `seeds`, `chunk`, `peak_rss_mb`, `wall_s`,
        `per_seed_s_after_first_chunk`), the goal checks, the preset and the machine load.
    """
    rows = []
    load_before = os.getloadavg()
    for n in counts:
        for mode, c in (("chunked", min(chunk, n)), ("one call", n)):
            if mode == "one call" and c == min(chunk, n):
                continue  # the same run as the chunked one
            log(f"bench sweep: {n} seeds, chunk {c} ...")
            r = _child(n, c)
            first = r["chunk_wall_s"][0]
            rest = n - c
            rows.append({"seeds": n, "chunk": c, "mode": mode,
                         "peak_rss_mb": round(r["peak_rss_mb"], 1),
                         "wall_s": round(r["wall_s"], 2),
                         "first_chunk_incl_compile_s": round(first, 2),
                         "per_seed_s_after_first_chunk": (round((r["wall_s"] - first) / rest, 3)
                                                          if rest else None),
                         "load_avg_1min_after": round(os.getloadavg()[0], 2)})
            log(f"  peak RSS {rows[-1]['peak_rss_mb']:.0f} MB, wall {rows[-1]['wall_s']:.1f} s")
    chunked = {r["seeds"]: r for r in rows if r["mode"] == "chunked"}
    res = {"preset": {"base": "figures.preset('ip_cp', small=True)",
                      **{k: list(v) if isinstance(v, tuple) else v for k, v in PRESET.items()}},
           "chunk": chunk, "rows": rows, "goals": GOALS}
    if 32 in chunked and 128 in chunked:
        ratio = chunked[128]["peak_rss_mb"] / chunked[32]["peak_rss_mb"]
        res["rss_128_over_32"] = round(ratio, 3)
        res["rss_goal_met"] = ratio <= GOALS["rss_128_over_32_max"]
        per = [chunked[n]["per_seed_s_after_first_chunk"] for n in (32, 128)]
        res["per_seed_s_32_vs_128"] = per
    res["machine"] = {"cpu_count": os.cpu_count(),
                      "load_average_1_5_15min_before": [round(v, 2) for v in load_before],
                      "load_average_1_5_15min_after": [round(v, 2) for v in os.getloadavg()],
                      "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return res


def job(args) -> dict:
    """The CLI job: measures, prints the table (unless --json/--quiet), writes --out."""
    quiet, log = job_output(args)
    r = measure(log=log)
    if not quiet:
        print(f"reduced IP->CP sweep, chunk {r['chunk']} (each count a fresh process):")
        print(f"  {'seeds':>5} {'chunk':>5} {'peak RSS MB':>12} {'wall s':>8} {'s/seed*':>8}")
        for row in r["rows"]:
            per = row["per_seed_s_after_first_chunk"]
            print(f"  {row['seeds']:5d} {row['chunk']:5d} {row['peak_rss_mb']:12.0f} "
                  f"{row['wall_s']:8.1f} {'-' if per is None else f'{per:.3f}':>8}")
        print("  * wall time per seed beyond the first chunk (compile excluded)")
        if "rss_128_over_32" in r:
            print(f"  peak RSS 128 / 32 seeds (chunked): {r['rss_128_over_32']:.3f} "
                  f"(goal <= {GOALS['rss_128_over_32_max']})")
    return write_json(args, "sweep", r)
