"""Whether a re-run of an experiment agrees with a committed result, as statistics.

Floats round differently on each CPU, and RL amplifies that, so a re-run elsewhere matches
the committed per-seed values only roughly. `compare_results` tests the agreement cell by
cell; `rbmtransfer compare NEW.json REFERENCE.json` and `rbmtransfer run ... --compare
REFERENCE.json` print its `format_verdict` line (exit status 0 agrees, 1 does not).

Result files understood (`load_result`):

- `run ip-cp`, `run mc-cp`, `run robustness`: `per_seed_values.seeds` and
  `per_seed_values[metric][method]` as [seed][size] lists, sizes in `samples`; metrics
  `control_steps` and `lspi_iterations`. A cell is "metric/method@size".
- `run matrix` (`matrix.json`): `pairs[pair].per_seed_control_steps[row]` per seed; the
  seeds are `pairs[pair].seeds`, else the top-level `seeds`, else 0..n-1 (what
  `checkpoint.plan` runs without a `first_seed`; `matrix_<pair>.json` records them). A cell is
  "control_steps/row@pair". A pair's own `matrix_<pair>.json` reads as a one-pair matrix.
- `run select`, one target's `select_<target>.json`: `per_seed[seed]` holds, per source in
  `sources`, the search's `.score` and `.null_score` and the guard's
  `.guard.model_returns` per candidate. Cells "score/source@target", "null_score/source@target"
  and "model_returns/source.candidate@target". The choices in words are not tested (they
  follow from these values); `select.json`, which holds the summaries only, is refused with
  a pointer to the per-target files.

The rules, per cell present in both files, on the seeds both hold (matched by number):

- the paired differences d = new - ref (a difference within `ROUNDING_RTOL` of the values,
  last-digit rounding, counts as 0): the paired test rejects when the two-sided Student-t
  interval of mean(d) at level `level / cells` (Bonferroni: the family of cells is tested at
  `level`) excludes 0; all-zero differences never reject;
- the two means' 95% intervals, mean +- t_{0.975,n-1} sd/sqrt(n) over the shared seeds,
  overlap: |mean_new - mean_ref| <= ci95_new + ci95_ref. Not "each mean inside the other's
  interval": a seed that RL sent to another outcome (as between CPUs) widens one interval
  only, and that stricter rule called 19 of 170 cells of the committed AMD EPYC re-run of
  `run ip-cp` different, with no paired test rejecting;
- null (NaN) values are left out of a cell's pairs; nulls on different seeds in the two
  files make the cell disagree; a cell with fewer than 2 pairs left is not tested.

A cell agrees when the test does not reject and the means lie within the intervals; the
files agree when every tested cell does. Cells and seeds in only one file are reported.
"""
from __future__ import annotations

import argparse
import json
import math
import os
from typing import Any

import numpy as np

from rbmtransfer.guard.settings import CANDIDATES
from rbmtransfer.stats import t_cdf, t_quantile

__all__ = ["ROUNDING_RTOL", "compare_job", "compare_results", "experiment_of", "format_verdict",
           "load_result", "small_of", "t_cdf", "t_quantile"]

# Paired differences this small relative to the values are float rounding, not an outcome:
# about 8 float32 ulps (the per-seed values are float32 results written as doubles).
ROUNDING_RTOL = 1e-6
_METRICS = ("control_steps", "lspi_iterations")
_KNOWN = ("a result JSON of `rbmtransfer run ip-cp`, `mc-cp`, `robustness` or `matrix` "
          "(per_seed_values with seeds and samples, or the matrix's pairs), or one target's "
          "select_<target>.json of `run select`")


# ------------------------------------------------------------------------------- the files

def load_result(path: str | os.PathLike) -> dict:
    """Reads a result JSON and checks it is one `compare_results` understands.

    Raises:
        ValueError: naming the file, when it is missing, unreadable, or not a known result.
    """
    try:
        with open(path) as f:
            res = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file (expected {_KNOWN})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: cannot be read ({err})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not JSON ({err}); expected {_KNOWN}") from None
    _cells(res, str(path))  # checks the layout
    return res


def experiment_of(res: dict) -> str | None:
    """The experiment a result belongs to ("ip_cp", "robustness_mc", "matrix", ...)."""
    if not isinstance(res, dict):
        return None
    if "pair" in res and "per_seed_control_steps" in res:
        return "matrix"
    if (res.get("config") or {}).get("experiment") == "select":
        return "select"  # one target's result
    exp = res.get("experiment")
    return exp if isinstance(exp, str) else None


def small_of(res: dict) -> bool | None:
    """Whether a result is a `--small` smoke run (None where the file does not say)."""
    for v in (res.get("small"), (res.get("config") or {}).get("small")):
        if isinstance(v, bool):
            return v
    return None


