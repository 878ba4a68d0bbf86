"""Paper Figures 3 and 4 as CLI jobs: IP -> CP and MC -> CP transfer with LSPI, and controls.

`rbmtransfer run ip-cp|mc-cp` runs, for every seed, the offline experiment
(`rbmtransfer.experiments.offline`: mappings, transferred sets per method, LSPI on each,
transition fidelity) and then online LSPI in the real target task from the first
`online_init` FTrRBM-transferred samples versus from nothing
(`rbmtransfer.experiments.online`): learning curves of control steps against real target
samples used, the wall time per round, and Taylor & Stone's transfer metrics on them. Sizes
are in `rbmtransfer.experiments.preset`; this module sweeps the seeds, summarises them into
the JSON report and draws the plots.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from rbmtransfer import io, metrics, sweep
from rbmtransfer.experiments.offline import (
    Mappings,
    OfflineResult,
    control_steps,
    fit_mappings,
    offline_seed,
    solve_sets,
    source_policy,
    transfer_sets,
)
from rbmtransfer.experiments.online import online_seed
from rbmtransfer.experiments.preset import (
    METHODS,
    PAPER,
    Preset,
    Setup,
    cached_setup,
    make_setup,
    preset,
)
from rbmtransfer.experiments.report import clean, fmt, stat, write_results

# Re-exported: the experiment's pieces stay reachable from the job module.
__all__ = [
    "METHODS", "PAPER", "Mappings", "OfflineResult", "Preset", "Setup", "cached_setup",
    "control_steps", "fit_mappings", "ip_cp_job", "job", "make_setup", "mc_cp_job",
    "offline_seed", "online_seed", "plot", "preset", "run", "solve_sets", "source_policy",
    "summarise", "transfer_sets", "write_results",
]


def run(p: Preset, seeds, *, progress: bool = True, maps: Mappings | None = None) -> dict:
    """Runs the experiment for `seeds` and returns per-seed NumPy results and timings.

    The offline experiment is one `rbmtransfer.sweep.run` (vmapped over seeds, sharded over
    devices); with `maps` (loaded, leaves `[n_seeds, ...]`) it is one jitted vmap over
    `(keys, maps)` instead. The online curves are two more jitted vmapped calls (from the
    transferred batch, from nothing), compiled once ahead of time and timed apart, so their
    wall time per round is a measurement, not an estimate.

    Args:
        p: the preset.
        seeds: int count or list of int seeds.
        progress: show a tqdm bar on stderr.
        maps: optional fitted mappings to reuse, one per seed.

    Returns:
        dict with `offline` (OfflineResult of NumPy arrays `[n_seeds, ...]`), `maps`,
        `online_transfer`, `online_nothing` (`OnlineLSPIResult` of NumPy arrays) and `wall_s`.
    """
    seeds = np.arange(seeds) if isinstance(seeds, (int, np.integer)) else np.asarray(seeds)
    setup = cached_setup(p)
    bar = tqdm(total=4, desc=p.experiment, file=sys.stderr, disable=not progress,
               bar_format="{desc}: {n}/{total} {bar} {postfix} [{elapsed}]")
    wall = {}
    t_all = time.perf_counter()

    bar.set_postfix_str(f"mapping, transfer, LSPI x {len(seeds)} seeds (compile + run)")
    t = time.perf_counter()
    if maps is None:
        out, maps_out, batch = sweep.run(_offline_fn(setup), seeds)
    else:
        keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))
        out, maps_out, batch = jax.jit(jax.vmap(
            lambda k, m: offline_seed(k, setup, m)))(keys, maps)
    out, batch = jax.block_until_ready((out, batch))
    wall["offline_sweep"] = time.perf_counter() - t
    bar.update()

    bar.set_postfix_str("online LSPI: compile")
    t = time.perf_counter()
    keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), 1))(
        jnp.asarray(seeds, jnp.uint32))
    full = jnp.ones((len(seeds), p.online_init), bool)
    compiled = _online_compiled(setup, keys, batch, full)
    wall["online_compile"] = time.perf_counter() - t
    bar.update()
    results = {}
    for name, mask in (("online_transfer", full), ("online_nothing", jnp.zeros_like(full))):
        bar.set_postfix_str(f"online LSPI {name.split('_')[1]}")
        t = time.perf_counter()
        results[name] = jax.block_until_ready(compiled(keys, batch, mask))
        wall[name] = time.perf_counter() - t
        bar.update()
    wall["total"] = time.perf_counter() - t_all
    bar.close()
    to_np = lambda tree: jax.tree.map(np.asarray, tree)
    return {"offline": to_np(out), "maps": maps_out,
            "online_transfer": to_np(results["online_transfer"]),
            "online_nothing": to_np(results["online_nothing"]), "wall_s": wall, "seeds": seeds}


_OFFLINE_FNS: dict = {}
_ONLINE_COMPILED: dict = {}


def _online_compiled(setup: Setup, keys, batch, mask):
    # Compiled ahead of time (so the timed calls exclude compilation), once per preset and
    # number of seeds.
    cache_key = (setup.preset, keys.shape[0])
    if cache_key not in _ONLINE_COMPILED:
        online = jax.jit(jax.vmap(lambda k, b, m: online_seed(k, setup, b, m)))
        _ONLINE_COMPILED[cache_key] = online.lower(keys, batch, mask).compile()
    return _ONLINE_COMPILED[cache_key]


def _offline_fn(setup: Setup):
    # One function object per preset, so sweep.run's compile cache is reused across calls.
    if setup.preset not in _OFFLINE_FNS:
        _OFFLINE_FNS[setup.preset] = lambda key: offline_seed(key, setup)
    return _OFFLINE_FNS[setup.preset]


def summarise(p: Preset, raw: dict) -> dict:
    """The JSON report of `run`'s per-seed results (layout in `ip_cp_job`)."""
    off = raw["offline"]
    methods = p.methods
    res: dict[str, Any] = {
        "experiment": p.experiment, "source": p.source, "target": "cartpole",
        "n_seeds": int(len(raw["seeds"])), "samples": list(p.sizes), "methods": list(METHODS),
        "preset": {k: (list(v) if isinstance(v, tuple) else v) for k, v in p._asdict().items()},
    }
    na = {} if p.hand_coded else {
        "hand_coded": "no meaningful hand-coded mapping from Mountain Car to Cart-Pole (the car "
                      "must pump energy into an oscillation, the pole must remove it)"}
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
    res["not_applicable"] = na

    # Online learning curves and Taylor & Stone metrics (transfer = from the FTrRBM batch).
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

    res["transfer_metrics"] = {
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
    res["online"] = {
        "samples": clean(x),
        "from_transfer": stat(on_t.mean_steps),
        "from_nothing": stat(on_b.mean_steps),
        "lspi_iterations_from_transfer": stat(on_t.iterations),
        "lspi_iterations_from_nothing": stat(on_b.iterations),
        "seconds_per_round_per_seed": per_round,
        "initial_transferred_samples": p.online_init,
    }
    res["mappings"] = {
        name: {"recon_error": stat(off.recon_error[:, i]), "epochs": stat(off.epochs[:, i]),
               "all_finite": bool(off.finite[:, i].all())}
        for i, name in enumerate(("ftrrbm", "trrbm"))}
    res["source_policy"] = {"mean_reward_of_greedy_samples": stat(off.source_reward)}
    res["paper"] = PAPER[p.experiment]
    res["wall_s"] = {k: round(float(v), 3) for k, v in wall.items()}
    res["machine"] = {"devices": [str(d) for d in jax.devices()], "cpu_count": os.cpu_count(),
                      "load_average_1_5_15min_at_end": [round(v, 2) for v in os.getloadavg()],
                      "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return res


_LABELS = {"ftrrbm": "FTrRBM transfer", "random": "random target samples (no transfer)",
           "hand_coded": "hand-coded mapping", "ftrrbm_random_source": "FTrRBM, random source",
           "ftrrbm_shuffled_source": "FTrRBM, shuffled source", "trrbm": "full TrRBM"}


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
            if block is None:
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


def _report(res: dict) -> str:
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


def job(experiment: str, args: argparse.Namespace) -> dict:
    """The `rbmtransfer run ip-cp|mc-cp` job (see `ip_cp_job`)."""
    seeds = 20 if args.seeds is None else args.seeds
    if seeds < 1:
        raise ValueError(f"--seeds must be a positive integer, got {seeds}")
    small = bool(getattr(args, "small", False))
    p = preset(experiment, small=small)
    out_dir = pathlib.Path(args.out or os.path.join("experiments", "results", experiment))
    config = {"experiment": experiment, "small": small, "n_seeds": seeds,
              "n_hidden": p.n_hidden, "n_factors": p.n_factors}
    save = getattr(args, "save", None)
    if save and os.path.exists(save):
        raise ValueError(f"--save {save!r} already exists; choose a new path")
    maps = None
    if getattr(args, "load", None):
        setup = cached_setup(p)  # built outside the trace: its arrays must stay concrete
        shapes = jax.eval_shape(lambda: jax.vmap(lambda k: fit_mappings(k, setup)[0])(
            jax.vmap(jax.random.key)(jnp.arange(seeds, dtype=jnp.uint32))))
        template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
        maps, meta = io.load(args.load, kind="transfer_mappings", like=template)
        got = {k: meta["config"].get(k) for k in config}
        if got != config:
            raise ValueError(f"--load {args.load!r} was saved for {got}, not {config}")
    progress = not (args.quiet or args.json)
    raw = run(p, seeds, progress=progress, maps=maps)
    res = summarise(p, raw)
    out_dir.mkdir(parents=True, exist_ok=True)
    res["plots"] = plot(res, out_dir)
    if save:
        io.save(save, raw["maps"], kind="transfer_mappings", config=config)
        res["saved"] = str(save)
    res["loaded"] = getattr(args, "load", None)
    return write_results(res, out_dir / f"{experiment}.json", _report, args)


def ip_cp_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run ip-cp`: Inverted Pendulum -> Cart-Pole (paper Figure 3) + controls.

    Options: `--seeds` (default 20), `--out` (default experiments/results/ip_cp/), `--json`,
    `--quiet`, `--small` (tiny sizes, a smoke run), `--save PATH.npz` (the fitted FTrRBM and
    TrRBM mappings of every seed), `--load PATH.npz` (reuse them; same --seeds and --small).

    JSON layout: `samples` [n_sizes]; `lspi_iterations`, `control_steps`: method ->
    `{"mean": [n_sizes], "ci95": [n_sizes]}` (95% Student-t half-widths over seeds) or None
    where not applicable (see `not_applicable`); `converged_fraction`: method ->
    `{"mean": [n_sizes]}`; `transition_fidelity`: method -> `{"normalised_error": {"mean",
    "ci95"}, "rmse": {dim: mean}}`; `transfer_metrics` (Taylor & Stone, online LSPI from the
    FTrRBM batch vs from nothing); `online` (the curves); `mappings` (RBM reconstruction
    errors, epochs); `source_policy`; `paper` (the paper's numbers); `wall_s`; `machine`.
    """
    return job("ip_cp", args)


def mc_cp_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run mc-cp`: Mountain Car -> Cart-Pole (paper Figure 4) + controls.

    As `ip_cp_job` (default --out experiments/results/mc_cp/); the hand-coded control is
    reported as not applicable.
    """
    return job("mc_cp", args)
