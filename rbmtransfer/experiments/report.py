"""Shared result formatting of the experiment jobs: summary statistics, JSON, text cells.

Every `rbmtransfer run ...` job summarises per-seed NumPy arrays with `stat` (mean and 95%
Student-t half-width over the leading seed axis), makes them JSON-able with `clean` (NaN and
inf become null), writes the result with `write_results` (which adds the run's
`environment`) and prints table cells with `fmt`.
"""
from __future__ import annotations

import argparse
import json
import pathlib
from typing import Callable

import numpy as np

from rbmtransfer import sweep
from rbmtransfer.environment import environment_info
from rbmtransfer.experiments import checkpoint


def clean(x):
    """NumPy -> JSON-able lists/floats with NaN and inf as None.

    >>> clean(np.array([1.0, np.nan, np.inf]))
    [1.0, None, None]
    """
    x = np.asarray(x, np.float64)
    if x.ndim == 0:
        return float(x) if np.isfinite(x) else None
    return [clean(v) for v in x]


def stat(x, axis: int = 0) -> dict:
    """`{"mean": ..., "ci95": ...}` over `axis` (the seeds), JSON-able (`clean`).

    >>> stat(np.array([1.0, 3.0]))["mean"]
    2.0
    """
    mean, ci = sweep.summarise(np.asarray(x, np.float64), axis=axis)
    return {"mean": clean(mean), "ci95": clean(ci)}


def fmt(mean, ci95) -> str:
    """A table cell "mean+-ci95" ("-" for a missing mean, no "+-" for a missing interval).

    >>> fmt(2.0, 0.5), fmt(None, None), fmt(3.0, None)
    ('2.0+-0.5', '-', '3.0')
    """
    if mean is None:
        return "-"
    return f"{mean:.1f}" + ("" if ci95 is None else f"+-{ci95:.1f}")


def write_results(res: dict, path: pathlib.Path, report: Callable[[dict], str],
                  args: argparse.Namespace, plan: checkpoint.Plan | None = None) -> dict:
    """Writes a job's result JSON (beside its plots), prints `report(res)` unless --quiet or
    --json, and returns `res` with its "json" path and "environment" (`environment_info()`,
    this process's; shared by every `run` job).

    With the run's `plan` (`rbmtransfer.experiments.checkpoint`), the file also holds the
    per-seed results and replaces the run's partial file; either way it is written to a
    temporary file and renamed, so a previous result is replaced only by a complete one."""
    res["environment"] = environment_info()
    if plan is None:
        checkpoint.write_json(path, json.dumps(res, indent=1))
    else:
        checkpoint.write_final(plan, res)
    res["json"] = str(path)
    if not (args.quiet or args.json):
        print(report(res))
        print(f"\nwrote {path} and {', '.join(res['plots'])}")
    return res