def _seed_list(seeds, name: str, where: str, n: int) -> list[int]:
    if not isinstance(seeds, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ValueError(f"{name}: {where} must be a list of integer seeds, got {seeds!r:.80}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{name}: {where} repeats a seed: {seeds}")
    if len(seeds) != n:
        raise ValueError(f"{name}: {where} holds {len(seeds)} seeds but the values {n}")
    return seeds


def _values(x, name: str, where: str, shape: tuple) -> np.ndarray:
    try:
        a = np.asarray([np.nan if v is None else v for v in np.ravel(np.array(x, dtype=object))],
                       dtype=np.float64)
        ok = np.shape(np.array(x, dtype=object)) == shape
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name}: {where} must be numbers of shape {list(shape)} "
                         f"([seed][size]), got {str(x):.80}")
    return a.reshape(shape)


def _cells(res: Any, name: str) -> dict[str, dict[int, float]]:
    """cell name -> {seed: value} of a result (the layouts of the module docstring)."""
    if not isinstance(res, dict):
        raise ValueError(f"{name}: expected {_KNOWN}, got a JSON {type(res).__name__}")
    if res.get("partial"):
        raise ValueError(f"{name}: holds partial results of an interrupted run (finish it with "
                         f"--resume); expected {_KNOWN}")
    if experiment_of(res) == "matrix":
        pairs = {res["pair"]: res} if "pair" in res else res.get("pairs")
        if not isinstance(pairs, dict) or not pairs:
            raise ValueError(f"{name}: a matrix result without `pairs`; expected {_KNOWN}")
        out = {}
        for pair, block in pairs.items():
            rows = block.get("per_seed_control_steps") if isinstance(block, dict) else None
            if not isinstance(rows, dict) or not rows:
                raise ValueError(f"{name}: pairs[{pair!r}] has no per_seed_control_steps")
            first = next(iter(rows.values()))
            n = len(first) if isinstance(first, list) else 0
            seeds = block.get("seeds", res.get("seeds", list(range(n))))
            seeds = _seed_list(seeds, name, f"pairs[{pair!r}].seeds", n)
            for row, x in rows.items():
                v = _values(x, name, f"pairs[{pair!r}].per_seed_control_steps[{row!r}]", (n,))
                out[f"control_steps/{row}@{pair}"] = dict(zip(seeds, v.tolist()))
        return out
    if experiment_of(res) == "select":
        if "per_seed" not in res:
            raise ValueError(f"{name}: the summary of `run select` holds no per-seed values; "
                             f"compare one target's select_<target>.json beside it")
        return _select_cells(res, name)
    psv, samples = res.get("per_seed_values"), res.get("samples")
    if not isinstance(psv, dict) or not isinstance(samples, list) \
            or not isinstance(res.get("experiment"), str):
        raise ValueError(f"{name}: expected {_KNOWN}; it has keys {sorted(res)[:12]}")
    metrics = [m for m in _METRICS if m in psv]
    if not metrics:
        raise ValueError(f"{name}: per_seed_values holds none of {list(_METRICS)}")
    for metric in metrics:
        if not isinstance(psv[metric], dict) or not psv[metric]:
            raise ValueError(f"{name}: per_seed_values.{metric} must map methods to values")
    first = next(iter(psv[metrics[0]].values()))
    n = len(first) if isinstance(first, list) else 0
    seeds = _seed_list(psv.get("seeds", res.get("seeds")), name, "per_seed_values.seeds", n)
    out = {}
    for metric in metrics:
        for method, x in psv[metric].items():
            v = _values(x, name, f"per_seed_values.{metric}[{method!r}]", (n, len(samples)))
            for j, size in enumerate(samples):
                out[f"{metric}/{method}@{size}"] = dict(zip(seeds, v[:, j].tolist()))
    return out


def _select_cells(res: dict, name: str) -> dict[str, dict[int, float]]:
    """The cells of one target's `run select` result (module docstring)."""
    target, sources, per = res["target"], res.get("sources"), res["per_seed"]
    if not isinstance(sources, list) or not sources or not isinstance(per, dict):
        raise ValueError(f"{name}: a select result needs `sources` (a list) and `per_seed` "
                         f"(seed -> values)")
    seeds = _seed_list(res.get("seeds"), name, "seeds", len(per))
    k = len(sources)
    out = {}
    for seed in seeds:
        row = per.get(str(seed))
        if not isinstance(row, dict):
            raise ValueError(f"{name}: per_seed has no entry for seed {seed}")
        for field in ("score", "null_score"):
            v = _values(row.get(f".{field}"), name, f"per_seed[{seed!r}].{field}", (k,))
            for src, x in zip(sources, v.tolist()):
                out.setdefault(f"{field}/{src}@{target}", {})[seed] = x
        where = f"per_seed[{seed!r}].guard.model_returns"
        v = _values(row.get(".guard.model_returns"), name, where, (k, len(CANDIDATES)))
        for src, xs in zip(sources, v.tolist()):
            for cand, x in zip(CANDIDATES, xs):
                out.setdefault(f"model_returns/{src}.{cand}@{target}", {})[seed] = x
    return out


