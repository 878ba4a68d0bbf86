"""`rbmtransfer run matrix`: the guarded search on every built-in pair of tasks.

Each pair (`PAIRS`) is a source with a validated near-optimal policy and a target with its
validated learner. Per seed (`seed_result`, one jittable function of the key, vmapped over
seeds by `rbmtransfer.sweep.run`):

1. random source and target triplets (the target's drawn from few environments where many
   would stop before the task fails: `TargetSpec.num_envs`), and `n` greedy source triplets
   of the seed's source policy;
2. the search (`align.search_mapping`, default settings, its fallback on) wrapped by the
   guard (`align.guarded_mapping`, default `GuardSettings`), fitted once; the guard's
   target-data fallback is the `random` row's own samples (`target_samples`), so a refusal
   hands LSPI exactly what the no-transfer row gets at the same budget;
3. the sets LSPI learns from, `n` rows each (`ROWS`):
   - `random`: random target samples (no transfer; the baseline every row is paired with);
   - `guarded`: the set the guard keeps (transferred, real target data or model episodes);
   - `unguarded`: the search's transfer with no fallback and no guard;
   - `search_plus_target`: the real target triplets the mapping used, then the search's
     transfer (fallback on, guard off);
   - `hand_coded`: the greedy source triplets through a hand-coded map, where one exists;
4. the target's LSPI on each set and the greedy policy's mean steps from `n_eval_starts`
   real target starts (the same starts for every row of a seed).

Only random target triplets and the fitted target model reach the guard; the real
evaluation judges the rows, never chooses them. Targets whose runs end at the cap or at once
(`TargetSpec.bimodal`, L&P) report the success rate (the share of seeds whose every
evaluation start reaches the cap) beside the mean. Every pair runs as its own resumable sweep
(`<out>/matrix_<pair>.json`, `--chunk`/`--resume` as the other jobs); `<out>/matrix.json`
gathers the summaries and `matrix.png` is the heat map of paired differences against random.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
import pathlib
import sys
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import sweep, tasks, transfer
from rbmtransfer.align import guard as _guard
from rbmtransfer.align.search import SearchSettings, search_mapping
from rbmtransfer.baselines.hand_coded import hand_coded_mapping
from rbmtransfer.jobs import checkpoint
from rbmtransfer.jobs.progress import ChunkClock, heartbeat
from rbmtransfer.jobs.report import fmt, read_reference, stat, write_results
from rbmtransfer.jobs.validate import LP_CONFIG, LP_MAX_LEN
from rbmtransfer.rl import sarsa
from rbmtransfer.rl.basis import cartpole_basis, lp_pendulum_basis
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import LSPIConfig, lspi
from rbmtransfer.rl.policy import greedy_policy

Array = jax.Array

ROWS = ("random", "guarded", "unguarded", "search_plus_target", "hand_coded")
# Seeds per compiled call: a pair's progress is reported (and saved) after each chunk.
DEFAULT_CHUNK = 5


class SourceSpec(NamedTuple):
    """A source task and how its near-optimal policy is learnt.

    Attributes:
        task: `tasks.make` name; preset "paper".
        policy: "sarsa" (`rl.sarsa.source_policy`, validated by `rbmtransfer validate sarsa`)
          or "lspi_random" (LSPI on `lspi_episodes` random episodes, the setting validated by
          `rbmtransfer validate lspi`: about 2850 balancing steps at 1000 episodes).
        n_random: random source triplets the search learns from.
    """
    task: str
    policy: str
    n_random: int
    lspi_episodes: int = 1000


class TargetSpec(NamedTuple):
    """A target task and its validated learner.

    Attributes:
        label: the name in pair names and reports.
        make: `make() -> (task, params)` (host side, once).
        learner: "cartpole" (Cart-Pole's RBF basis, ridge 1e-3, Cholesky, as in `run ip-cp`)
          or "lp" (`validate.LP_CONFIG`: the L&P basis, ridge 1e-8, QR; the default ridge
          leaves 1500 random samples near 50 steps).
        n_samples: samples per row (transferred or random).
        n_random: random target triplets the search and the guard learn from.
        num_envs: environments the random target samples are drawn from (L&P: 16, since
          256 environments of a few steps each stop before the pendulum falls).
        needs: an optional package the target needs (None: none).
        bimodal: its runs end at the cap or within a few steps (L&P), so a mean hides what
          matters: the reports give the success rate (seeds at the cap) beside it.
    """
    label: str
    make: Callable[[], tuple]
    learner: str
    n_samples: int
    n_random: int
    num_envs: int
    needs: str | None = None
    bimodal: bool = False


def _gymnax_cartpole():
    try:
        import gymnax
    except ImportError as err:
        raise ValueError("the pair needs gymnax (pip install 'rbmtransfer[gymnax]'); "
                         "choose other pairs with --pairs") from err
    env, env_params = gymnax.make("CartPole-v1")
    return tasks.from_gymnax(env, env_params, action_values=[-10.0, 10.0])


SOURCES = {
    "ip": SourceSpec("pendulum", "sarsa", 3000),
    "mc": SourceSpec("mountain_car", "sarsa", 4000),
    "lp": SourceSpec("lp_pendulum", "lspi_random", 3000),
}
TARGETS = {
    "cp": TargetSpec("cp", lambda: tasks.make("cartpole"), "cartpole", 5000, 2000, 256),
    "cpgym": TargetSpec("cpgym", lambda: tasks.make("cartpole", "gymnasium"), "cartpole",
                        5000, 2000, 256),
    "gxcp": TargetSpec("gxcp", _gymnax_cartpole, "cartpole", 5000, 2000, 256, "gymnax"),
    "lp": TargetSpec("lp", lambda: tasks.make("lp_pendulum"), "lp", 1500, 1500, 16,
                     bimodal=True),
}
# pair -> (source, target, hand-coded action sign or None). The hand-coded map copies the
# angle and angular velocity and sets the cart at rest; its sign maps an action to the one
# with the same effect on the pole (a pendulum torque raises theta_ddot, an L&P or Cart-Pole
# force lowers it; `baselines.hand_coded`).
PAIRS = {
    "ip-cp": ("ip", "cp", -1.0),
    "mc-cp": ("mc", "cp", None),
    "lp-cp": ("lp", "cp", 1.0),
    "ip-cpgym": ("ip", "cpgym", -1.0),
    "lp-cpgym": ("lp", "cpgym", 1.0),
    "ip-gxcp": ("ip", "gxcp", -1.0),
    "ip-lp": ("ip", "lp", None),
    "mc-lp": ("mc", "lp", None),
}
# The pairs and seeds the guard's settings were chosen on (experiments/dev_guard.py).
DEVELOPMENT = {"pairs": ("ip-cp", "lp-cp", "ip-lp"), "seeds": (500, 501, 502)}


class Preset(NamedTuple):
    """Sizes of the matrix (hashable, static under jit); `small` shrinks them for a smoke run.

    Attributes:
        n_eval_starts: real target starts each greedy policy is evaluated from.
        cap: evaluation step cap.
        lspi_max_iterations: the Cart-Pole learner's LSPI iteration cap (the `run ip-cp`
          experiments'); the L&P learner keeps its validated 20 (`validate.LP_CONFIG`)
          below it.
        scale: sample counts are multiplied by it (1 for the real run).
        sarsa_episodes: SARSA episodes (None: the validated default).
    """
    n_eval_starts: int = 10
    cap: int = 3000
    lspi_max_iterations: int = 40
    scale: float = 1.0
    sarsa_episodes: int | None = None


def scaled(n: int, p: Preset, least: int = 40) -> int:
    """A sample count at the preset's scale (at least `least`)."""
    return max(int(round(n * p.scale)), least)


SMALL = Preset(n_eval_starts=2, cap=100, lspi_max_iterations=4, scale=0.08, sarsa_episodes=3)


def missing_package(pair: str) -> str | None:
    """The package a pair needs and this environment lacks (None: it can run)."""
    needs = TARGETS[PAIRS[pair][1]].needs
    return needs if needs and importlib.util.find_spec(needs) is None else None


def check_pairs(pairs) -> tuple[str, ...]:
    """The asked pairs (None: every pair whose packages are installed), in `PAIRS` order; an
    unknown one names the valid ones."""
    if pairs is None:
        return tuple(p for p in PAIRS if missing_package(p) is None)
    asked = [p.strip() for p in (pairs.split(",") if isinstance(pairs, str) else pairs)]
    unknown = [p for p in asked if p not in PAIRS]
    if unknown or not asked:
        raise ValueError(f"--pairs: unknown pair(s) {unknown or asked}; valid pairs: "
                         f"{', '.join(PAIRS)}")
    return tuple(p for p in PAIRS if p in asked)


class PairSetup(NamedTuple):
    """The static objects of one pair (host side, once; keys the compile cache)."""
    pair: str
    preset: Preset
    source_spec: SourceSpec
    target_spec: TargetSpec
    source: Any
    source_params: Any
    target: Any
    target_params: Any
    basis: Any
    lspi_config: LSPIConfig
    guarded: _guard.GuardedMapping
    unguarded: Any
    search: Any
    hand_coded: Any
    rows: tuple

    def size(self, n: int) -> int:
        return scaled(n, self.preset)


def _learner(kind: str, p: Preset) -> tuple[Any, LSPIConfig]:
    """(basis, config) of a validated learner, its iterations capped by the preset."""
    if kind == "lp":
        cap = min(LP_CONFIG.max_iterations, p.lspi_max_iterations)
        return lp_pendulum_basis(), LP_CONFIG._replace(max_iterations=cap)
    return cartpole_basis(), LSPIConfig(gamma=0.95, max_iterations=p.lspi_max_iterations,
                                        solver="cholesky")


def make_pair_setup(pair: str, p: Preset = Preset()) -> PairSetup:
    """Builds a pair's tasks, learner and mappings (host side)."""
    s_name, t_name, sign = PAIRS[pair]
    sspec, tspec = SOURCES[s_name], TARGETS[t_name]
    source, sp = tasks.make(sspec.task)
    target, tp = tspec.make()
    basis, config = _learner(tspec.learner, p)
    search = search_mapping(source, sp, target, tp, SearchSettings())
    unguarded = search_mapping(source, sp, target, tp, SearchSettings(fallback="off"),
                               name="unguarded")
    # The guard solves on at most n_solve rows of a set (fewer when the set is smaller).
    guarded = _guard.guarded_mapping(search, target, tp, _guard.GuardLearner(basis, config),
                                     _guard.GuardSettings())
    hand = None if sign is None else hand_coded_mapping(action_sign=sign)
    rows = tuple(r for r in ROWS if r != "hand_coded" or hand is not None)
    return PairSetup(pair, p, sspec, tspec, source, sp, target, tp, basis, config, guarded,
                     unguarded, search, hand, rows)


class SeedResult(NamedTuple):
    """One seed of one pair (leading seed axis when swept).

    Attributes:
        control_steps: [n_rows] float32 mean steps of each row's greedy policy.
        converged: [n_rows] bool, LSPI converged.
        iterations: [n_rows] int32 LSPI iterations.
        guard: the guard's `GuardDecision`.
        informative: [] bool, the search's own verdict.
        ratio: [] the search's score over its null.
        source_reward: [] mean reward of the greedy source samples (policy quality).
        guarded_terminal_fraction: [] share of terminal rows in the guarded set.
    """
    control_steps: Array
    converged: Array
    iterations: Array
    guard: _guard.GuardDecision
    informative: Array
    ratio: Array
    source_reward: Array
    guarded_terminal_fraction: Array


def source_policy(key: Array, setup: PairSetup):
    """`(policy, weights)`: the source's near-optimal policy for this seed (`SourceSpec`)."""
    spec, p = setup.source_spec, setup.preset
    if spec.policy == "sarsa":
        policy, weights, _ = sarsa.source_policy(key, spec.task, num_episodes=p.sarsa_episodes)
        return policy, weights
    basis, config = _learner("lp", p)
    n_episodes = scaled(spec.lspi_episodes, p, least=10)
    tr, mask = tasks.random_episodes(key, setup.source, setup.source_params, n_episodes,
                                     LP_MAX_LEN)
    na = int(setup.source_params.action_values.shape[0])
    return greedy_policy(basis, na), lspi(tr, basis, na, config, mask=mask).weights


def _solve(setup: PairSetup, sets):
    """LSPI on each set (leaves [n_rows, n]), one after the other (seed by seed under a
    vmap, as `offline.solve_sets` solves: a batched loop runs as long as its slowest seed)."""
    na = int(setup.target_params.action_values.shape[0])

    @jax.custom_batching.sequential_vmap
    def solve(sets):
        return jax.lax.map(lambda tr: lspi(tr, setup.basis, na, setup.lspi_config), sets)
    return solve(sets)


def seed_result(key: Array, setup: PairSetup) -> SeedResult:
    """The matrix's rows for one seed of one pair (module docstring); jittable."""
    (k_src, k_tgt, k_pol, k_greedy, k_fit, k_apply, k_rand, k_order, k_hand,
     k_eval) = jax.random.split(key, 10)
    tspec = setup.target_spec
    S, sp, T, tp = setup.source, setup.source_params, setup.target, setup.target_params
    n = setup.size(tspec.n_samples)
    src = transfer.random_triplets(k_src, S, sp, setup.size(setup.source_spec.n_random))
    tgt = tasks.to_triplets(tasks.random_transitions(
        k_tgt, T, tp, setup.size(tspec.n_random), num_envs=tspec.num_envs), tp)
    policy = source_policy(k_pol, setup)
    greedy = transfer.policy_transitions(k_greedy, S, sp, *policy, n)
    greedy_tr = tasks.to_triplets(greedy, sp)

    random = transfer.shuffle_rows(k_order, tasks.random_transitions(
        k_rand, T, tp, n, num_envs=tspec.num_envs))
    state = setup.guarded.fit(k_fit, src, tgt)
    # The guard's target-data fallback is the random row itself (n rows: no tiling), so a
    # refusal to target data gives the no-transfer result at the same budget.
    kept, decision = setup.guarded.decide(k_apply, state, greedy_tr,
                                          tasks.to_triplets(random, tp))
    label = lambda x: transfer.label(x, T, tp)
    searched = label(setup.search.apply(k_apply, state.inner, greedy_tr))
    sets = {
        "random": random,
        "guarded": label(kept),
        "unguarded": label(setup.unguarded.apply(k_apply, state.inner, greedy_tr)),
        "search_plus_target": jax.tree.map(lambda a, b: jnp.concatenate([a, b])[:n],
                                           label(tgt), searched),
    }
    if setup.hand_coded is not None:
        hstate = setup.hand_coded.fit(None, greedy_tr, tgt)
        sets["hand_coded"] = label(setup.hand_coded.apply(k_hand, hstate, greedy_tr))
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *[sets[r] for r in setup.rows])
    res = _solve(setup, stacked)
    na = int(tp.action_values.shape[0])
    p = setup.preset
    steps = jax.vmap(lambda w: jnp.mean(evaluate(
        k_eval, T, tp, greedy_policy(setup.basis, na), w, p.n_eval_starts,
        cap=p.cap).steps.astype(jnp.float32)))(res.weights)
    return SeedResult(
        control_steps=steps, converged=res.converged, iterations=res.iterations,
        guard=decision, informative=state.inner.informative, ratio=state.inner.ratio,
        source_reward=jnp.mean(greedy.r_t),
        guarded_terminal_fraction=jnp.mean(sets["guarded"].terminated_t.astype(jnp.float32)))


