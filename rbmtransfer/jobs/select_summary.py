"""`run select`'s report: the matrix's per-seed results it is judged by (`load_matrix_steps`),
each target's choices and their worth in hindsight (`summarise_target`, `hindsight`), and
its text."""
from __future__ import annotations

import json
import os

import jax
import numpy as np

from rbmtransfer import guard as _guard
from rbmtransfer.align.search.settings import SearchConfig
from rbmtransfer.jobs.matrix_pairs import PAIRS
from rbmtransfer.jobs.report import fmt, stat

__all__ = ["hindsight", "load_matrix_steps", "report_text", "summarise_target"]


def _source(pair: str) -> str:
    return PAIRS[pair][0]


def _run_matrix(pairs, seeds, small: bool, matrix_dir: str) -> str:
    return (f"rbmtransfer run matrix --pairs {','.join(pairs)} --seeds {len(seeds)} "
            f"--first-seed {seeds[0]}{' --small' if small else ''} --out {matrix_dir}")


def _read_pair(path: str, pairs, seeds, preset, small: bool, matrix_dir: str) -> dict:
    """One pair's matrix result, checked to hold `seeds` at `preset` (ValueError naming
    `--matrix` and the `run matrix` that would make it)."""
    todo = f"run `{_run_matrix(pairs, seeds, small, matrix_dir)}` first"
    if not os.path.exists(path):
        raise ValueError(f"--matrix: {path} not found: select judges its choices by the "
                         f"matrix's per-seed results; {todo}")
    with open(path) as f:
        res = json.load(f)
    want = json.loads(json.dumps(preset._asdict()))
    if res.get("config", {}).get("preset") != want:
        raise ValueError(f"--matrix: {path} was run with the preset "
                         f"{res.get('config', {}).get('preset')}, not {want}"
                         f"{' (--small)' if small else ''}; {todo}")
    missing = [s for s in seeds if str(s) not in res.get("per_seed", {})]
    if missing:
        raise ValueError(f"--matrix: {path} lacks seeds {missing}; {todo}")
    return res


def load_matrix_steps(matrix_dir: str, pairs, seeds, preset, small: bool) -> dict:
    """The matrix's per-seed results of one target's `pairs` at `seeds`: `{"none": [n] the
    random row's control steps, source: [n] its pair's guarded row, "guard_choice": {source:
    [n] int}}` (host side, before any compile)."""
    steps, choice = {}, {}
    for pair in pairs:
        path = os.path.join(matrix_dir, f"matrix_{pair}.json")
        res = _read_pair(path, pairs, seeds, preset, small, matrix_dir)
        per = [res["per_seed"][str(s)] for s in seeds]
        rows = res["rows"]
        col = lambda row: np.array([p[".control_steps"][rows.index(row)] for p in per],
                                   np.float64)
        steps.setdefault("none", col("random"))
        steps[_source(pair)] = col("guarded")
        choice[_source(pair)] = [int(p[".guard.choice"]) for p in per]
    return {**steps, "guard_choice": choice}


def _paired(d: np.ndarray) -> dict:
    """The paired difference's mean, 95% half-width, and interval."""
    s = stat(d)
    ci = s["ci95"] or 0.0
    return {**s, "low": s["mean"] - ci, "high": s["mean"] + ci}