# ---------------------------------------------------------------------------- the statistics

def _sd(x: np.ndarray) -> float:
    return 0.0 if np.all(x == x[0]) else float(np.std(x, ddof=1))


def _cell(new: np.ndarray, ref: np.ndarray, t95: float, t_cell: float) -> dict:
    n = len(new)
    mean_new, mean_ref = float(np.mean(new)), float(np.mean(ref))
    ci_new, ci_ref = t95 * _sd(new) / math.sqrt(n), t95 * _sd(ref) / math.sqrt(n)
    d = new - ref
    d = np.where(np.abs(d) <= ROUNDING_RTOL * np.maximum(np.abs(new), np.abs(ref)), 0.0, d)
    paired = float(np.mean(d))
    half = t_cell * _sd(d) / math.sqrt(n)
    rejects = bool(np.any(d != 0) and (paired - half > 0 or paired + half < 0))
    gap = abs(mean_new - mean_ref)
    within = bool(gap <= ci_ref + ci_new)
    return {"n": n, "mean_new": mean_new, "mean_ref": mean_ref, "ci95_new": ci_new,
            "ci95_ref": ci_ref, "paired_mean": paired, "paired_interval": [paired - half,
                                                                           paired + half],
            "rejects": rejects, "intervals_overlap": within, "agrees": not rejects and within}


def compare_results(new: dict, reference: dict, *, level: float = 0.05,
                    new_name: str = "new", reference_name: str = "reference") -> dict:
    """Compares two results of one experiment cell by cell (rules: module docstring).

    Args:
        new, reference: result dicts (as `load_result` reads them, or a job's result).
        level: the family-wise level of the paired tests, in (0, 1).
        new_name, reference_name: how errors and the verdict name the two files.

    Returns:
        dict: `agrees`, `n_cells`, `n_agree`, `differing` (cell names), `cells` (name ->
        n, mean_new, mean_ref, ci95_new, ci95_ref, paired_mean, paired_interval, rejects,
        intervals_overlap, agrees, and `nulls_match` where nulls occur), `seeds` (`shared`,
        `only_new`, `only_reference`), `cells_only_new`, `cells_only_reference`,
        `untested` (cells with fewer than 2 pairs), `level`, `cell_level`, names.

    Raises:
        ValueError: a file that is no known result, files of different experiments (or
            one a `--small` run), fewer than 2 shared seeds, no shared cells, a bad level.
    """
    if not (isinstance(level, (int, float)) and 0 < level < 1):
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    a, b = _cells(new, new_name), _cells(reference, reference_name)
    exp_a, exp_b = experiment_of(new), experiment_of(reference)
    if exp_a != exp_b:
        raise ValueError(f"{new_name} is a result of {exp_a} but {reference_name} of {exp_b}: "
                         f"expected two results of the same experiment")
    if None not in (small_of(new), small_of(reference)) and small_of(new) != small_of(reference):
        which = new_name if small_of(new) else reference_name
        raise ValueError(f"{which} is a --small smoke run and the other is not: expected two "
                         f"results of the same sizes")
    seeds_a = set().union(*(c.keys() for c in a.values()))
    seeds_b = set().union(*(c.keys() for c in b.values()))
    shared = sorted(seeds_a & seeds_b)
    if len(shared) < 2:
        raise ValueError(f"{new_name} and {reference_name} share {len(shared)} seeds "
                         f"({shared}): expected at least 2 for an interval")
    names = [k for k in a if k in b]
    if not names:
        raise ValueError(f"{new_name} and {reference_name} share no cell (metric, method, "
                         f"size): expected results of the same methods and sizes")
    pairs, untested = {}, []
    for k in names:
        x = np.array([a[k].get(s, np.nan) for s in shared])
        y = np.array([b[k].get(s, np.nan) for s in shared])
        fx, fy = np.isfinite(x), np.isfinite(y)
        keep = fx & fy
        if keep.sum() < 2:
            untested.append(k)
        else:
            pairs[k] = (x[keep], y[keep], bool(np.all(fx == fy)), not np.all(fx & fy))
    m = len(pairs)
    if not m:
        raise ValueError(f"{new_name} and {reference_name} share no cell with 2 seeds of "
                         f"values in both")
    cell_level = level / m
    cells = {}
    for k, (x, y, nulls_match, has_nulls) in pairs.items():
        n = len(x)
        c = _cell(x, y, t_quantile(0.975, n - 1), t_quantile(1 - cell_level / 2, n - 1))
        if has_nulls:
            c["nulls_match"] = nulls_match
            c["agrees"] = c["agrees"] and nulls_match
        cells[k] = c
    differing = [k for k, c in cells.items() if not c["agrees"]]
    return {
        "new": str(new_name), "reference": str(reference_name), "experiment": exp_a,
        "agrees": not differing, "n_cells": m, "n_agree": m - len(differing),
        "differing": differing, "level": float(level), "cell_level": cell_level,
        "seeds": {"shared": shared, "only_new": sorted(seeds_a - seeds_b),
                  "only_reference": sorted(seeds_b - seeds_a)},
        "cells_only_new": [k for k in a if k not in b],
        "cells_only_reference": [k for k in b if k not in a],
        "untested": untested, "cells": cells,
    }


