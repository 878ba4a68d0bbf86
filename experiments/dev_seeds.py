"""Settings of `search_mapping` compared on development seeds (never the reported ones).

    python experiments/dev_seeds.py [first_seed] [end_seed] [variant,variant,...]

A variant is `default` or `+`-joined `name=int` overrides of `SearchSettings`, e.g.
`sweeps=4` or `n_score_rows=1500+sweeps=4`. Per seed (default 300-309; the reported runs use
0-19, the defaults were chosen on 100-103) and with the key schedule of `rbmtransfer run
ip-cp` (so the same kind of random triplets, SARSA policy and greedy source triplets): the
search with each variant, its transferred greedy samples, the hand-coded mapping's and
random Cart-Pole samples, LSPI on the first 2000, 5000 and 10000 of each, and the job's
evaluation. Prints the chosen correspondences and control steps; writes
`experiments/results/ip_cp/dev_seeds_<first>_<variants>.json` with the per-seed values.
"""
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import sweep, tasks, transfer
from rbmtransfer.align import search as search_module
from rbmtransfer.experiments import aligned, offline
from rbmtransfer.experiments.preset import cached_setup, preset

SIZES = (2000, 5000, 10000)
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "ip_cp"


def parse(variant: str) -> dict:
    """`SearchSettings` overrides of a variant name (see the module docstring)."""
    out = {}
    for part in variant.split("+"):
        if part != "default":
            name, value = part.split("=")
            out[name] = int(value)
    return out


def seed_fn(setup, variants):
    tt, tp = setup.target, setup.target_params
    # The job's setup, solved and evaluated at SIZES only.
    solve_setup = setup._replace(preset=setup.preset._replace(sizes=SIZES))

    def one(key):
        src, tgt, greedy_tr, ks, ak, k_solve = offline.seed_inputs(key, setup)
        sets, choices = [], []
        for v in variants:
            st = search_module.search_core(
                ak[0], src, tgt, setup.source, setup.source_params, tt, tp,
                search_module.SearchSettings(**parse(v)), aligned._MODEL)
            sets.append(transfer.label(setup.align.search.apply(ak[7], st, greedy_tr), tt, tp))
            choices.append((st.choice, st.ratio, st.informative))
        hand = setup.hand_coded.fit(None, greedy_tr, jnp.zeros((1, 2 * tt.state_dim + 1)))
        sets.append(transfer.transfer(ks[4], setup.hand_coded, hand, greedy_tr, tt, tp))
        sets.append(transfer.shuffle_rows(ks[1], tasks.random_transitions(
            ks[2], tt, tp, setup.preset.n_transfer)))
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *sets)
        return offline.solve_sets(k_solve, solve_setup, stacked)[1], choices
    return one


def main(argv):
    first = int(argv[1]) if len(argv) > 1 else 300
    end = int(argv[2]) if len(argv) > 2 else 310
    variants = argv[3].split(",") if len(argv) > 3 else ["default"]
    for v in variants:
        search_module.check_settings(search_module.SearchSettings(**parse(v)))
    setup = cached_setup(preset("ip_cp"))
    seeds = np.arange(first, end)
    t = time.perf_counter()
    steps, choices = jax.block_until_ready(sweep.run(seed_fn(setup, variants), seeds))
    wall = time.perf_counter() - t
    steps = np.asarray(steps)
    names = list(variants) + ["hand_coded", "random"]
    out = {"seeds": seeds.tolist(), "sizes": list(SIZES), "wall_s": round(wall, 1),
           "control_steps": {n: np.round(steps[:, i], 1).tolist() for i, n in enumerate(names)},
           "choices": {}}
    for i, n in enumerate(names):
        print(f"{n:28s} mean {np.round(steps[:, i].mean(0)).astype(int).tolist()}  at 5000: "
              f"{np.round(steps[:, i, 1]).astype(int).tolist()}")
    for v, (c, ratio, informative) in zip(variants, choices):
        rec = {"slots": np.asarray(c.slots).tolist(), "signs": np.asarray(c.signs).tolist(),
               "scales": np.round(np.asarray(c.scales), 3).tolist(),
               "steps": np.asarray(c.steps).tolist(), "ratio": np.asarray(ratio).tolist(),
               "informative": np.asarray(informative).tolist()}
        out["choices"][v] = rec
        print(f"{v}: velocity scales {[s[1] for s in rec['scales']]}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"dev_seeds_{first}_{'_'.join(variants).replace('=', '')}.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wall {wall:.0f} s; wrote {path}")


if __name__ == "__main__":
    main(sys.argv)
