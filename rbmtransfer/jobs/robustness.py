"""Paper section 5.3 (Figures 5 and 6): FTrRBM against the sparse-coded inter-task mapping.

Source Inverted Pendulum (`--source ip`) or Mountain Car (`--source mc`), target Cart-Pole.
For every seed (one jittable function of the key, vmapped over seeds by
`rbmtransfer.sweep.run`):

1. `n_source_random` random source triplets (the Figures 3/4 preset: IP 3000, MC 4000) and
   `max(target_counts)` random Cart-Pole triplets; the mapping for `n` target samples learns
   from the first `n` of them (nested sets: 500 is a subset of 1000), with the SAME source
   triplets for every mapping and count (a paired design);
2. for each target count in {1000, 500}: the FTrRBM (the Figures 3/4 preset: IP 80 hidden /
   25 factors, MC 120 / 33) and the sparse-coded mapping
   (`rbmtransfer.baselines.sparse_coded_mapping`, its defaults; a reconstruction of AAMAS 2012,
   see its module doc) fitted on those triplets;
3. the near-optimal source policy by SARSA (`rbmtransfer.rl.sarsa.source_policy`, the
   validated defaults) and `max(sizes)` (10000) source transitions sampled greedily with it;
4. one padded set of 10000 target transitions per method, all labelled with Cart-Pole's own
   reward and termination functions (`rbmtransfer.transfer.transfer`), rows in random order:
   `ftrrbm` and `sparse_coding` (the greedy source samples through each mapping, per target
   count), `random` (random Cart-Pole transitions, no transfer: it does not depend on the
   target count, so the same per-seed values appear under both counts) and, for IP only,
   `hand_coded` (the expert mapping of `rbmtransfer.baselines.hand_coded`, also independent of
   the target count; Mountain Car has no meaningful hand mapping to Cart-Pole);
5. LSPI from zero weights on the first {1000, 2000, ..., 10000} rows of every set
   (`offline.solve_sets`: each count on its own slice, seed by seed), and the control steps of
   its greedy policy: mean balancing steps over `n_eval_starts` Cart-Pole resets, 3000-step
   cap, the same start states for every method of a seed (`offline.control_steps`).

All methods run on the same seeds, so besides each method's mean and 95% interval the report
gives the paired difference FTrRBM - sparse coding per seed (mean and 95% interval).

Cost. The seeds run in chunks, one `sweep.run` call each (vmapped, except LSPI, which
`offline.solve_sets` runs seed by seed, set by set, on each count's own slice), compiled once
for all chunks; the default chunk keeps the estimated peak within half of physical memory
(`SEED_BYTES`), and a seed's result does not depend on the chunking (`sweep.run` keys each
seed by its integer alone). Measured wall times are in the JSON (`wall_s`, with the machine's
load average).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import sweep, tasks, transfer
from rbmtransfer.align import paired, refine
from rbmtransfer.baselines.sparse_mapping import sparse_coded_mapping
from rbmtransfer.jobs import checkpoint
from rbmtransfer.jobs import preset as figures_preset
from rbmtransfer.jobs.offline import solve_sets
from rbmtransfer.jobs.progress import ChunkClock, heartbeat
from rbmtransfer.jobs.progress import bar as progress_bar
from rbmtransfer.jobs.report import clean, fmt, read_reference, stat, write_results
from rbmtransfer.rl import sarsa

Array = jax.Array

METHODS = ("ftrrbm", "sparse_coding", "random", "hand_coded", "search", "refined",
           "ftrrbm_paired")
# The methods learnt per target count (the others do not depend on it).
_PER_COUNT = ("ftrrbm", "sparse_coding", "search", "refined", "ftrrbm_paired")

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

_SOURCES = {"ip": "ip_cp", "mc": "mc_cp"}


class Preset(NamedTuple):
    """Sizes of the robustness study for one source (hashable, static under jit).

    Attributes:
        source: "ip" or "mc".
        figures: the Figures 3/4 preset (`rbmtransfer.jobs.preset.Preset`) this study
          reuses: tasks, FTrRBM sizes, random source count, evaluation cap and starts, LSPI and
          RBM caps; its `sizes` are replaced by this study's transferred sample counts.
        target_counts: random target samples each mapping learns from.
        sparse: keyword arguments of `sparse_coded_mapping` (as a tuple of pairs).
        sarsa_episodes: SARSA episodes of the source policy (None: the validated default).
    """
    source: str
    figures: Any
    target_counts: tuple = (1000, 500)
    sparse: tuple = ()
    sarsa_episodes: Any = None

    @property
    def sizes(self) -> tuple:
        return self.figures.sizes

    @property
    def methods(self) -> tuple:
        return tuple(m for m in METHODS if self.figures.hand_coded or m != "hand_coded")

    @property
    def set_names(self) -> tuple:
        """Names of the padded sample sets solved per seed, e.g. "1000/ftrrbm", "random"."""
        names = []
        for n in self.target_counts:
            names += [f"{n}/ftrrbm", f"{n}/sparse_coding"]
        names.append("random")
        if self.figures.hand_coded:
            names.append("hand_coded")
        for n in self.target_counts:
            names += [f"{n}/search", f"{n}/refined", f"{n}/ftrrbm_paired"]
        return tuple(names)


def preset(source: str, small: bool = False) -> Preset:
    """The study's sizes for source "ip" or "mc" (tiny ones with `small`, for smoke tests).

    >>> p = preset("mc")
    >>> p.figures.n_hidden, p.figures.n_factors, p.target_counts, p.sizes[-1]
    (120, 33, (1000, 500), 10000)
    """
    if source not in _SOURCES:
        raise ValueError(f"--source must be 'ip' or 'mc', got {source!r}")
    sizes = tuple(range(1000, 10001, 1000))
    fp = figures_preset.preset(_SOURCES[source], small=small)
    if not small:
        return Preset(source, fp._replace(sizes=sizes))
    # One target count and no GP hyperparameter steps: compile time dominates a smoke run.
    return Preset(source, fp._replace(sizes=(100, 200)), target_counts=(80,),
                  sparse=(("n_atoms", 4), ("n_inducing", 8), ("n_dict_iter", 2),
                          ("n_code_iter", 10), ("n_gp_steps", 0), ("n_gp_opt", 50)),
                  sarsa_episodes=3)


class Setup(NamedTuple):
    """Static objects of the study: the Figures setup (tasks, FTrRBM, hand-coded, basis, LSPI
    config; its `n_target_random` is unused here) and the sparse-coded mapping."""
    preset: Preset
    fig: Any
    sparse: Any


def make_setup(p: Preset) -> Setup:
    """Builds the tasks, mappings and solver settings of a preset (host side, once)."""
    return Setup(p, figures_preset.make_setup(p.figures), sparse_coded_mapping(**dict(p.sparse)))


class SeedResult(NamedTuple):
    """Per-seed results (leading seed axis when swept).

    Attributes:
        control_steps: [n_sets, n_sizes] float32 mean balancing steps (sets: `set_names`).
        iterations: [n_sets, n_sizes] int32 LSPI iterations.
        converged: [n_sets, n_sizes] bool.
        recon_error: [n_counts] best-epoch FTrRBM reconstruction error per target count.
        epochs: [n_counts] int32 FTrRBM epochs trained.
        finite: [n_counts] bool, FTrRBM trained without a non-finite value.
        source_reward: [] mean source reward of the greedy source samples (policy quality).
        search_ratio: [n_counts] the search's score over its null's, per target count.
        search_informative: [n_counts] bool, the search passed its null (else its rows are
          the real target samples).
    """
    control_steps: Array
    iterations: Array
    converged: Array
    recon_error: Array
    epochs: Array
    finite: Array
    source_reward: Array
    search_ratio: Array
    search_informative: Array


def seed_result(key: Array, setup: Setup) -> SeedResult:
    """The whole study for one seed (steps 1-5 of the module doc); jittable, vmappable."""
    p, fig = setup.preset, setup.fig
    fp = p.figures
    n = max(p.sizes)
    tgt, tgtp = fig.target, fig.target_params
    # Ten slots: the slot of each use fixes its random numbers, so the recorded results of
    # the paper's rows reproduce (the learned-correspondence rows took the spare last slot).
    (k_src, k_tgt, k_policy, k_greedy, k_fits, k_random_order, k_random, k_hand, k_solve,
     k_align) = jax.random.split(key, 10)
    src = transfer.random_triplets(k_src, fig.source, fig.source_params, fp.n_source_random)
    tgt_all = transfer.random_triplets(k_tgt, tgt, tgtp, max(p.target_counts))
    # Smoke presets set fewer episodes (the policy is then far from near-optimal).
    policy, weights, _ = sarsa.source_policy(k_policy, fp.source,
                                             num_episodes=p.sarsa_episodes)
    greedy = transfer.policy_transitions(k_greedy, fig.source, fig.source_params, policy,
                                         weights, n)
    greedy_tr = tasks.to_triplets(greedy, fig.source_params)

    sets, recon, epochs, finite = {}, [], [], []
    for i, n_t in enumerate(p.target_counts):
        k_f, k_s, k_fa, k_sa = jax.random.split(jax.random.fold_in(k_fits, i), 4)
        tgt_n = tgt_all[:n_t]
        ftr = fig.ftrrbm.fit(k_f, src, tgt_n)
        sc = setup.sparse.fit(k_s, src, tgt_n)
        sets[f"{n_t}/ftrrbm"] = transfer.transfer(k_fa, fig.ftrrbm, ftr, greedy_tr, tgt, tgtp)
        sets[f"{n_t}/sparse_coding"] = transfer.transfer(k_sa, setup.sparse, sc, greedy_tr,
                                                       tgt, tgtp)
        h = ftr.history
        recon.append(h.recon_error[jnp.maximum(h.best_epoch, 0)])
        epochs.append(h.epochs_run)
        finite.append(h.finite)
    sets["random"] = transfer.shuffle_rows(k_random_order,
                                           tasks.random_transitions(k_random, tgt, tgtp, n))
    if fp.hand_coded:
        state = fig.hand_coded.fit(None, greedy_tr, jnp.zeros((1, 2 * tgt.state_dim + 1)))
        sets["hand_coded"] = transfer.transfer(k_hand, fig.hand_coded, state, greedy_tr, tgt,
                                               tgtp)
    ratio, informative = [], []
    for i, n_t in enumerate(p.target_counts):
        k_s, k_r, k_p, k_a = jax.random.split(jax.random.fold_in(k_align, i), 4)
        tgt_n = tgt_all[:n_t]
        aset = fig.align
        st = aset.search.fit(k_s, src, tgt_n)
        st_ref = refine.refine_from_search(k_r, st, src, tgt_n, fig.source, fig.source_params,
                                           tgt, tgtp, aset.refine_settings, aset.model)
        st_pair = paired.train_on_pairs(k_p, aset.paired_rbm, aset.search, st, src, tgt_n)
        for name, mapping, state in (("search", aset.search, st),
                                     ("refined", aset.refined, st_ref),
                                     ("ftrrbm_paired", aset.paired_rbm, st_pair.rbm)):
            sets[f"{n_t}/{name}"] = transfer.transfer(k_a, mapping, state, greedy_tr, tgt, tgtp)
        ratio.append(st.ratio)
        informative.append(st.informative)
    # Stacked in `set_names` order, the order the report reads them in.
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *(sets[m] for m in p.set_names))
    res, steps = solve_sets(k_solve, fig, stacked)
    return SeedResult(control_steps=steps, iterations=res.iterations, converged=res.converged,
                      recon_error=jnp.stack(recon), epochs=jnp.stack(epochs),
                      finite=jnp.stack(finite), source_reward=jnp.mean(greedy.r_t),
                      search_ratio=jnp.stack(ratio), search_informative=jnp.stack(informative))


_SEED_FNS: dict = {}


def _seed_fn(setup: Setup):
    # One function object per preset, so sweep.run's compile cache is reused across calls.
    if setup.preset not in _SEED_FNS:
        _SEED_FNS[setup.preset] = lambda key: seed_result(key, setup)
    return _SEED_FNS[setup.preset]


# Peak resident memory of one seed in a sweep call, at the paper's sizes, with a margin.
# Measured with `/usr/bin/time -v rbmtransfer run robustness --source S --seeds N --quiet`
# (one call, one CPU device): IP 1 / 4 / 8 seeds 1.47 / 1.97 / 2.62 GB (0.16 GB per seed),
# MC 1 / 4 seeds 1.54 / 2.16 GB (0.21 GB per seed); about 1.3 GB does not grow with the
# seeds. The margin (x1.5, rounded up) leaves room for more methods per seed; re-measure
# when the per-seed work grows.
SEED_BYTES = {"ip": 0.25e9, "mc": 0.32e9}
FIXED_BYTES = 2.0e9


def default_chunk(source: str, n_seeds: int | None = None) -> int:
    """Seeds per call whose estimated peak stays within half of physical memory.

    As `figures.default_chunk`, with this study's `SEED_BYTES[source]`.

    >>> default_chunk("ip", 1)
    1
    """
    return sweep.chunk_for_memory(SEED_BYTES[source], fixed_bytes=FIXED_BYTES, n_seeds=n_seeds)


def run(p: Preset, seeds, *, chunk: int | None = None, progress: bool = True,
        on_chunk=None, bar=None) -> dict:
    """Runs the study for `seeds` in chunks of `chunk` seeds (one compiled sweep).

    Each chunk is one call of `rbmtransfer.sweep.run(..., chunk=chunk)` (vmapped, sharded
    over devices); the last chunk is padded by repeating its last seed so every call has the
    same shape (one compile), and the padding is dropped. Results do not depend on `chunk`
    (bit for bit for the same chunk size).

    Args:
        p: the preset.
        seeds: int count or list of int seeds.
        chunk: seeds per sweep call (memory and progress granularity); default all seeds in
          one call.
        progress: tqdm bar on stderr (seeds done / seeds asked), unless `bar` is given.
        on_chunk: optional `on_chunk(block_seeds [k], SeedResult [k, ...], wall_s)` after
          every chunk (`wall_s`: the times so far).
        bar: a tqdm bar to advance by the seeds of every chunk instead of a new one.

    Returns:
        dict with `result` (SeedResult of NumPy arrays `[n_seeds, ...]`), `seeds`, `chunk`,
        `wall_s` (`first_chunk_incl_compile`, `total`) and `chunk_wall_s` (per chunk).
    """
    seeds = np.arange(seeds) if isinstance(seeds, (int, np.integer)) else np.asarray(seeds)
    chunk = len(seeds) if chunk is None else sweep.check_chunk(chunk)
    fn = _seed_fn(make_setup(p))
    own_bar = bar is None
    if own_bar:
        bar = progress_bar(f"robustness {p.source}->cp", len(seeds), progress)
    clock = ChunkClock(len(seeds), chunk, "sweep")

    def finish_chunk(block, out):
        clock.lap()
        if on_chunk is not None:
            on_chunk(block, jax.tree.map(np.asarray, out), dict(clock.wall))
        bar.update(len(block))
        clock.restart()

    with heartbeat(bar, clock.stage):
        result = sweep.run(fn, seeds, chunk=chunk, callback=finish_chunk)
    if own_bar:
        bar.close()
    wall, chunk_wall = clock.stop(), clock.chunk_wall
    return {"result": jax.tree.map(np.asarray, result), "seeds": seeds, "wall_s": wall,
            "chunk_wall_s": chunk_wall, "chunk": chunk}


def summarise(p: Preset, raw: dict) -> dict:
    """The JSON report of `run`'s per-seed results (layout in `robustness_job`)."""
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
    res["wall_s"] = {k: round(float(v), 3) for k, v in raw["wall_s"].items()}
    res["machine"] = {"devices": [str(d) for d in jax.devices()], "cpu_count": os.cpu_count(),
                      "load_avg_1min_at_end": round(os.getloadavg()[0], 2),
                      "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                      "seed_chunk": raw["chunk"]}
    return res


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


def _report(res: dict) -> str:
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


def robustness_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run robustness`: paper section 5.3, Figures 5 (IP->CP) and 6 (MC->CP).

    Options: `--source ip|mc` (default ip), `--seeds` (default 20), `--out` (default
    experiments/results/robustness_<source>/), `--json`, `--quiet`, `--small` (tiny sizes, a
    smoke run, not the paper's experiment), `--chunk K` (seeds per compiled call; default
    `default_chunk`), `--resume` (continue from `robustness_<source>.partial.json`, written
    after every chunk, or add seeds to a finished result; as `figures.ip_cp_job`),
    `--compare REFERENCE.json` (as `figures.ip_cp_job`).

    JSON layout: `samples` [n_sizes] (transferred sample counts); `target_counts`;
    `control_steps` and `lspi_iterations`: "<source>/<n_target>/<method>" ->
    `{"mean": [n_sizes], "ci95": [n_sizes]}` (95% Student-t half-widths over seeds; methods
    `ftrrbm`, `sparse_coding`, `random`, and `hand_coded` for ip; `random`/`hand_coded` do not
    depend on the target count and repeat the same values, see `shared_across_target_counts`);
    `paired_difference_ftrrbm_minus_sparse`: "<source>/<n_target>" -> {"mean", "ci95"} of the
    per-seed difference; `ftrrbm_training`; `source_policy`; `paper`; `wall_s` (summed over
    resumed runs); `machine`; `environment` (as `figures.ip_cp_job`); `plots`; `json`;
    `config`, `chunk`, `partial` (false), `dtypes` and `per_seed` (the raw per-seed results;
    `rbmtransfer.jobs.checkpoint`).
    """
    source = getattr(args, "source", None) or "ip"
    if source not in _SOURCES:
        raise ValueError(f"--source must be 'ip' or 'mc', got {source!r}")
    if args.seeds is not None and args.seeds < 1:
        raise ValueError(f"--seeds must be a positive integer, got {args.seeds}")
    for opt in ("save", "load"):
        if getattr(args, opt, None):
            raise ValueError(f"--{opt} is not supported by the robustness job")
    reference = read_reference(args, f"robustness_{source}")  # --compare, before any work
    small = bool(getattr(args, "small", False))
    p = preset(source, small=small)
    out_dir = pathlib.Path(args.out or os.path.join("experiments", "results",
                                                    f"robustness_{source}"))
    plan = checkpoint.plan(
        out_dir / f"robustness_{source}.json",
        {"experiment": f"robustness_{source}", "small": small, "preset": p._asdict()},
        seeds=args.seeds, default_seeds=20, chunk=getattr(args, "chunk", None),
        default_chunk=lambda n: default_chunk(source, n),
        resume=bool(getattr(args, "resume", False)))
    todo = checkpoint.todo(plan)
    n_before = len(plan.seeds) - len(todo)
    bar = checkpoint.progress_bar(f"robustness {source}->cp", plan,
                                  enabled=not (args.quiet or args.json))
    wall = {}
    if len(todo):
        wall = run(p, todo, chunk=plan.chunk, bar=bar,
                   on_chunk=lambda block, r, w: checkpoint.record(plan, block, r, w))["wall_s"]
    bar.close()
    raw = {"result": checkpoint.results(plan, SeedResult(*SeedResult._fields)),
           "seeds": plan.seeds, "chunk": plan.chunk,
           "wall_s": checkpoint.add_wall(plan.wall_s, wall)}
    res = summarise(p, raw)
    res["small"] = small
    res["seeds_from_an_earlier_run"] = n_before
    out_dir.mkdir(parents=True, exist_ok=True)
    res["plots"] = plot(res, out_dir)
    return write_results(res, plan.path, _report, args, plan=plan, reference=reference)