_SEED_FNS: dict = {}


def _seed_fn(setup: PairSetup):
    # One function object per pair and preset, so sweep.run's compile cache is reused.
    k = (setup.pair, setup.preset)
    if k not in _SEED_FNS:
        _SEED_FNS[k] = lambda key: seed_result(key, setup)
    return _SEED_FNS[k]


def run_pair(setup: PairSetup, seeds, *, chunk: int, bar, on_chunk=None, label: str = "") -> dict:
    """Sweeps `seed_result` of one pair over `seeds` in chunks, reporting each chunk.

    Returns:
        dict with `result` (SeedResult of NumPy arrays `[n_seeds, ...]`) and `wall_s`
        (`first_chunk_incl_compile`, `total`).
    """
    seeds = np.asarray(seeds)
    fn = _seed_fn(setup)
    clock = ChunkClock(len(seeds), chunk, "sweep", label)

    def finish_chunk(block, out):
        took = clock.lap()
        if on_chunk is not None:
            on_chunk(block, jax.tree.map(np.asarray, out), dict(clock.wall))
        bar.update(len(block))
        if not getattr(bar, "disable", False):  # --quiet and --json print nothing
            bar.write(f"{label}{len(block)} seeds in {took:.0f} s", file=sys.stderr)
        clock.restart()

    with heartbeat(bar, clock.stage):
        result = sweep.run(fn, seeds, chunk=chunk, callback=finish_chunk)
    return {"result": jax.tree.map(np.asarray, result), "wall_s": clock.stop()}


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score 95% interval of a binomial share `k / n` (n >= 1).

    >>> [round(x, 3) for x in wilson(12, 20)]
    [0.387, 0.781]
    """
    p, z2 = k / n, z * z
    mid = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(mid - half, 0.0), min(mid + half, 1.0)


def success_rate(steps: np.ndarray, cap: float) -> dict:
    """The share of seeds at the cap, from per-seed mean control steps `steps` [n_seeds].

    A seed's steps are the mean over its evaluation starts of steps capped at `cap`, so it
    reaches the cap only when every start balanced to the cap (mean >= cap; the 1e-3 allows
    for a float32 mean of equal integers).

    >>> success_rate(np.array([3000.0, 2999.0, 6.0, 3000.0]), 3000)["count"]
    2
    """
    steps = np.asarray(steps, np.float64)
    k, n = int(np.sum(steps >= cap - 1e-3)), int(steps.size)
    lo, hi = wilson(k, n)
    return {"rate": k / n, "count": k, "n": n, "low": lo, "high": hi}


def summarise_pair(setup: PairSetup, r: SeedResult) -> dict:
    """A pair's report: per-row statistics, paired differences against random, the guard,
    and per row the success rate (`success_rate`; `bimodal`: the reports show it)."""
    steps = np.asarray(r.control_steps, np.float64)
    rows = setup.rows
    rand = steps[:, rows.index("random")]
    diff = {}
    for i, m in enumerate(rows):
        if m == "random":
            continue
        d = stat(steps[:, i] - rand)
        lo, hi = d["mean"] - (d["ci95"] or 0.0), d["mean"] + (d["ci95"] or 0.0)
        diff[m] = {**d, "low": lo, "high": hi,
                   "significantly_below_random": bool(hi < 0),
                   "significantly_above_random": bool(lo > 0)}
    choices = np.asarray(r.guard.choice)
    seeds_describe = [_guard.describe_guard(jax.tree.map(lambda x: x[i], r.guard))
                      for i in range(len(choices))]
    return {
        "source": setup.source_spec.task, "target": setup.target_spec.label,
        "bimodal": bool(setup.target_spec.bimodal), "cap": setup.preset.cap,
        "success_rate": {m: success_rate(steps[:, i], setup.preset.cap)
                         for i, m in enumerate(rows)},
        "n_samples": setup.size(setup.target_spec.n_samples), "rows": list(rows),
        "control_steps": {m: stat(steps[:, i]) for i, m in enumerate(rows)},
        "paired_difference_vs_random": diff,
        "per_seed_control_steps": {m: np.round(steps[:, i], 1).tolist()
                                   for i, m in enumerate(rows)},
        "guard_choice": {c: int(np.sum(choices == k)) for k, c in enumerate(_guard.CANDIDATES)},
        "guard_choice_per_seed": [_guard.CANDIDATES[int(c)] for c in choices],
        "guard_rule_per_seed": ["teaching" if int(x) else "model_returns"
                                for x in np.asarray(r.guard.rule)],
        "guard_describe_per_seed": seeds_describe,
        "search_informative": int(np.sum(np.asarray(r.informative))),
        "search_ratio": stat(np.asarray(r.ratio)),
        "guarded_terminal_fraction": stat(np.asarray(r.guarded_terminal_fraction)),
        "source_reward": stat(np.asarray(r.source_reward)),
        "lspi_not_converged": {m: int(np.sum(~np.asarray(r.converged)[:, i]))
                               for i, m in enumerate(rows)},
    }


# The words `describe_guard` must never use together (issue 44): keeping a set it says
# cannot teach.
_CONTRADICTION = ("kept", "it never shows the learner a failure")


def goals(pairs: dict) -> dict:
    """The matrix's goals, checked on its summaries (a goal whose pairs did not run: None).

    - `no_negative_transfer`: every pair's guarded interval reaches 0 or lies above it;
    - `never_hurts`: per pair, the guarded mean is at least 90% of random's or its paired
      interval lies above 0;
    - `gains_kept`: IP->CP and IP->CP-gym guarded at least 80% of hand-coded, above random;
    - `guard_earns_its_place`: the pairs where the unguarded search is significantly below
      random and the guarded one is not;
    - `success_rate_kept`: per bimodal pair, guarded seeds at the cap >= random's;
    - `describe_consistent`: no seed's description says "kept" with "it never shows the
      learner a failure".
    """
    d = lambda p, m: pairs[p]["paired_difference_vs_random"].get(m)
    no_negative = all(d(p, "guarded")["high"] >= 0 for p in pairs)

    def never_hurts(p):
        steps = pairs[p]["control_steps"]
        return bool(steps["guarded"]["mean"] >= 0.9 * steps["random"]["mean"]
                    or d(p, "guarded")["low"] > 0)

    rate = lambda p, m: pairs[p]["success_rate"][m]["count"]
    words = [w for p in pairs for w in pairs[p].get("guard_describe_per_seed", ())]

    def kept(p):
        if p not in pairs:
            return None
        g, h = pairs[p]["control_steps"]["guarded"]["mean"], pairs[p]["control_steps"]
        return bool(g >= 0.8 * h["hand_coded"]["mean"] and d(p, "guarded")["low"] > 0)

    earns = [p for p in pairs if d(p, "unguarded")["significantly_below_random"]
             and d(p, "guarded")["high"] >= 0]
    return {"no_negative_transfer": no_negative,
            "never_hurts": {p: never_hurts(p) for p in pairs},
            "gains_kept": {p: kept(p) for p in ("ip-cp", "ip-cpgym")},
            "guard_earns_its_place": earns,
            "success_rate_kept": {p: bool(rate(p, "guarded") >= rate(p, "random"))
                                  for p in pairs if pairs[p].get("bimodal")},
            "describe_consistent": not any(all(x in w for x in _CONTRADICTION)
                                           for w in words)}


_LABELS = {"guarded": "guarded search", "unguarded": "unguarded search",
           "search_plus_target": "search + target data", "hand_coded": "hand-coded map"}


# What the heat map's pair codes stand for (its caption).
_CODES = {"ip": "paper pendulum (SARSA policy)", "mc": "Mountain Car (SARSA policy)",
          "lp": "L&P pendulum (its LSPI policy as a source)", "cp": "paper Cart-Pole",
          "cpgym": "gymnasium's Cart-Pole preset", "gxcp": "gymnax Cart-Pole"}


def plot(res: dict, out_dir: pathlib.Path) -> list[str]:
    """Writes `matrix.png`: pairs by rows, each cell the paired difference against random
    (mean and 95% interval, control steps), coloured by the mean; on bimodal targets (L&P)
    each cell and the random label also give the seeds at the cap. A caption below explains
    the pair codes and the `*`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = list(res["pairs"])
    cols = [m for m in ROWS if m != "random"]
    mean = np.full((len(pairs), len(cols)), np.nan)
    text = [["n/a"] * len(cols) for _ in pairs]
    for i, p in enumerate(pairs):
        for j, m in enumerate(cols):
            d = res["pairs"][p]["paired_difference_vs_random"].get(m)
            if d is not None:
                mean[i, j] = d["mean"]
                star = "*" if d["significantly_below_random"] or d[
                    "significantly_above_random"] else ""
                text[i][j] = f"{d['mean']:+.0f}{star}\n[{d['low']:+.0f}, {d['high']:+.0f}]"
                rate = res["pairs"][p].get("success_rate", {}).get(m)
                if res["pairs"][p].get("bimodal") and rate is not None:
                    text[i][j] += f"\n({rate['count']}/{rate['n']} at cap)"
    lim = max(np.nanmax(np.abs(mean)), 1.0) if np.isfinite(mean).any() else 1.0
    fig, ax = plt.subplots(figsize=(2.0 * len(cols) + 2.5, 0.8 * len(pairs) + 2.6))
    cmap = plt.get_cmap("RdBu").with_extremes(bad="0.85")
    im = ax.imshow(np.ma.masked_invalid(mean), cmap=cmap, vmin=-lim, vmax=lim, aspect="auto")
    for i in range(len(pairs)):
        for j in range(len(cols)):
            dark = np.isfinite(mean[i, j]) and abs(mean[i, j]) > 0.6 * lim
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=7.5,
                    color="white" if dark else "black")
    def ylabel(p):
        r = res["pairs"][p]
        label = f"{p} (random {r['control_steps']['random']['mean']:.0f}"
        if r.get("bimodal"):
            sr = r["success_rate"]["random"]
            label += f",\n{sr['count']}/{sr['n']} at cap"
        return label + ")"

    ax.set_yticks(range(len(pairs)), [ylabel(p) for p in pairs])
    ax.set_xticks(range(len(cols)), [_LABELS[m] for m in cols], fontsize=8)
    fig.colorbar(im, ax=ax, label="steps minus random")
    seeds = res.get("seeds")
    which = f" ({seeds[0]}-{seeds[-1]})" if seeds else ""
    ax.set_title(f"Transfer matrix: paired difference against random target samples\n"
                 f"{res['n_seeds']} seeds{which}, 95% interval in brackets, * significant",
                 fontsize=9)
    used = sorted({c for p in pairs for c in p.split("-")}, key=list(_CODES).index)
    cap = res.get("preset", {}).get("cap", "the cap")
    caption = ("Pairs: source-target; " + "; ".join(f"{c} = {_CODES[c]}" for c in used)
               + ".\n* the paired 95% interval excludes 0 (significantly above or below "
               "random). Cells: guarded etc. minus random, control steps, [95% interval]"
               + (f";\non L&P targets (bimodal) also the seeds whose every start reached the "
                  f"cap of {cap} steps." if any(res["pairs"][p].get("bimodal") for p in pairs)
                  else "."))
    fig.text(0.01, 0.01, caption, fontsize=7, ha="left", va="bottom", wrap=True)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    path = out_dir / "matrix.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [str(path)]


