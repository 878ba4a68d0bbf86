"""Does the search recover a known correspondence? Synthetic 4- and 8-variable pairs, per seed.

    python experiments/identify.py [first_seed] [end_seed] [variant,variant,...] [pair]

Per seed (default 0-9, the reported seeds; the search's settings were chosen on 100-109):
the pair's base task behind a random secret transform
(`rbmtransfer.tasks.transformed.random_transform(seed, d, 3)`: permutation, signs, scales
0.3-3x, actions reordered) is the source, the base task itself the target, with 3000 random
source and 2000 random target triplets. `pair` is "cartpole" (the asymmetric Cart-Pole, 4
variables; the default) or "twin" (`transformed.twin_cartpole`, 8 variables). The search
(`SearchSettings` with each variant's overrides, `name=value` joined by `+`, as in
`dev_seeds.py`) is fitted on them; the record says whether slots, signs and actions are
exact, whether every scale is within 10% too, the verdict (informative, ambiguous), the
ratio to the null and the fit's wall time (every seed's transform is data in the source
task's params, so the first seed's fit compiles the program the others reuse; the summary
gives the seeds' total and mean fit time, compile included). Writes
`experiments/results/identify/identify_<first>_<end>.json` (`identify_twin_...` for the twin
pair; with `_<variants>` appended unless the only variant is `default`).
"""
import json
import pathlib
import sys
import time

import jax
import numpy as np
from dev_seeds import parse

from rbmtransfer import align, environment_info, transfer
from rbmtransfer.tasks import transformed as tf

OUT = pathlib.Path(__file__).resolve().parent / "results" / "identify"
N_SOURCE, N_TARGET = 3000, 2000


PAIRS = {"cartpole": tf.asymmetric_cartpole, "twin": tf.twin_cartpole}


def one_seed(seed: int, settings: align.SearchSettings, pair: str = "cartpole") -> dict:
    base, bp = PAIRS[pair]()
    tr = tf.random_transform(seed, base.state_dim, 3)
    src_task, sp = tf.transformed(base, bp, tr)
    k_src, k_tgt = jax.random.split(jax.random.key(seed))
    src = transfer.random_triplets(k_src, src_task, sp, N_SOURCE)
    tgt = transfer.random_triplets(k_tgt, base, bp, N_TARGET)
    t = time.perf_counter()
    st = jax.block_until_ready(
        align.search_mapping(src_task, sp, base, bp, settings).fit(jax.random.key(seed), src,
                                                                   tgt))
    wall = time.perf_counter() - t
    exact, scales = tf.recovered(st.choice, tr)
    c = jax.tree.map(np.asarray, st.choice)
    return {"seed": seed, "exact": exact, "scales_within_10pct": scales,
            "informative": bool(st.informative), "ambiguous": bool(st.ambiguous),
            "ratio": float(st.ratio), "model_steps": int(c.model_steps),
            "scale_over_truth": (c.scales * tr.scales).round(4).tolist(),
            "slots": c.slots.tolist(), "true_slots": tr.perm.tolist(), "fit_s": round(wall, 2)}


def main(argv) -> None:
    first = int(argv[1]) if len(argv) > 1 else 0
    end = int(argv[2]) if len(argv) > 2 else 10
    variants = argv[3].split(",") if len(argv) > 3 else ["default"]
    pair = argv[4] if len(argv) > 4 else "cartpole"
    if pair not in PAIRS:
        raise SystemExit(f"pair must be one of {sorted(PAIRS)}, got {pair!r}")
    out = {"environment": environment_info(), "pair": pair, "seeds": list(range(first, end)),
           "n_source": N_SOURCE, "n_target": N_TARGET, "variants": {}}
    for v in variants:
        settings = align.SearchSettings(**parse(v))
        rows = []
        for seed in range(first, end):
            rows.append(one_seed(seed, settings, pair))
            r = rows[-1]
            print(f"{v} seed {seed}: exact {r['exact']} scales {r['scales_within_10pct']} "
                  f"informative {r['informative']} ambiguous {r['ambiguous']} "
                  f"ratio {r['ratio']:.4f} scale/truth {r['scale_over_truth']} "
                  f"{r['fit_s']:.1f} s", flush=True)
        summary = {"exact": sum(r["exact"] for r in rows),
                   "scales_within_10pct": sum(r["scales_within_10pct"] for r in rows),
                   "confidently_wrong": sum((not r["exact"]) and r["informative"]
                                            and not r["ambiguous"] for r in rows),
                   "fit_s_median": float(np.median([r["fit_s"] for r in rows])),
                   "fit_s_total": round(sum(r["fit_s"] for r in rows), 2),
                   "fit_s_per_seed": round(sum(r["fit_s"] for r in rows) / len(rows), 2)}
        print(v, summary, flush=True)
        out["variants"][v] = {"summary": summary, "per_seed": rows}
    OUT.mkdir(parents=True, exist_ok=True)
    tag = "" if variants == ["default"] else "_" + "_".join(variants).replace("=", "")
    name = "identify" if pair == "cartpole" else f"identify_{pair}"
    path = OUT / f"{name}_{first}_{end}{tag}.json"
    path.write_text(json.dumps(out, indent=1))
    print("wrote", path)


if __name__ == "__main__":
    main(sys.argv)
