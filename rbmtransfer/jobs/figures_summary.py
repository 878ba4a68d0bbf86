"""The report of `run ip-cp|mc-cp`: per-seed results summarised into the JSON, and its text."""
from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import metrics
from rbmtransfer.jobs import aligned
from rbmtransfer.jobs.preset import METHODS, PAPER, FigurePreset
from rbmtransfer.jobs.report import clean, fmt, machine, rounded_wall, stat

__all__ = ["align_report", "report_text", "summarise"]


def _matches_hand_coded(slots, signs, actions) -> np.ndarray:
    """[n_seeds] bool: the correspondence is the hand-coded IP->CP one (theta -> theta,
    theta_dot -> theta_dot, torque -> force of the opposite sign) or its mirror image (both
    signs flipped, force of the same sign)."""
    slots_ok = np.all(slots == np.array([2, 3]), axis=-1)
    plain = np.all(signs > 0, axis=-1) & np.all(actions == np.array([2, 0]), axis=-1)
    mirror = np.all(signs < 0, axis=-1) & np.all(actions == np.array([0, 2]), axis=-1)
    return slots_ok & (plain | mirror)


def align_report(p: FigurePreset, raw: dict) -> dict:
    """Per-seed values of every method, paired differences and the learners' choices."""
    off, diag = raw["offline"], raw["diagnostics"]
    methods = p.methods
    per_seed = {
        "seeds": [int(s) for s in raw["seeds"]],
        "control_steps": {m: clean(off.control_steps[:, i]) for i, m in enumerate(methods)},
        "lspi_iterations": {m: clean(off.iterations[:, i]) for i, m in enumerate(methods)},
        "converged": {m: off.converged[:, i].astype(int).tolist()
                      for i, m in enumerate(methods)},
        "transition_fidelity": {m: clean(off.fidelity[:, i]) for i, m in enumerate(methods)},
    }
    col = lambda m: off.control_steps[:, methods.index(m)]
    pairs = {}
    for m in ("search", "refined", "search_plus_target", "ftrrbm_paired", "master",
              "search_model", "search_filtered", "model_only"):
        for base in ("random", "hand_coded", "ftrrbm"):
            if base in methods:
                pairs[f"{m} - {base}"] = stat(col(m) - col(base))
    if "hand_coded" in methods:
        for m in ("search", "refined"):
            pairs[f"{m} / hand_coded"] = {"ratio_of_means": clean(col(m).mean(0)
                                                                  / col("hand_coded").mean(0))}
    learners = {}
    for i, name in enumerate(aligned.LEARNERS):
        entry = {
            "slots": diag.slots[:, i].tolist(), "signs": diag.signs[:, i].tolist(),
            "scales": clean(diag.scales[:, i]), "actions": diag.actions[:, i].tolist(),
            "steps": diag.model_steps[:, i].tolist(), "score": clean(diag.score[:, i]),
            "null_score": clean(diag.null_score[:, i]), "ratio": clean(diag.ratio[:, i]),
            "reward_agreement": clean(diag.reward_agreement[:, i]),
            "informative": diag.informative[:, i].tolist(),
            "informative_fraction": float(diag.informative[:, i].mean()),
            "ratio_stat": stat(diag.ratio[:, i]),
        }
        if p.hand_coded:
            hc = _matches_hand_coded(diag.slots[:, i], diag.signs[:, i], diag.actions[:, i])
            entry["hand_coded_or_mirror_fraction"] = float(hc.mean())
        learners[name] = entry
    learners["refined"] = {"matrix": clean(diag.refined_matrix),
                           "actions": diag.refined_actions.tolist()}
    learners["search_filtered_kept_fraction"] = stat(diag.filtered_kept)
    learners["ftrrbm_paired_all_finite"] = bool(diag.paired_finite.all())
    learners["reward_changes_choice_fraction"] = float(np.mean(np.any(
        (diag.slots[:, 0] != diag.slots[:, 1]) | (diag.signs[:, 0] != diag.signs[:, 1]),
        axis=-1) | np.any(diag.actions[:, 0] != diag.actions[:, 1], axis=-1)))
    return {"per_seed_values": per_seed, "paired_differences": pairs, "align": learners}


def summarise(p: FigurePreset, raw: dict) -> dict:
    """The JSON report of `run`'s per-seed results (layout in `figures.ip_cp_job`)."""
    off = raw["offline"]
    res: dict[str, Any] = {
        "experiment": p.experiment, "source": p.source, "target": "cartpole",
        "n_seeds": int(len(raw["seeds"])), "samples": list(p.sizes), "methods": list(METHODS),
        "preset": {k: (list(v) if isinstance(v, tuple) else v) for k, v in p._asdict().items()},
    }
    res.update(_method_blocks(p, off))
    res["not_applicable"] = {} if p.hand_coded else {
        "hand_coded": "no meaningful hand-coded mapping from Mountain Car to Cart-Pole (the car "
                      "must pump energy into an oscillation, the pole must remove it)"}
    res.update(align_report(p, raw))
    res.update(_online_report(p, raw))
    res["mappings"] = {
        name: {"recon_error": stat(off.recon_error[:, i]), "epochs": stat(off.epochs[:, i]),
               "all_finite": bool(off.finite[:, i].all())}
        for i, name in enumerate(("ftrrbm", "trrbm"))}
    res["source_policy"] = {"mean_reward_of_greedy_samples": stat(off.source_reward)}
    res["paper"] = PAPER[p.experiment]
    res["wall_s"] = rounded_wall(raw["wall_s"])
    res["machine"] = machine({"load_average_1_5_15min_at_end": [round(v, 2)
                                                                for v in os.getloadavg()]})
    return res


