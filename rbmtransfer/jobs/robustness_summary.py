"""The report of `run robustness`: per-seed results summarised into the JSON, and its text."""
from __future__ import annotations

import os
from typing import Any

from rbmtransfer.jobs.report import clean, fmt, machine, rounded_wall, stat
from rbmtransfer.jobs.robustness_seed import RobustnessPreset

__all__ = ["PAPER", "report_text", "summarise"]

# The paper's numbers read from its text (section 5.3; Figures 5/6 themselves are plots), all
# with 1000 target samples to learn the mapping: control steps at 5000 and 10000 transferred
# samples. For 500 target samples the text says only that FTrRBM wins "apart from the first two
# points" (IP) and that it outperforms sparse coding (MC).
PAPER = {
    "ip": {"1000": {"5000": {"ftrrbm": 570, "sparse_coding": 400},
                    "10000": {"ftrrbm": 1300, "sparse_coding": 1080}},
           "500": "FTrRBM better than sparse coding apart from the first two points"},
    "mc": {"1000": {"5000": {"ftrrbm": 600, "sparse_coding": 410},
                    "10000": {"ftrrbm": 1300, "sparse_coding": 1050}},
           "500": "FTrRBM better than sparse coding"},
}


def summarise(p: RobustnessPreset, raw: dict) -> dict:
    """The JSON report of `run`'s per-seed results (layout in `robustness.robustness_job`)."""
    r = raw["result"]
    names = p.set_names
    res: dict[str, Any] = {
        "experiment": f"robustness_{p.source}", "source": p.figures.source,
        "target": "cartpole", "n_seeds": int(len(raw["seeds"])), "seeds": raw["seeds"].tolist(),
        "samples": list(p.sizes), "target_counts": list(p.target_counts),
        "methods": list(p.methods),
        "preset": {"n_source_random": p.figures.n_source_random,
                   "n_hidden": p.figures.n_hidden, "n_factors": p.figures.n_factors,
                   "n_eval_starts": p.figures.n_eval_starts, "cap": p.figures.cap,
                   "lspi_max_iterations": p.figures.lspi_max_iterations,
                   "rbm_max_epochs": p.figures.rbm_max_epochs,
                   "sparse_coding": dict(p.sparse) or "sparse_coded_mapping defaults",
                   "sarsa_episodes": p.sarsa_episodes or "validated default"},
        "shared_across_target_counts": ["random"] + (["hand_coded"] if p.figures.hand_coded
                                                      else []),
    }
    if not p.figures.hand_coded:
        res["not_applicable"] = {"hand_coded": "no meaningful hand-coded mapping from Mountain "
                                               "Car to Cart-Pole"}
    blocks = {"control_steps": {}, "lspi_iterations": {}}
    for n_t in p.target_counts:
        for m in p.methods:
            idx = names.index(f"{n_t}/{m}" if f"{n_t}/{m}" in names else m)
            key = f"{p.source}/{n_t}/{m}"
            blocks["control_steps"][key] = stat(r.control_steps[:, idx])
            blocks["lspi_iterations"][key] = stat(r.iterations[:, idx])
        col = lambda m: r.control_steps[:, names.index(f"{n_t}/{m}")]
        d = col("ftrrbm") - col("sparse_coding")
        blocks.setdefault("paired_difference_ftrrbm_minus_sparse", {})[
            f"{p.source}/{n_t}"] = stat(d)
        for m in ("search", "refined", "ftrrbm_paired"):
            for base in ("ftrrbm", "sparse_coding"):
                blocks.setdefault("paired_differences", {})[
                    f"{p.source}/{n_t}/{m} - {base}"] = stat(col(m) - col(base))
            blocks["paired_differences"][f"{p.source}/{n_t}/{m} - random"] = stat(
                col(m) - r.control_steps[:, names.index("random")])
    res.update(blocks)
    res["search_verdict"] = {
        f"{p.source}/{n_t}": {"informative_fraction": float(r.search_informative[:, i].mean()),
                               "ratio": stat(r.search_ratio[:, i])}
        for i, n_t in enumerate(p.target_counts)}
    res["per_seed_values"] = {
        "seeds": [int(x) for x in raw["seeds"]],
        "control_steps": {name: clean(r.control_steps[:, j]) for j, name in enumerate(names)},
        "lspi_iterations": {name: clean(r.iterations[:, j]) for j, name in enumerate(names)}}
    res["ftrrbm_training"] = {
        f"{p.source}/{n_t}": {"recon_error": stat(r.recon_error[:, i]),
                               "epochs": stat(r.epochs[:, i]),
                               "all_finite": bool(r.finite[:, i].all())}
        for i, n_t in enumerate(p.target_counts)}
    res["source_policy"] = {"mean_reward_of_greedy_samples": stat(r.source_reward)}
    res["paper"] = PAPER[p.source]
    res["wall_s"] = rounded_wall(raw["wall_s"])
    res["machine"] = {**machine({"load_avg_1min_at_end": round(os.getloadavg()[0], 2)}),
                      "seed_chunk": raw["chunk"]}
    return res


def report_text(res: dict) -> str:
    """The text report of a result (printed unless --quiet or --json)."""
    src = res["experiment"].split("_", 1)[1]
    lines = [f"{res['experiment']}: {res['n_seeds']} seeds, wall {res['wall_s']['total']:.1f} s",
             "control steps (mean +- 95% CI)"]
    lines.append("method".ljust(22) + "".join(f"{n:>12d}" for n in res["samples"]))
    for n_t in res["target_counts"]:
        for m in res["methods"]:
            b = res["control_steps"][f"{src}/{n_t}/{m}"]
            lines.append(f"{n_t}/{m}".ljust(22) + "".join(
                f"{fmt(a, c):>12}" for a, c in zip(b["mean"], b["ci95"])))
        b = res["paired_difference_ftrrbm_minus_sparse"][f"{src}/{n_t}"]
        lines.append(f"{n_t}/ftr - sparse".ljust(22) + "".join(
            f"{fmt(a, c):>12}" for a, c in zip(b["mean"], b["ci95"])))
    lines.append(f"paper (1000 target samples): {res['paper']['1000']}")
    return "\n".join(lines)
