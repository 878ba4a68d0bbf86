"""The transfer matrix's plot: the heat map of paired differences against random."""
from __future__ import annotations

import pathlib

import numpy as np

from rbmtransfer.jobs.matrix_pairs import ROWS

__all__ = ["plot"]


_LABELS = {"guarded": "guarded search", "unguarded": "unguarded search",
           "search_plus_target": "search + target data", "hand_coded": "hand-coded map"}


# What the heat map's pair codes stand for (its caption).
_CODES = {"ip": "paper pendulum (SARSA policy)", "mc": "Mountain Car (SARSA policy)",
          "lp": "L&P pendulum (its LSPI policy as a source)", "cp": "paper Cart-Pole",
          "cpgym": "gymnasium's Cart-Pole preset", "gxcp": "gymnax Cart-Pole",
          "mc3d": "Mountain Car 3D (as a source, its pump policy; as a target, steps to the "
                  "goal: fewer is better)",
          "mcgym": "gymnasium's three-action Mountain Car (steps to the goal: fewer is better)",
          "acrobot": "gymnax Acrobot (as a source, its pump policy; as a target, steps to the "
                     "goal: fewer is better)"}


def _cells(res: dict, pairs: list, cols: list) -> tuple[np.ndarray, list]:
    """(the mean improvement over random [pairs, cols]: the paired difference, its sign
    turned where fewer steps are better, NaN where there is none; each cell's text: the
    difference's mean, `*` if significant, interval, seeds at the cap if bimodal)."""
    mean = np.full((len(pairs), len(cols)), np.nan)
    text = [["n/a"] * len(cols) for _ in pairs]
    for i, p in enumerate(pairs):
        for j, m in enumerate(cols):
            d = res["pairs"][p]["paired_difference_vs_random"].get(m)
            if d is not None:
                mean[i, j] = -d["mean"] if res["pairs"][p].get("lower_is_better") else d["mean"]
                star = "*" if d["significantly_below_random"] or d[
                    "significantly_above_random"] else ""
                text[i][j] = f"{d['mean']:+.0f}{star}\n[{d['low']:+.0f}, {d['high']:+.0f}]"
                rate = res["pairs"][p].get("success_rate", {}).get(m)
                if res["pairs"][p].get("bimodal") and rate is not None:
                    text[i][j] += f"\n({rate['count']}/{rate['n']} at cap)"
    return mean, text


def _ylabel(r: dict, p: str) -> str:
    """A pair's row label: its name and random's mean (and seeds at the cap if bimodal)."""
    label = f"{p} (random {r['control_steps']['random']['mean']:.0f}"
    if r.get("bimodal"):
        sr = r["success_rate"]["random"]
        label += f",\n{sr['count']}/{sr['n']} at cap"
    return label + ")"


def _caption(res: dict, pairs: list) -> str:
    """What the pair codes and the `*` mean, below the heat map."""
    used = sorted({c for p in pairs for c in p.split("-")}, key=list(_CODES).index)
    cap = res.get("preset", {}).get("cap", "the cap")
    return ("Pairs: source-target; " + "; ".join(f"{c} = {_CODES[c]}" for c in used)
            + ".\n* the paired 95% interval excludes 0 (significantly above or below "
            "random). Cells: guarded etc. minus random, control steps, [95% interval]; "
            "blue is better than random"
            + (f";\non L&P targets (bimodal) also the seeds whose every start reached the "
               f"cap of {cap} steps." if any(res["pairs"][p].get("bimodal") for p in pairs)
               else "."))


def plot(res: dict, out_dir: pathlib.Path) -> list[str]:
    """Writes `matrix.png`: pairs by rows, each cell the paired difference against random
    (mean and 95% interval, control steps), coloured by the improvement it means; on bimodal
    targets (L&P) each cell and the random label also give the seeds at the cap. A caption
    below explains the pair codes and the `*`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = list(res["pairs"])
    cols = [m for m in ROWS if m != "random"]
    mean, text = _cells(res, pairs, cols)
    lim = max(np.nanmax(np.abs(mean)), 1.0) if np.isfinite(mean).any() else 1.0
    fig, ax = plt.subplots(figsize=(2.0 * len(cols) + 2.5, 0.8 * len(pairs) + 2.6))
    cmap = plt.get_cmap("RdBu").with_extremes(bad="0.85")
    im = ax.imshow(np.ma.masked_invalid(mean), cmap=cmap, vmin=-lim, vmax=lim, aspect="auto")
    for i in range(len(pairs)):
        for j in range(len(cols)):
            dark = np.isfinite(mean[i, j]) and abs(mean[i, j]) > 0.6 * lim
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=7.5,
                    color="white" if dark else "black")
    ax.set_yticks(range(len(pairs)), [_ylabel(res["pairs"][p], p) for p in pairs])
    ax.set_xticks(range(len(cols)), [_LABELS[m] for m in cols], fontsize=8)
    fig.colorbar(im, ax=ax, label="improvement over random (steps)")
    seeds = res.get("seeds")
    which = f" ({seeds[0]}-{seeds[-1]})" if seeds else ""
    ax.set_title(f"Transfer matrix: paired difference against random target samples\n"
                 f"{res['n_seeds']} seeds{which}, 95% interval in brackets, * significant",
                 fontsize=9)
    fig.text(0.01, 0.01, _caption(res, pairs), fontsize=7, ha="left", va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    path = out_dir / "matrix.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [str(path)]