def _method_blocks(p: FigurePreset, off) -> dict:
    """Per method: LSPI iterations, control steps, the converged fraction and the transition
    fidelity (None for a method the preset does not run)."""
    methods = p.methods
    res = {}
    for key, arr in (("lspi_iterations", off.iterations), ("control_steps", off.control_steps),
                     ("converged_fraction", off.converged)):
        block = {}
        for m in METHODS:
            if m in methods:
                vals = arr[:, methods.index(m)]
                block[m] = ({"mean": clean(vals.mean(0))} if key == "converged_fraction"
                            else stat(vals))
            else:
                block[m] = None
        res[key] = block
    d_names = ["x", "x_dot", "theta", "theta_dot"]
    res["transition_fidelity"] = {
        m: (None if m not in methods else {
            "normalised_error": stat(off.fidelity[:, methods.index(m)]),
            "rmse": dict(zip(d_names, clean(off.fidelity_rmse[:, methods.index(m)].mean(0))))})
        for m in METHODS}
    return res


def _online_report(p: FigurePreset, raw: dict) -> dict:
    """Online learning curves and Taylor & Stone metrics (transfer = from the FTrRBM batch)."""
    on_t, on_b = raw["online_transfer"], raw["online_nothing"]
    x = on_t.samples_used[0].astype(np.float32)
    tm = jax.vmap(lambda yt, yb: metrics.transfer_metrics(
        jnp.asarray(x), yt, yb, p.threshold, last=2))(
        jnp.asarray(on_t.mean_steps), jnp.asarray(on_b.mean_steps))
    tm = jax.tree.map(np.asarray, tm)
    n = len(raw["seeds"])
    wall = raw["wall_s"]
    per_round = {name: wall[f"online_{name}"] / n / (p.online_rounds + 1)
                 for name in ("transfer", "nothing")}

    def reached(v, name):
        ok = np.isfinite(v)
        rounds = v[ok] / p.online_batch
        return {"reached_fraction": float(ok.mean()),
                "mean_samples_if_reached": float(v[ok].mean()) if ok.any() else None,
                "mean_seconds_if_reached": (float(((rounds + 1) * per_round[name]).mean())
                                            if ok.any() else None)}

    transfer_metrics = {
        "x": "real Cart-Pole samples used by online LSPI",
        "threshold_control_steps": p.threshold,
        "jumpstart": stat(tm.jumpstart),
        "asymptotic_performance_transfer": stat(tm.asymptotic_transfer),
        "asymptotic_performance_nothing": stat(tm.asymptotic_base),
        "asymptotic_gain": stat(tm.asymptotic_gain),
        "total_reward_transfer": stat(tm.total_reward_transfer),
        "total_reward_nothing": stat(tm.total_reward_base),
        "transfer_ratio": stat(np.where(np.isfinite(tm.transfer_ratio), tm.transfer_ratio,
                                         np.nan)),
        "samples_to_threshold_transfer": reached(tm.threshold_transfer, "transfer"),
        "samples_to_threshold_nothing": reached(tm.threshold_base, "nothing"),
    }
    online = {
        "samples": clean(x),
        "from_transfer": stat(on_t.mean_steps),
        "from_nothing": stat(on_b.mean_steps),
        "lspi_iterations_from_transfer": stat(on_t.iterations),
        "lspi_iterations_from_nothing": stat(on_b.iterations),
        "seconds_per_round_per_seed": per_round,
        "initial_transferred_samples": p.online_init,
    }
    return {"transfer_metrics": transfer_metrics, "online": online}


def report_text(res: dict) -> str:
    """The text report of a result (printed unless --quiet or --json)."""
    lines = [f"{res['experiment']}: {res['n_seeds']} seeds, wall {res['wall_s']['total']:.1f} s"]
    head = "samples".ljust(24) + "".join(f"{n:>14d}" for n in res["samples"])
    for key in ("lspi_iterations", "control_steps"):
        lines += ["", key + " (mean +- 95% CI)", head]
        for m in METHODS:
            block = res[key][m]
            if block is None:
                lines.append(m.ljust(24) + "  n/a: " + res["not_applicable"].get(m, ""))
                continue
            cells = "".join(f"{fmt(a, b):>14}" for a, b in zip(block["mean"], block["ci95"]))
            lines.append(m.ljust(24) + cells)
    tm = res["transfer_metrics"]
    lines += ["", "online LSPI (Taylor & Stone metrics, transfer vs nothing):",
              f"  jumpstart {fmt(**tm['jumpstart'])}, transfer ratio "
              f"{fmt(**tm['transfer_ratio'])}, asymptotic gain {fmt(**tm['asymptotic_gain'])}",
              f"  samples to {tm['threshold_control_steps']:.0f} steps: transfer "
              f"{tm['samples_to_threshold_transfer']}, "
              f"nothing {tm['samples_to_threshold_nothing']}"]
    lines += ["", "transition fidelity (normalised error, 0 = true dynamics):"]
    for m, v in res["transition_fidelity"].items():
        if v is not None:
            lines.append(f"  {m:24s}{fmt(**v['normalised_error'])}")
    return "\n".join(lines)