def _report(res: dict) -> str:
    cols = [m for m in ROWS if m != "random"]
    lines = [f"transfer matrix: {res['n_seeds']} seeds, wall {res['wall_s']['total']:.0f} s",
             "mean control steps; in brackets the paired difference against random samples "
             "(mean+-95% CI)",
             "pair".ljust(10) + "random".rjust(14) + "".join(f"{m:>26}" for m in cols)
             + "  guard kept"]
    for p, r in res["pairs"].items():
        cells = []
        for m in cols:
            d = r["paired_difference_vs_random"].get(m)
            cells.append("n/a" if d is None else
                         f"{r['control_steps'][m]['mean']:.0f} ({fmt(d['mean'], d['ci95'])})")
        rand = r["control_steps"]["random"]
        kept = ", ".join(f"{c} {k}" for c, k in r["guard_choice"].items() if k)
        lines.append(p.ljust(10) + fmt(rand["mean"], rand["ci95"]).rjust(14)
                     + "".join(f"{c:>26}" for c in cells) + f"  {kept}")
        if r.get("bimodal"):  # seeds at the cap, beside the means
            sr = r["success_rate"]
            at = lambda m: "n/a" if m not in sr else f"{sr[m]['count']}/{sr[m]['n']}"
            lines.append("  at cap".ljust(10) + at("random").rjust(14)
                         + "".join(f"{at(m):>26}" for m in cols))
    lines.append(f"goals: {res['goals']}")
    return "\n".join(lines)


