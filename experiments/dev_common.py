"""What the development-seed scripts share: their seeds, one seed sweep with the IP->CP job's
setup, the printout and the per-seed JSON under `experiments/results/ip_cp/`."""
import json
import pathlib
import time

import jax
import numpy as np

from rbmtransfer import sweep
from rbmtransfer.jobs.preset import cached_setup, preset

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "ip_cp"


def sweep_seeds(argv, seed_fn, default_end: int):
    """Sweeps `seed_fn(setup)` (a function of the seed's key) over the seeds `argv[1]` to
    `argv[2]` (default 300 to `default_end`). Returns (seeds, outputs, wall seconds)."""
    first = int(argv[1]) if len(argv) > 1 else 300
    end = int(argv[2]) if len(argv) > 2 else default_end
    setup = cached_setup(preset("ip_cp"))
    seeds = np.arange(first, end)
    t = time.perf_counter()
    out = jax.block_until_ready(sweep.run(seed_fn(setup), seeds))
    return seeds, out, time.perf_counter() - t


def record(stem: str, seeds, sizes, wall: float, names, steps, converged, **extra) -> None:
    """Prints the means of `steps` [n_seeds, n_sets, n_sizes] per set of `names` and writes
    `<stem>.json` with the per-seed control steps, whether LSPI converged, and `extra`."""
    steps, converged = np.asarray(steps), np.asarray(converged)
    out = {"seeds": np.asarray(seeds).tolist(), "sizes": list(sizes), "wall_s": round(wall, 1),
           "control_steps": {n: np.round(steps[:, i], 1).tolist() for i, n in enumerate(names)},
           "converged": {n: converged[:, i].tolist() for i, n in enumerate(names)}, **extra}
    for i, n in enumerate(names):
        print(f"{n:24s} mean {np.round(steps[:, i].mean(0)).astype(int).tolist()}  "
              f"not converged {(~converged[:, i]).sum(0).tolist()}  "
              f"below 50 steps {(steps[:, i] < 50).sum(0).tolist()}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{stem}.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wall {wall:.0f} s; wrote {path}")


def run(argv, name: str, seed_fn, names, sizes, default_end: int) -> None:
    """`sweep_seeds` of a `seed_fn` whose seed function returns (control steps [n_sets,
    n_sizes], converged [n_sets, n_sizes]), then `record` as `<name>_<first seed>.json`."""
    seeds, (steps, converged), wall = sweep_seeds(argv, seed_fn, default_end)
    record(f"{name}_{seeds[0]}", seeds, sizes, wall, names, steps, converged)
