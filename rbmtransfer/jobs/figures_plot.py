"""The plots of `run ip-cp|mc-cp`: iterations and control steps against samples, and the
online learning curves."""
from __future__ import annotations

import pathlib

import numpy as np

from rbmtransfer.jobs.preset import METHODS

__all__ = ["plot"]


_LABELS = {"ftrrbm": "FTrRBM transfer", "random": "random target samples (no transfer)",
           "hand_coded": "hand-coded mapping", "ftrrbm_random_source": "FTrRBM, random source",
           "ftrrbm_shuffled_source": "FTrRBM, shuffled source", "trrbm": "full TrRBM",
           "search": "learned correspondence (search)", "refined": "learned, refined",
           "ftrrbm_paired": "FTrRBM on search-proposed pairs",
           "search_plus_target": "search + the real target samples",
           "master": "MASTER (scale 1)", "search_no_dynamics": "search, no-dynamics control",
           "search_random_candidate": "random candidate control"}


def plot(res: dict, out_dir: pathlib.Path) -> list[str]:
    """Writes `<experiment>.png` (iterations and control steps vs samples, all methods) and
    `<experiment>_online.png` (online learning curves); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = res["experiment"]
    x = np.asarray(res["samples"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, ylabel in ((axes[0], "lspi_iterations", "LSPI iterations to converge"),
                            (axes[1], "control_steps", "control steps (cap %d)"
                             % res["preset"]["cap"])):
        for m in METHODS:
            block = res[key].get(m)
            if block is None or m not in _LABELS:
                continue
            mean = np.array(block["mean"], dtype=float)
            ci = np.array([np.nan if c is None else c for c in block["ci95"]], dtype=float)
            ax.errorbar(x, mean, yerr=np.nan_to_num(ci), marker="o", capsize=3,
                        label=_LABELS[m], lw=2.2 if m in ("ftrrbm", "random") else 1.0)
        ax.set_xlabel("transferred (or random) target samples")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{exp.upper().replace('_', '->')}: mean and 95% CI over "
                 f"{res['n_seeds']} seeds")
    fig.tight_layout()
    paths = [out_dir / f"{exp}.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)

    on = res["online"]
    fig, ax = plt.subplots(figsize=(6, 4.2))
    xs = np.asarray(on["samples"], dtype=float)
    for key, label in (("from_transfer", "from the FTrRBM-transferred batch"),
                       ("from_nothing", "from nothing")):
        mean = np.array(on[key]["mean"], dtype=float)
        ci = np.array([np.nan if c is None else c for c in on[key]["ci95"]], dtype=float)
        ax.plot(xs, mean, marker="o", label=label)
        ax.fill_between(xs, mean - np.nan_to_num(ci), mean + np.nan_to_num(ci), alpha=0.2)
    ax.axhline(res["transfer_metrics"]["threshold_control_steps"], color="k", ls=":",
               label="near-optimal threshold")
    ax.set_xlabel("real Cart-Pole samples used by online LSPI")
    ax.set_ylabel("control steps")
    ax.set_title(f"{exp.upper().replace('_', '->')}: online LSPI")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / f"{exp}_online.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return [str(q) for q in paths]
