"""The transfer matrix's report: a pair's summary (`summarise_pair`), the success rate on
bimodal targets, the matrix's goals, and its text."""
from __future__ import annotations

import math

import jax
import numpy as np

from rbmtransfer import guard as _guard
from rbmtransfer.guard.describe import NO_END
from rbmtransfer.jobs.matrix_pairs import ROWS, PairSetup
from rbmtransfer.jobs.matrix_seed import SeedResult
from rbmtransfer.jobs.report import fmt, stat

__all__ = ["better", "goals", "report_text", "success_rate", "summarise_pair", "wilson", "worse"]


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
    lower = bool(setup.target_spec.lower_is_better)
    diff = {}
    for i, m in enumerate(rows):
        if m == "random":
            continue
        d = stat(steps[:, i] - rand)
        lo, hi = d["mean"] - (d["ci95"] or 0.0), d["mean"] + (d["ci95"] or 0.0)
        below, above = bool(hi < 0), bool(lo > 0)
        diff[m] = {**d, "low": lo, "high": hi,
                   "significantly_below_random": below,
                   "significantly_above_random": above,
                   "significantly_worse_than_random": above if lower else below,
                   "significantly_better_than_random": below if lower else above}
    choices = np.asarray(r.guard.choice)
    seeds_describe = [_guard.describe_guard(jax.tree.map(lambda x: x[i], r.guard))
                      for i in range(len(choices))]
    return {
        "source": setup.source_spec.task, "target": setup.target_spec.label,
        "bimodal": bool(setup.target_spec.bimodal), "lower_is_better": lower,
        "cap": setup.preset.cap,
        "success_rate": {m: success_rate(steps[:, i], setup.preset.cap)
                         for i, m in enumerate(rows)},
        "n_samples": setup.size(setup.target_spec.n_samples), "rows": list(rows),
        "control_steps": {m: stat(steps[:, i]) for i, m in enumerate(rows)},
        "paired_difference_vs_random": diff,
        "per_seed_control_steps": {m: np.round(steps[:, i], 1).tolist()
                                   for i, m in enumerate(rows)},
        "guard_choice": {c: int(np.sum(choices == k)) for k, c in enumerate(_guard.CANDIDATES)},
        "guard_choice_per_seed": [_guard.CANDIDATES[int(c)] for c in choices],
        "guard_rule_per_seed": [_guard.RULES[int(x)] for x in np.asarray(r.guard.rule)],
        "guard_describe_per_seed": seeds_describe,
        "search_informative": int(np.sum(np.asarray(r.informative))),
        "search_ratio": stat(np.asarray(r.ratio)),
        "guarded_terminal_fraction": stat(np.asarray(r.guarded_terminal_fraction)),
        "source_reward": stat(np.asarray(r.source_reward)),
        "lspi_not_converged": {m: int(np.sum(~np.asarray(r.converged)[:, i]))
                               for i, m in enumerate(rows)},
    }


# The words `describe_guard` must never use together: keeping a set it says cannot teach.
# Records written before `NO_END` named terminal states say "a failure" instead.
_KEPT = "kept"
_NO_END = (f"it {NO_END}", "it never shows the learner a failure")


def worse(d: dict) -> bool:
    """A paired difference (`summarise_pair`'s) is significantly worse than random (a summary
    written before targets where fewer steps are better counts below random as worse)."""
    return d.get("significantly_worse_than_random", d["significantly_below_random"])


def better(d: dict) -> bool:
    """The paired difference is significantly better than random (as `worse`)."""
    return d.get("significantly_better_than_random", d["significantly_above_random"])


def goals(pairs: dict) -> dict:
    """The matrix's goals, checked on its summaries (a goal whose pairs did not run: None).
    Better and worse read each target's direction (`TargetSpec.lower_is_better`).

    - `no_negative_transfer`: no pair's guarded interval lies wholly on the worse side of 0;
    - `never_hurts`: per pair, the guarded mean is within 10% of random's (at least 90% of
      its steps balanced; on a steps-to-goal target at most 110% of its steps) or its paired
      interval lies on the better side of 0;
    - `gains_kept`: IP->CP and IP->CP-gym guarded at least 80% of hand-coded, above random;
    - `guard_earns_its_place`: the pairs where the unguarded search is significantly worse
      than random and the guarded one is not;
    - `success_rate_kept`: per bimodal pair, guarded seeds at the cap >= random's;
    - `describe_consistent`: no seed's description says "kept" with "it never shows the
      learner a terminal state" (`guard.describe.NO_END`).
    """
    d = lambda p, m: pairs[p]["paired_difference_vs_random"].get(m)
    no_negative = not any(worse(d(p, "guarded")) for p in pairs)

    def never_hurts(p):
        g, rand = (pairs[p]["control_steps"][m]["mean"] for m in ("guarded", "random"))
        near = g <= 1.1 * rand if pairs[p].get("lower_is_better") else g >= 0.9 * rand
        return bool(near or better(d(p, "guarded")))

    rate = lambda p, m: pairs[p]["success_rate"][m]["count"]
    words = [w for p in pairs for w in pairs[p].get("guard_describe_per_seed", ())]

    def kept(p):
        if p not in pairs:
            return None
        g, h = pairs[p]["control_steps"]["guarded"]["mean"], pairs[p]["control_steps"]
        return bool(g >= 0.8 * h["hand_coded"]["mean"] and d(p, "guarded")["low"] > 0)

    earns = [p for p in pairs if worse(d(p, "unguarded")) and not worse(d(p, "guarded"))]
    return {"no_negative_transfer": no_negative,
            "never_hurts": {p: never_hurts(p) for p in pairs},
            "gains_kept": {p: kept(p) for p in ("ip-cp", "ip-cpgym")},
            "guard_earns_its_place": earns,
            "success_rate_kept": {p: bool(rate(p, "guarded") >= rate(p, "random"))
                                  for p in pairs if pairs[p].get("bimodal")},
            "describe_consistent": not any(_KEPT in w and any(x in w for x in _NO_END)
                                           for w in words)}


def report_text(res: dict) -> str:
    """The text report of the matrix (printed unless --quiet or --json)."""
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