# ------------------------------------------------------------------------------- the verdict

def _num(x: float) -> str:
    ax = abs(x)
    return f"{x:.0f}" if ax >= 100 else f"{x:.1f}" if ax >= 1 else f"{x:.3g}"


def _listed(names: list[str], most: int = 4) -> str:
    more = f", and {len(names) - most} more" if len(names) > most else ""
    return ", ".join(names[:most]) + more


def _severity(cell: dict) -> tuple:
    # Rejected paired tests first, then the means farthest outside the narrower interval.
    gap = abs(cell["mean_new"] - cell["mean_ref"])
    return (not cell["rejects"], -gap / max(min(cell["ci95_new"], cell["ci95_ref"]), 1e-300))


def format_verdict(comparison: dict) -> str:
    """The one-line verdict of a `compare_results` dict.

    >>> c = {"agrees": True, "reference": "r.json", "n_agree": 2, "n_cells": 2,
    ...      "differing": [], "cells": {}, "level": 0.05, "untested": [],
    ...      "seeds": {"shared": [0, 1], "only_new": [], "only_reference": []},
    ...      "cells_only_new": [], "cells_only_reference": []}
    >>> print(format_verdict(c))  # doctest: +NORMALIZE_WHITESPACE
    compare: agrees with r.json: 2 of 2 cells on 2 shared seeds (paired test at
    family-wise 5%, 95% intervals of the means overlapping)
    """
    c, seeds = comparison, comparison["seeds"]
    n = len(seeds["shared"])
    if seeds["only_new"] or seeds["only_reference"]:
        on = (f"compared on the {n} seeds they share ({len(seeds['only_new'])} only in the new "
              f"file, {len(seeds['only_reference'])} only in the reference)")
    else:
        on = f"on {n} shared seeds"
    rules = (f"(paired test at family-wise {c['level']:.0%}, 95% intervals of the means "
             f"overlapping)")
    if c["agrees"]:
        line = f"compare: agrees with {c['reference']}: {c['n_agree']} of {c['n_cells']} " \
               f"cells {on} {rules}"
    else:
        shown = []
        for k in sorted(c["differing"], key=lambda k: _severity(c["cells"][k])):
            cell = c["cells"][k]
            lo, hi = cell["paired_interval"]
            why = [f"paired {_num(cell['paired_mean'])} +- {_num((hi - lo) / 2)}"]
            if not cell["intervals_overlap"]:
                why.append(f"means {_num(cell['mean_new'])}+-{_num(cell['ci95_new'])} vs "
                           f"{_num(cell['mean_ref'])}+-{_num(cell['ci95_ref'])}")
            if not cell.get("nulls_match", True):
                why.append("nulls on other seeds")
            shown.append(f"{k} ({', '.join(why)})")
        line = (f"compare: does NOT agree with {c['reference']}: {len(c['differing'])} of "
                f"{c['n_cells']} cells differ {on}: {_listed(shown)}")
    extra = []
    if c["cells_only_new"]:
        extra.append(f"{len(c['cells_only_new'])} cells only in the new file "
                     f"({_listed(c['cells_only_new'], 3)})")
    if c["cells_only_reference"]:
        extra.append(f"{len(c['cells_only_reference'])} cells only in the reference "
                     f"({_listed(c['cells_only_reference'], 3)})")
    if c["untested"]:
        extra.append(f"{len(c['untested'])} cells untested (under 2 seeds of values)")
    return line + ("; " + "; ".join(extra) if extra else "")


def compare_job(args: argparse.Namespace) -> dict:
    """`rbmtransfer compare NEW.json REFERENCE.json [--json] [--level 0.05]`.

    Prints `format_verdict` unless `--json`; returns the `compare_results` dict (the CLI
    exits 1 when it does not agree, 2 on bad input).
    """
    new, ref = load_result(args.new), load_result(args.reference)
    comparison = compare_results(new, ref, level=args.level, new_name=str(args.new),
                                 reference_name=str(args.reference))
    if not args.json:
        print(format_verdict(comparison))
    return comparison
