"""How a transferred `s'` completes the target variables the mapping leaves unmapped, compared
on development seeds (never the reported ones).

    python experiments/dev_completion.py [first_seed] [end_seed]

Per seed (default 300-319; the reported runs use 0-19) and with the key schedule of
`rbmtransfer run ip-cp`, the default search is fitted once and its transferred greedy samples
are built three ways, differing only in the unmapped variables of `s'` (Cart-Pole's cart):

- `model_1`: one step of the target model under the transferred action (the library's
  `next_state="mapped"`);
- `model_k`: the model rolled the choice's `steps` target steps (as fast as the mapped
  variables move);
- `data_fill`: the fill row's own `s'` (real target motion under that row's action).

Each is solved by LSPI alone and with the 2000 real target triplets first (the job's
`search_plus_target`), at 2000, 5000 and 10000 samples, with the job's evaluation. Writes
`experiments/results/ip_cp/dev_completion_<first>.json` with the per-seed control steps and
whether LSPI converged.
"""
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import sweep, transfer
from rbmtransfer.align import search as search_module
from rbmtransfer.align import statemap as sm
from rbmtransfer.experiments import aligned, offline
from rbmtransfer.experiments.preset import cached_setup, preset

SIZES = (2000, 5000, 10000)
WAYS = ("model_1", "model_k", "data_fill")
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "ip_cp"


def seed_fn(setup):
    tt, tp = setup.target, setup.target_params
    dt = tt.state_dim
    solve_setup = setup._replace(preset=setup.preset._replace(sizes=SIZES))
    s_vals = jnp.asarray(setup.source_params.action_values, jnp.float32)

    def one(key):
        src, tgt, greedy_tr, _, ak, k_solve = offline.seed_inputs(key, setup)
        st = search_module.search_core(ak[0], src, tgt, setup.source, setup.source_params,
                                       tt, tp, search_module.SearchSettings(), aligned._MODEL)
        smap = search_module.statemap_of(st, dt, int(np.shape(tp.action_values)[0]))
        mapped = sm.transfer_triplets(ak[7], smap, aligned._MODEL, st.model, tgt, greedy_tr,
                                      s_vals, "mapped", st.choice.steps)
        model_k = sm.transfer_triplets(ak[7], smap, aligned._MODEL, st.model, tgt, greedy_tr,
                                       s_vals, "model", st.choice.steps)
        # The fill rows transfer_triplets drew with the same key.
        fill = tgt[jax.random.randint(ak[7], (greedy_tr.shape[0],), 0, tgt.shape[0])]
        unmapped = (smap.mapped == 0)[None, :]
        with_next = lambda other: mapped.at[:, dt + 1:].set(
            jnp.where(unmapped, other, mapped[:, dt + 1:]))
        ways = [mapped, with_next(model_k[:, dt + 1:]), with_next(fill[:, dt + 1:])]
        n = greedy_tr.shape[0]
        ways += [jnp.concatenate([tgt, w])[:n] for w in ways]
        sets = [transfer.label(w, tt, tp) for w in ways]
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *sets)
        res, steps = offline.solve_sets(k_solve, solve_setup, stacked)
        return steps, res.converged
    return one


def main(argv):
    first = int(argv[1]) if len(argv) > 1 else 300
    end = int(argv[2]) if len(argv) > 2 else 320
    setup = cached_setup(preset("ip_cp"))
    seeds = np.arange(first, end)
    t = time.perf_counter()
    steps, conv = jax.block_until_ready(sweep.run(seed_fn(setup), seeds))
    wall = time.perf_counter() - t
    steps, conv = np.asarray(steps), np.asarray(conv)
    names = list(WAYS) + [f"{w}_plus_target" for w in WAYS]
    out = {"seeds": seeds.tolist(), "sizes": list(SIZES), "wall_s": round(wall, 1),
           "control_steps": {n: np.round(steps[:, i], 1).tolist() for i, n in enumerate(names)},
           "converged": {n: conv[:, i].tolist() for i, n in enumerate(names)}}
    for i, n in enumerate(names):
        print(f"{n:24s} mean {np.round(steps[:, i].mean(0)).astype(int).tolist()}  "
              f"not converged {(~conv[:, i]).sum(0).tolist()}  "
              f"below 50 steps {(steps[:, i] < 50).sum(0).tolist()}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"dev_completion_{first}.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wall {wall:.0f} s; wrote {path}")


if __name__ == "__main__":
    main(sys.argv)
