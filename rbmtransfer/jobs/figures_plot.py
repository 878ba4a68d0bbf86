"""The plots of `run ip-cp|mc-cp`: iterations and control steps against samples, and the
online learning curves."""
from __future__ import annotations

import pathlib

import numpy as np

__all__ = ["plot"]


_LABELS = {"ftrrbm": "FTrRBM transfer", "random": "random target samples (no transfer)",
           "hand_coded": "hand-coded mapping", "ftrrbm_random_source": "FTrRBM, random source",
           "ftrrbm_shuffled_source": "FTrRBM, shuffled source", "trrbm": "full TrRBM",
           "search": "learned correspondence (search)", "refined": "learned, refined",
           "ftrrbm_paired": "FTrRBM on search-proposed pairs",
           "search_plus_target": "search + the real target samples",
           "master": "MASTER (scale 1)", "search_no_dynamics": "search, no-dynamics control",
           "search_random_candidate": "random candidate control"}


# The two panels' rows: the paper's pipeline and its controls, and the learned
# correspondence with its controls; random target samples, the no-transfer baseline, in both.
_PANELS = (("the paper's rows", ("random", "ftrrbm", "trrbm", "hand_coded", "ftrrbm_random_source",
                                  "ftrrbm_shuffled_source")),
           ("learned correspondence", ("random", "search", "refined", "ftrrbm_paired",
                                       "search_plus_target", "master", "search_no_dynamics",
                                       "search_random_candidate")))


def _series(ax, res: dict, key: str, methods, x) -> None:
    """One panel: the mean and 95% interval of each method present, one colour each."""
    colours = iter(__import__("matplotlib").colormaps["tab10"].colors)
    for m in methods:
        block = res[key].get(m)
        if block is None:
            continue
        mean = np.array(block["mean"], dtype=float)
        ci = np.array([np.nan if c is None else c for c in block["ci95"]], dtype=float)
        ax.errorbar(x, mean, yerr=np.nan_to_num(ci), marker="o", capsize=3, color=next(colours),
                    label=_LABELS[m], lw=2.2 if m == "random" else 1.2,
                    ls="--" if m == "random" else "-")


def plot(res: dict, out_dir: pathlib.Path) -> list[str]:
    """Writes `<experiment>.png` (LSPI iterations and control steps against samples; the
    paper's rows and the learned rows in two columns, legends below the data) and
    `<experiment>_online.png` (online learning curves); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = res["experiment"]
    x = np.asarray(res["samples"])
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5), sharex=True, sharey="row")
    for col, (title, methods) in enumerate(_PANELS):
        for row, (key, ylabel) in enumerate((
                ("lspi_iterations", "LSPI iterations to converge"),
                ("control_steps", "control steps (cap %d)" % res["preset"]["cap"]))):
            ax = axes[row, col]
            _series(ax, res, key, methods, x)
            ax.set_ylabel(ylabel if col == 0 else "")
            ax.grid(alpha=0.3)
            ax.set_title(title if row == 0 else "")
        axes[1, col].set_xlabel("transferred (or random) target samples")
        handles, labels = axes[1, col].get_legend_handles_labels()
        axes[1, col].legend(handles, labels, fontsize=8, loc="upper center",
                            bbox_to_anchor=(0.5, -0.15), ncol=2, frameon=False)
    fig.suptitle(f"{exp.upper().replace('_', '->')}: mean and 95% CI over "
                 f"{res['n_seeds']} seeds")
    fig.tight_layout()
    paths = [out_dir / f"{exp}.png"]
    fig.savefig(paths[0], dpi=110, bbox_inches="tight")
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