def hindsight(choices: list, steps: dict, options: list, lower_is_better: bool = False
              ) -> dict:
    """What the per-seed `choices` were worth (host side).

    Args:
        choices: [n] per seed, a source name or "none".
        steps: option -> [n] control steps of its transfer ("none": the random row).
        options: the sources and "none".
        lower_is_better: the steps are steps to a goal (`TargetSpec.lower_is_better`).

    Returns:
        dict: every option's and the choice's (each seed's chosen row) control steps and
        paired difference against random (mean, ci95, low, high); `best` (the option with
        the most mean steps, the fewest where lower is better); `best_minus_chosen`
        (paired); `within_best` (the best's interval overlaps the choice's);
        `helping_sources` (interval on the better side of 0); `none_is_right` (no source
        helps) and `chose_none` (seeds that chose "none").

    >>> h = hindsight(["a", "none"], {"none": np.array([1.0, 2.0]), "a": np.array([5.0, 6.0])},
    ...               ["a", "none"])
    >>> h["best"], h["chosen"]["vs_random"]["mean"], h["within_best"]
    ('a', 2.0, True)
    """
    rand = np.asarray(steps["none"], np.float64)
    chosen = np.array([steps[c][i] for i, c in enumerate(choices)], np.float64)
    opts = {o: {"control_steps": stat(steps[o]), "vs_random": _paired(steps[o] - rand)}
            for o in options}
    sign = -1.0 if lower_is_better else 1.0
    best = max(options, key=lambda o: sign * float(np.mean(steps[o])))
    mine = _paired(chosen - rand)
    b = opts[best]["vs_random"]
    side = (lambda v: v["high"] < 0) if lower_is_better else (lambda v: v["low"] > 0)
    helps = [o for o in options if o != _guard.NONE and side(opts[o]["vs_random"])]
    return {"options": opts,
            "chosen": {"control_steps": stat(chosen), "vs_random": mine},
            "best": best, "best_minus_chosen": _paired(np.asarray(steps[best]) - chosen),
            "within_best": bool(b["low"] <= mine["high"] and mine["low"] <= b["high"]),
            "helping_sources": helps, "none_is_right": not helps,
            "chose_none": int(sum(c == _guard.NONE for c in choices))}


def summarise_target(target: str, setups, result, seeds, steps: dict) -> dict:
    """One target's report: per seed the ranking (`guard.rank_records` of its sources'
    records, leaves [n_seeds, n_sources]), its counts, the guard's agreement with the
    matrix's, and the `hindsight` of the choices."""
    sources = [_source(s.name) for s in setups]
    result = jax.tree.map(np.asarray, result)
    rankings = []
    for i in range(len(seeds)):
        recs = {src: jax.tree.map(lambda x: x[i, j], result) for j, src in enumerate(sources)}
        rankings.append(_guard.rank_records(recs, SearchConfig().max_null_ratio,
                                            _guard.GuardConfig().min_gain))
    choices = [r.choice for r in rankings]
    choice_of = np.asarray(result.guard.choice)
    agree = {src: int(np.sum(choice_of[:, j] == np.asarray(steps["guard_choice"][src])))
             for j, src in enumerate(sources)}
    options = sources + [_guard.NONE]
    return {"sources": sources, "pairs": [s.name for s in setups],
            "choice_per_seed": choices,
            "choice_counts": {o: choices.count(o) for o in options},
            "order_per_seed": [list(r.order) for r in rankings],
            "reason_per_seed": [r.reason for r in rankings],
            "kept_per_source": {src: int(sum(r.kept[src] for r in rankings)) for src in sources},
            "search_informative": {src: int(np.sum(result.informative[:, j]))
                                   for j, src in enumerate(sources)},
            "guard_agrees_with_matrix": agree,
            "hindsight": hindsight(choices, steps, options,
                                   setups[0].target_spec.lower_is_better)}


def report_text(res: dict) -> str:
    """The text report (printed unless --quiet or --json)."""
    lines = [f"source selection: {res['n_seeds']} seeds, wall {res['wall_s']['total']:.0f} s; "
             "mean control steps, in brackets the paired difference against random "
             "(mean+-95% CI); * the best in hindsight"]
    for t, r in res["targets"].items():
        h = r["hindsight"]
        def cell(o):
            opt = h["options"][o]
            return (f"{o}{'*' if o == h['best'] else ''} {opt['control_steps']['mean']:.0f} "
                    f"({fmt(opt['vs_random']['mean'], opt['vs_random']['ci95'])})")
        chosen = h["chosen"]
        counts = ", ".join(f"{o} {k}" for o, k in r["choice_counts"].items() if k)
        lines.append(f"{t}: " + "; ".join(cell(o) for o in h["options"]))
        lines.append(f"  chose {counts}: {chosen['control_steps']['mean']:.0f} "
                     f"({fmt(chosen['vs_random']['mean'], chosen['vs_random']['ci95'])}); "
                     f"within the best's interval: {h['within_best']}; no source helps: "
                     f"{h['none_is_right']}")
    lines.append(f"goal (every target within the best): {res['goal_within_best_every_target']}")
    return "\n".join(lines)
