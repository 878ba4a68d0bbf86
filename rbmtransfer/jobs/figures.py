"""Paper Figures 3 and 4 as CLI jobs: IP -> CP and MC -> CP transfer with LSPI, and controls.

`rbmtransfer run ip-cp|mc-cp` runs, for every seed, the offline experiment
(`rbmtransfer.jobs.offline`: mappings, transferred sets per method, LSPI on each,
transition fidelity) and then online LSPI in the real target task from the first
`online_init` FTrRBM-transferred samples versus from nothing
(`rbmtransfer.jobs.online`): learning curves of control steps against real target
samples used, the wall time per round, and Taylor & Stone's transfer metrics on them. Sizes
are in `rbmtransfer.jobs.preset`; this module sweeps the seeds, summarises them into
the JSON report and draws the plots.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime, io, metrics, sweep
from rbmtransfer.jobs import aligned, checkpoint
from rbmtransfer.jobs.offline import (
    Mappings,
    OfflineResult,
    control_steps,
    data_stage,
    fit_mappings,
    fit_stage,
    offline_seed,
    results_stage,
    sets_stage,
    solve_sets,
    source_policy,
    transfer_sets,
)
from rbmtransfer.jobs.online import online_seed
from rbmtransfer.jobs.preset import (
    METHODS,
    PAPER,
    Preset,
    Setup,
    cached_setup,
    make_setup,
    preset,
)
from rbmtransfer.jobs.progress import ChunkClock, heartbeat
from rbmtransfer.jobs.progress import bar as progress_bar
from rbmtransfer.jobs.report import clean, fmt, read_reference, stat, write_results
from rbmtransfer.rl.online import OnlineLSPIResult

# Re-exported: the experiment's pieces stay reachable from the job module.
__all__ = [
    "FIXED_BYTES", "METHODS", "PAPER", "RESULT_LIKE", "SEED_BYTES", "Mappings", "OfflineResult",
    "Preset", "Setup", "cached_setup", "control_steps", "default_chunk", "fit_mappings",
    "ip_cp_job", "job", "make_setup", "mc_cp_job", "offline_seed", "online_seed", "plot",
    "preset", "run", "solve_sets", "source_policy", "stage_fns", "summarise", "transfer_sets",
    "write_results",
]


# Peak resident memory of one seed in a sweep call, at the paper's sizes, with a margin.
# Measured with `/usr/bin/time -v rbmtransfer run <job> --seeds N --quiet` (one call, one
# CPU device), 1 vs 4 seeds: IP->CP 1.57 -> 2.25 GB (0.23 GB per seed; the 2/8/20-
# seed runs gave about 0.25), MC->CP 1.58 -> 2.73 GB (0.38 GB per seed); about 1.3 GB does not
# grow with the seeds (imports, compiled programs, the setup). The margin (x1.5, rounded up)
# leaves room for more methods per seed; re-measure when the per-seed work grows a lot.
SEED_BYTES = {"ip_cp": 0.40e9, "mc_cp": 0.60e9}
FIXED_BYTES = 2.0e9


def default_chunk(experiment: str, n_seeds: int | None = None) -> int:
    """Seeds per call whose estimated peak stays within half of physical memory.

    `sweep.chunk_for_memory(SEED_BYTES[experiment], fixed_bytes=FIXED_BYTES)`, evened out
    over `n_seeds` when given (20 seeds at a limit of 18 run as 2 x 10).

    >>> default_chunk("ip_cp", 1)
    1
    """
    return sweep.chunk_for_memory(SEED_BYTES[experiment], fixed_bytes=FIXED_BYTES,
                                  n_seeds=n_seeds)


def _pad(x, n: int):
    """Pads the leading axis of `x` to `n` rows by repeating its last row."""
    x = np.asarray(x)
    return x if len(x) == n else np.concatenate([x, np.repeat(x[-1:], n - len(x), axis=0)])


# The per-seed results a run keeps (and a partial file stores): the online learners' final
# weights are left out (not reported, 2 x 246 floats a seed).
RESULT_LIKE = {"offline": OfflineResult(*OfflineResult._fields),
               "diagnostics": aligned.AlignDiagnostics(*aligned.AlignDiagnostics._fields),
               "online_transfer": OnlineLSPIResult(None, *OnlineLSPIResult._fields[1:]),
               "online_nothing": OnlineLSPIResult(None, *OnlineLSPIResult._fields[1:])}


def run(p: Preset, seeds, *, progress: bool = True, maps: Mappings | None = None,
        chunk: int | None = None, on_chunk: Callable | None = None, bar=None) -> dict:
    """Runs the experiment for `seeds` in chunks and returns per-seed NumPy results and timings.

    Per chunk of `chunk` seeds: the offline experiment, one `rbmtransfer.sweep.run` call
    per stage (`stage_fns`: vmapped over seeds, sharded over devices; with `maps`, loaded,
    leaves `[n_seeds, ...]`, the random triplets alone instead of the fits), then the
    online curves, two more jitted vmapped calls (from the transferred batch, from
    nothing), compiled once ahead of time and timed apart, so their wall time per round is
    a measurement, not an estimate. Every call has the chunk's shape (the last chunk
    padded), so each program compiles once; a seed's results do not depend on the chunk it
    ran in (bit for bit for the same `chunk`).

    Args:
        p: the preset.
        seeds: int count or list of int seeds.
        progress: show a tqdm bar on stderr (seeds done / seeds asked), unless `bar` is given.
        maps: optional fitted mappings to reuse, one per seed.
        chunk: seeds per call; default all seeds in one call.
        on_chunk: optional `on_chunk(block_seeds [k], results, wall_s)` after every chunk,
            `results` as the returned `offline` / `online_*` entries for the block (a dict
            of the structure `RESULT_LIKE`, leaves `[k, ...]`) and `wall_s` the times so far.
        bar: a tqdm bar to advance by the seeds of every chunk instead of a new one.

    Returns:
        dict with `offline` (OfflineResult of NumPy arrays `[n_seeds, ...]`), `maps`,
        `online_transfer`, `online_nothing` (`OnlineLSPIResult` of NumPy arrays, `weights`
        None), `wall_s` (summed over chunks), `chunk_wall_s` (per chunk), `chunk` and `seeds`.
    """
    seeds = np.arange(seeds) if isinstance(seeds, (int, np.integer)) else np.asarray(seeds)
    seeds = seeds.astype(np.uint32)
    setup = cached_setup(p)
    chunk = len(seeds) if chunk is None else sweep.check_chunk(chunk)
    own_bar = bar is None
    if own_bar:
        bar = progress_bar(p.experiment, len(seeds), progress)
    clock = ChunkClock(len(seeds), chunk, "offline sweep")
    wall = dict.fromkeys(("offline_sweep", "online_compile", "online_transfer",
                          "online_nothing"), 0.0)
    parts = []
    online = [False]  # whether the running chunk is past its offline sweep

    def finish_chunk(block, off):
        # Wait for the chunk's results: JAX dispatches asynchronously, and the offline time
        # would otherwise be counted as the online calls' compile time.
        out, _, batch, diag = jax.block_until_ready(off)
        k = len(block)
        wall["offline_sweep"] += time.perf_counter() - clock.mark
        online[0] = True
        refresh[0]()
        t = time.perf_counter()
        # The online calls take the chunk's shape too (one compile): pad, then drop.
        keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), 1))(
            jnp.asarray(_pad(block, chunk), jnp.uint32))
        batch = jax.tree.map(lambda x: jnp.asarray(_pad(x, chunk)), batch)
        full = jnp.ones((chunk, p.online_init), bool)
        compiled = _online_compiled(setup, keys, batch, full)
        wall["online_compile"] += time.perf_counter() - t
        res = {"offline": jax.tree.map(lambda x: np.asarray(x)[:k], out),
               "diagnostics": jax.tree.map(lambda x: np.asarray(x)[:k], diag)}
        for name, mask in (("online_transfer", full), ("online_nothing", jnp.zeros_like(full))):
            t = time.perf_counter()
            on = jax.block_until_ready(compiled(keys, batch, mask))
            wall[name] += time.perf_counter() - t
            res[name] = jax.tree.map(lambda x: np.asarray(x)[:k], on._replace(weights=None))
        parts.append(res)
        clock.lap()
        online[0] = False
        if on_chunk is not None:
            on_chunk(block, res, {**wall, "total": clock.wall["total"]})
        bar.update(k)
        clock.restart()

    part = [""]  # the offline stage now running

    def stage():  # what the heartbeat shows while a chunk runs
        if online[0]:
            return f"chunk {len(parts) + 1}/{clock.n_chunks}: online curves"
        return clock.stage() + part[0]

    refresh = [lambda: None]  # the heartbeat's, once it runs

    def show(name):
        part[0] = f", {STAGE_NAMES[name]}"
        refresh[0]()  # at once: a compiled stage may end before the next beat

    maps_parts = []
    with heartbeat(bar, stage) as refresh[0]:
        for start in range(0, len(seeds), chunk):
            block = seeds[start:start + chunk]
            block_maps = None if maps is None else jax.tree.map(
                lambda x: x[start:start + chunk], maps)
            off = _offline_chunk(setup, block, chunk, block_maps, show)
            maps_parts.append(jax.tree.map(np.asarray, off[1]))
            finish_chunk(block, off)
    maps_out = jax.tree.map(lambda *xs: np.concatenate(xs), *maps_parts)
    wall["total"] = clock.stop()["total"]
    if own_bar:
        bar.close()
    raw = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    return {**raw, "maps": maps_out, "wall_s": wall, "chunk_wall_s": clock.chunk_wall,
            "chunk": chunk, "seeds": seeds}


_ONLINE_COMPILED: dict = {}
# What the progress bar calls each offline stage.
STAGE_NAMES = {"fit": "fitting the mappings", "data": "drawing the random triplets",
               "sets": "SARSA and the sample sets", "results": "LSPI solves"}
# One function object per preset and stage, so that `sweep.run` reuses its compiled sweeps.
_STAGE_FNS: dict = {}


def _online_compiled(setup: Setup, keys, batch, mask):
    # Compiled ahead of time (so the timed calls exclude compilation), once per preset and
    # number of seeds.
    cache_key = (setup.preset, keys.shape[0])
    if cache_key not in _ONLINE_COMPILED:
        online = _runtime.jit(jax.vmap(lambda k, b, m: online_seed(k, setup, b, m)))
        _ONLINE_COMPILED[cache_key] = online.lower(keys, batch, mask).compile()
    return _ONLINE_COMPILED[cache_key]


def stage_fns(setup: Setup) -> dict:
    """The offline stages of `setup` as per-seed functions of `(key, *per_seed_args)` for
    `sweep.run` (`offline.fit_stage`, `data_stage`, `sets_stage`, `results_stage`), one
    object each per preset: every caller with the same preset and seed count shares their
    compiled sweeps."""
    if setup.preset not in _STAGE_FNS:
        _STAGE_FNS[setup.preset] = {
            "fit": lambda key: fit_stage(key, setup),
            "data": lambda key: data_stage(key, setup),
            "sets": lambda key, maps, src, tgt: sets_stage(key, setup, maps, src, tgt),
            "results": lambda key, hist, st: results_stage(key, setup, hist, st)}
    return _STAGE_FNS[setup.preset]


def _histories(maps: Mappings) -> tuple:
    return maps.ftrrbm.history, maps.trrbm.history


def _offline_chunk(setup: Setup, block: np.ndarray, chunk: int, maps: Mappings | None,
                   show: Callable[[str], None]) -> tuple:
    """`offline_seed` for the seeds `block` (at most `chunk`), one jitted sweep per stage
    (`stage_fns`), each padded to `chunk` seeds; `show(name)` names the stage that runs.

    Each stage compiles on its own: what a test or a `--load` run shares with the job is
    compiled once, and a stage's results do not depend on the split (the README gives
    the check)."""
    fns = stage_fns(setup)

    def run(name, *args):
        show(name)
        return sweep.run(fns[name], block, *args, chunk=chunk)

    if maps is None:
        maps, src, tgt = run("fit")
    else:
        src, tgt = run("data")
    sets = run("sets", maps, src, tgt)
    out, batch = run("results", _histories(maps), sets)
    return out, maps, batch, sets.diagnostics


def _matches_hand_coded(slots, signs, actions) -> np.ndarray:
    """[n_seeds] bool: the correspondence is the hand-coded IP->CP one (theta -> theta,
    theta_dot -> theta_dot, torque -> force of the opposite sign) or its mirror image (both
    signs flipped, force of the same sign)."""
    slots_ok = np.all(slots == np.array([2, 3]), axis=-1)
    plain = np.all(signs > 0, axis=-1) & np.all(actions == np.array([2, 0]), axis=-1)
    mirror = np.all(signs < 0, axis=-1) & np.all(actions == np.array([0, 2]), axis=-1)
    return slots_ok & (plain | mirror)


def align_report(p: Preset, raw: dict) -> dict:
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
    res.update(align_report(p, raw))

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
    if args.seeds is not None and args.seeds < 1:
        raise ValueError(f"--seeds must be a positive integer, got {args.seeds}")
    reference = read_reference(args, experiment)  # --compare: a bad file fails before any work
    small = bool(getattr(args, "small", False))
    resume = bool(getattr(args, "resume", False))
    p = preset(experiment, small=small)
    out_dir = pathlib.Path(args.out or os.path.join("experiments", "results", experiment))
    save = getattr(args, "save", None)
    if save and os.path.exists(save):
        raise ValueError(f"--save {save!r} already exists; choose a new path")
    if save and resume:
        raise ValueError("--save cannot be combined with --resume: the mappings of the seeds "
                         "finished before the interruption are not kept; run without --resume")
    # What a resumed run must match (not the seed count or the chunk).
    run_config = {"experiment": experiment, "small": small, "loaded": getattr(args, "load", None),
                  "preset": {k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in p._asdict().items()}}
    plan = checkpoint.plan(out_dir / f"{experiment}.json", run_config, seeds=args.seeds,
                           default_seeds=20, chunk=getattr(args, "chunk", None),
                           default_chunk=lambda n: default_chunk(experiment, n), resume=resume)
    seeds = len(plan.seeds)
    config = {"experiment": experiment, "small": small, "n_seeds": seeds,
              "n_hidden": p.n_hidden, "n_factors": p.n_factors}
    maps = None
    if getattr(args, "load", None):
        setup = cached_setup(p)  # built outside the trace: its arrays must stay concrete
        shapes = jax.eval_shape(lambda: jax.vmap(lambda k: fit_mappings(k, setup)[0])(
            jax.vmap(jax.random.key)(jnp.arange(seeds, dtype=jnp.uint32))))
        template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
        try:
            maps, meta = io.load(args.load, kind="transfer_mappings", like=template)
        except ValueError as err:  # name the option: the file may hold another seed count
            raise ValueError(f"--load {args.load!r}: {err}") from None
        got = {k: meta["config"].get(k) for k in config}
        if got != config:
            raise ValueError(f"--load {args.load!r} was saved for {got}, not {config}")
    todo = checkpoint.todo(plan)
    n_before = seeds - len(todo)
    bar = checkpoint.progress_bar(p.experiment, plan, enabled=not (args.quiet or args.json))
    wall = {}
    if len(todo):
        new = run(p, todo, maps=None if maps is None else jax.tree.map(lambda x: x[todo], maps),
                  chunk=plan.chunk, bar=bar,
                  on_chunk=lambda block, res, w: checkpoint.record(plan, block, res, w))
        wall = new["wall_s"]
    bar.close()
    raw = {**checkpoint.results(plan, RESULT_LIKE), "seeds": plan.seeds,
           "wall_s": checkpoint.add_wall(plan.wall_s, wall)}
    res = summarise(p, raw)
    res["machine"]["seed_chunk"] = plan.chunk
    res["seeds_from_an_earlier_run"] = n_before
    out_dir.mkdir(parents=True, exist_ok=True)
    res["plots"] = plot(res, out_dir)
    if save:
        io.save(save, new["maps"], kind="transfer_mappings", config=config)
        res["saved"] = str(save)
    res["loaded"] = getattr(args, "load", None)
    return write_results(res, plan.path, _report, args, plan=plan, reference=reference)


def ip_cp_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run ip-cp`: Inverted Pendulum -> Cart-Pole (paper Figure 3) + controls.

    Options: `--seeds` (default 20), `--out` (default experiments/results/ip_cp/), `--json`,
    `--quiet`, `--small` (tiny sizes, a smoke run), `--save PATH.npz` (the fitted FTrRBM and
    TrRBM mappings of every seed), `--load PATH.npz` (reuse them; same --seeds and --small),
    `--chunk K` (seeds per compiled call; default `default_chunk`: within half of physical
    memory by `SEED_BYTES`), `--resume` (continue from `<out>/ip_cp.partial.json`, written
    after every chunk, or add seeds to a finished `ip_cp.json`; seed count and chunk from the
    file unless given; not with `--save`), `--compare REFERENCE.json` (read first; the run
    ends with whether it agrees with that result as statistics, stored under `comparison`;
    `rbmtransfer.compare`).

    JSON layout: `samples` [n_sizes]; `lspi_iterations`, `control_steps`: method ->
    `{"mean": [n_sizes], "ci95": [n_sizes]}` (95% Student-t half-widths over seeds) or None
    where not applicable (see `not_applicable`); `converged_fraction`: method ->
    `{"mean": [n_sizes]}`; `transition_fidelity`: method -> `{"normalised_error": {"mean",
    "ci95"}, "rmse": {dim: mean}}`; `transfer_metrics` (Taylor & Stone, online LSPI from the
    FTrRBM batch vs from nothing); `online` (the curves); `mappings` (RBM reconstruction
    errors, epochs); `source_policy`; `paper` (the paper's numbers); `wall_s` (summed over
    chunks and resumed runs); `machine` (with `seed_chunk`); `environment`
    (`rbmtransfer.environment_info()` of the run that wrote the file; `earlier_environments`
    lists the resumed runs' where they differ); `config`, `chunk`, `partial` (false),
    `dtypes` and `per_seed` (seed -> the raw per-seed results, what `--resume` reads;
    `rbmtransfer.jobs.checkpoint`).
    """
    return job("ip_cp", args)


def mc_cp_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run mc-cp`: Mountain Car -> Cart-Pole (paper Figure 4) + controls.

    As `ip_cp_job` (default --out experiments/results/mc_cp/); the hand-coded control is
    reported as not applicable.
    """
    return job("mc_cp", args)
