"""What the development-seed scripts share: their seeds, one seed sweep, the printout and the
per-seed JSON (`experiments/results/ip_cp/<name>_<first seed>.json`)."""
import json
import pathlib
import time

import jax
import numpy as np

from rbmtransfer import sweep
from rbmtransfer.experiments.preset import cached_setup, preset

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "ip_cp"


def run(argv, name: str, seed_fn, names, sizes, default_end: int) -> None:
    """Sweeps `seed_fn(setup)` (key -> (control steps [n_sets, n_sizes], converged [n_sets,
    n_sizes])) over the seeds `argv[1]` to `argv[2]` (default 300 to `default_end`) with
    the IP->CP job's setup, prints the means and writes the JSON."""
    first = int(argv[1]) if len(argv) > 1 else 300
    end = int(argv[2]) if len(argv) > 2 else default_end
    setup = cached_setup(preset("ip_cp"))
    seeds = np.arange(first, end)
    t = time.perf_counter()
    steps, conv = jax.block_until_ready(sweep.run(seed_fn(setup), seeds))
    wall = time.perf_counter() - t
    steps, conv = np.asarray(steps), np.asarray(conv)
    out = {"seeds": seeds.tolist(), "sizes": list(sizes), "wall_s": round(wall, 1),
           "control_steps": {n: np.round(steps[:, i], 1).tolist() for i, n in enumerate(names)},
           "converged": {n: conv[:, i].tolist() for i, n in enumerate(names)}}
    for i, n in enumerate(names):
        print(f"{n:24s} mean {np.round(steps[:, i].mean(0)).astype(int).tolist()}  "
              f"not converged {(~conv[:, i]).sum(0).tolist()}  "
              f"below 50 steps {(steps[:, i] < 50).sum(0).tolist()}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}_{first}.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wall {wall:.0f} s; wrote {path}")
