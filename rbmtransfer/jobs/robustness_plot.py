"""The plot of `run robustness`: control steps against samples, one panel per target count
(paper Figures 5 and 6)."""
from __future__ import annotations

import pathlib

import numpy as np

__all__ = ["plot"]


_LABELS = {"search": "learned correspondence (search)", "refined": "learned, refined",
           "ftrrbm_paired": "FTrRBM on search-proposed pairs",
           "ftrrbm": "FTrRBM", "sparse_coding": "sparse-coded mapping (AAMAS 2012, reconstr.)",
           "random": "random target samples (no transfer)", "hand_coded": "hand-coded mapping"}


def plot(res: dict, out_dir: pathlib.Path) -> list[str]:
    """Writes `robustness_<source>.png`: one panel per target count (paper Figure 5 / 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    src = res["experiment"].split("_", 1)[1]
    x = np.asarray(res["samples"], float)
    counts = res["target_counts"]
    fig, axes = plt.subplots(1, len(counts), figsize=(5.5 * len(counts), 4.2), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, n_t in zip(axes, counts):
        for m in res["methods"]:
            block = res["control_steps"][f"{src}/{n_t}/{m}"]
            mean = np.array(block["mean"], float)
            ci = np.nan_to_num(np.array([np.nan if c is None else c for c in block["ci95"]],
                                        float))
            ax.plot(x, mean, marker="o", label=_LABELS[m],
                    lw=2.2 if m in ("ftrrbm", "sparse_coding") else 1.0)
            ax.fill_between(x, mean - ci, mean + ci, alpha=0.15)
        paper = res["paper"].get(str(n_t))
        if isinstance(paper, dict):
            for m, marker in (("ftrrbm", "*"), ("sparse_coding", "X")):
                px = [float(s) for s in paper]
                py = [paper[s][m] for s in paper]
                ax.scatter(px, py, marker=marker, s=110, color="k", zorder=5,
                           label=f"paper: {m.replace('_', ' ')}")
        ax.set_title(f"{n_t} target samples to learn the mapping")
        ax.set_xlabel("transferred (or random) target samples")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"control steps (cap {res['preset']['cap']})")
    # The first panel holds every entry (the paper's points are for 1000 target samples).
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="center right")
    fig.suptitle(f"{src.upper()}->CP robustness: mean and 95% CI over {res['n_seeds']} seeds")
    fig.tight_layout(rect=(0, 0, 0.76, 1))
    path = out_dir / f"robustness_{src}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [str(path)]