# The structure of a `SeedResult` (`checkpoint.stack`'s template).
_LIKE = SeedResult(*SeedResult._fields)._replace(
    guard=_guard.GuardDecision(*_guard.GuardDecision._fields))


def matrix_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer run matrix`: the transfer matrix over `PAIRS` (module docstring).

    Options: `--pairs a,b` (default all; without gymnax installed, all but the gymnax
    pair, which `skipped_pairs` names), `--seeds` (default 20), `--out` (default
    experiments/results/matrix/), `--json`, `--quiet`, `--small` (tiny sizes: a smoke run),
    `--chunk K` (seeds per compiled call, default `DEFAULT_CHUNK`), `--resume` (continue
    each pair from `matrix_<pair>.partial.json`, or add seeds to its finished result; it
    refuses another `--first-seed`), `--first-seed N` (seeds N..N+seeds-1, default 0: seeds
    nobody tuned on, e.g. 1000),
    `--compare REFERENCE.json` (as `figures.ip_cp_job`).

    JSON layout (`matrix.json`): `pairs`: pair -> `summarise_pair`'s report (and the
    `seeds` of its per-seed values); `goals`; `first_seed` and `seeds`;
    `development` (the pairs and seeds the guard was tuned on); `n_seeds`; `preset`;
    `wall_s` (per pair and total); `environment`; `plots`. Each pair's own
    `matrix_<pair>.json` holds its per-seed raw results (`rbmtransfer.jobs.checkpoint`).
    """
    pairs = check_pairs(getattr(args, "pairs", None))
    if args.seeds is not None and args.seeds < 2:
        raise ValueError(f"--seeds must be at least 2 for a paired interval, got {args.seeds}")
    for opt in ("save", "load"):
        if getattr(args, opt, None):
            raise ValueError(f"--{opt} is not supported by the matrix job")
    first = getattr(args, "first_seed", None)
    first = 0 if first is None else first
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise ValueError(f"--first-seed must be an integer >= 0, got {first!r}")
    reference = read_reference(args, "matrix")  # --compare: a bad file fails before any work
    small = bool(getattr(args, "small", False))
    p = SMALL if small else Preset()
    out_dir = pathlib.Path(args.out or os.path.join("experiments", "results", "matrix"))
    show = not (args.quiet or args.json)
    setups = [make_pair_setup(pair, p) for pair in pairs]  # gymnax missing: an error now
    summaries, walls, n_seeds, seeds = {}, {}, 0, []
    t0 = time.perf_counter()
    for i, setup in enumerate(setups):
        plan = checkpoint.plan(
            out_dir / f"matrix_{setup.pair}.json",
            {"experiment": "matrix", "pair": setup.pair, "small": small,
             "preset": p._asdict(), "first_seed": first},
            seeds=args.seeds, default_seeds=20, chunk=getattr(args, "chunk", None),
            default_chunk=DEFAULT_CHUNK, resume=bool(getattr(args, "resume", False)),
            first_seed=first)
        todo = checkpoint.todo(plan)
        bar = checkpoint.progress_bar(f"matrix {setup.pair} ({i + 1}/{len(setups)})", plan,
                                      enabled=show)
        wall = {}
        if len(todo):
            wall = run_pair(setup, todo, chunk=plan.chunk, bar=bar, label=f"{setup.pair}: ",
                            on_chunk=lambda block, r, w: checkpoint.record(plan, block, r, w)
                            )["wall_s"]
        bar.close()
        raw = checkpoint.results(plan, _LIKE)
        summary = summarise_pair(setup, raw)
        summary["wall_s"] = checkpoint.add_wall(plan.wall_s, wall)
        summary["seeds"] = plan.seeds.tolist()  # of per_seed_control_steps (rbmtransfer.compare)
        walls[setup.pair] = summary["wall_s"].get("total", 0.0)
        out_dir.mkdir(parents=True, exist_ok=True)
        checkpoint.write_final(plan, {"pair": setup.pair, **summary})
        summaries[setup.pair] = summary
        n_seeds, seeds = len(plan.seeds), plan.seeds.tolist()
    skipped = {q: f"needs {missing_package(q)}" for q in PAIRS
               if q not in pairs and missing_package(q)}
    res = {"experiment": "matrix", "small": small, "n_seeds": n_seeds, "first_seed": first,
           "seeds": seeds, "preset": p._asdict(),
           "pairs": summaries, "skipped_pairs": skipped, "goals": goals(summaries),
           "development": DEVELOPMENT,
           "wall_s": {"per_pair": walls, "total": sum(walls.values()),
                      "this_run": time.perf_counter() - t0}}
    res["plots"] = plot(res, out_dir)
    return write_results(res, out_dir / "matrix.json", _report, args, reference=reference)
