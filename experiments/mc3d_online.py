"""Mountain Car 2D -> 3D online: online LSPI in MC3D seeded with transferred samples against
online LSPI from nothing, with Taylor & Stone's metrics (issue 48's online goal).

    python experiments/mc3d_online.py [--seeds 0-19] [--out PATH] [--resume]

Per seed, from the same mapping fit, source rows and keys as `mc3d_transfer.py` at its
smallest budget (`INIT` = 2000 rows; `mc3d_transfer.draw_sets`):

- `transferred`: online LSPI (`rbmtransfer.rl.online_lspi`) in MC3D whose round 0 solves on
  the map set's kept option (`map_set_choice`, chosen from target data only), 2000 rows;
- `none`: the same online LSPI from nothing (the same batch, all rows masked off, so both
  arms share one compiled program and the same key: the same environments, exploration
  draws and evaluation starts);
- `guard`: what a user of `guard.guarded_mapping` starts from: the transferred rows where the
  guard keeps them, else nothing (a refusal hands no transferred sample; the learner then
  collects its own). Per seed it is one of the two curves above, not a third run.

The online settings (`ONLINE`) follow the Cart-Pole online job's protocol (uniform actions
while the buffer is empty, then epsilon 0.1, warm-started solves) with the validated MC3D
learner (`validate_mc3d.MC3D_CONFIG`, `mountain_car_3d_basis()`); `num_rounds` x
`samples_per_round` = 5 x 2000 real samples (the budgets `mc3d_transfer` spans) and the
evaluation cap is the task's 4000-step horizon with 30 starts, as there. They were set
before any run from that protocol and the run's cost, and not tuned on any seed (no
development seed is used: nothing here is chosen from results).

Metrics (`rbmtransfer.metrics.transfer_metrics`), per seed, of each arm against `none`, on
the performance y = -mean steps to the goal (higher is better; -4000: the goal never
reached) against the real samples used: jumpstart (round 0), area under the curve, transfer
ratio, and the real samples to the threshold `THRESHOLD` (-1000: the greedy policy reaches
the goal in 1000 steps on average; `inf` when never). Summaries: paired 95% t intervals of
jumpstart and area; the share of seeds that reach the threshold and the paired difference of
samples to threshold, a curve that never reaches it counted at `samples_used[-1] +
samples_per_round` (stated as such in the JSON).

Writes `experiments/results/mc3d_online.json` (with its `environment`), after every seed.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import mc3d_transfer as mt
import numpy as np

from rbmtransfer import _runtime, environment_info, metrics
from rbmtransfer.guard.settings import CANDIDATES, RULES
from rbmtransfer.jobs.validate_mc3d import MC3D_CONFIG
from rbmtransfer.rl.online import OnlineLSPIConfig, online_lspi

OUT = pathlib.Path(__file__).resolve().parent / "results" / "mc3d_online.json"
INIT = 2000
ONLINE = OnlineLSPIConfig(num_rounds=5, samples_per_round=2000, num_envs=8,
                          explore_epsilon=0.1, n_eval_starts=mt.N_STARTS, eval_cap=mt.CAP,
                          explore_uniform_until_data=True)
THRESHOLD = 3000.0
ARMS = ("transferred", "none", "guard")
# The online runs' own key, apart from every stream `mc3d_transfer` draws from the seed.
ONLINE_STREAM = 48


def make_online(setup: mt.Setup, online: OnlineLSPIConfig = ONLINE):
    """`run(key, init Transitions [n], mask [n]) -> OnlineLSPIResult` (one program); `run.online`
    is its `online` config."""
    @_runtime.jit
    def run(key, init, mask):
        return online_lspi(key, setup.t3, setup.p3, setup.basis, MC3D_CONFIG, (init, mask),
                           online)
    run.online = online
    return run


def _curve(res) -> dict:
    r = jax.device_get(res)
    return {"samples_used": np.asarray(r.samples_used).tolist(),
            "mean_steps": np.asarray(r.mean_steps, np.float64).tolist(),
            "iterations": np.asarray(r.iterations).tolist(),
            "converged": np.asarray(r.converged).tolist()}


def _metrics(x, arm: dict, base: dict, cap: int) -> dict:
    m = metrics.transfer_metrics(jnp.asarray(x, jnp.float32),
                                 cap - jnp.asarray(arm["mean_steps"], jnp.float32),
                                 cap - jnp.asarray(base["mean_steps"], jnp.float32), THRESHOLD)
    # JSON has no infinity: a threshold never reached is null.
    return {f: (None if np.isinf(v) else float(v)) for f, v in zip(m._fields, m)}


def seed_result(setup: mt.Setup, run, seed: int, init_rows: int = INIT) -> dict:
    """Both curves of one seed (`run = make_online(setup)`, from `init_rows` transferred
    rows), the guard's choice and the metrics (host values)."""
    x = mt.draw_sets(setup, seed, init_rows)
    choice = mt.OPTION_NAMES[int(x["decision"].choice)]
    init = x["sets"][choice]
    key = jax.random.fold_in(jax.random.key(seed), ONLINE_STREAM)
    curves = {"transferred": _curve(run(key, init, jnp.ones((init_rows,), bool))),
              "none": _curve(run(key, init, jnp.zeros((init_rows,), bool)))}
    gd = jax.tree.map(np.asarray, x["guard_decision"])
    g_choice = CANDIDATES[int(gd.choice)]
    keeps = g_choice == "transferred" and x["guard_equals"]["transferred"]
    curves["guard"] = curves["transferred" if keeps else "none"]
    used = curves["none"]["samples_used"]
    return {"seed": int(seed), "map_set_choice": choice,
            "guard": {"choice": g_choice, "rule": RULES[int(gd.rule)],
                      "starts_from": "transferred" if keeps else "none"},
            "curves": curves,
            "metrics": {a: _metrics(used, curves[a], curves["none"], run.online.eval_cap)
                        for a in ARMS}}


def summary(rows: list[dict], online: OnlineLSPIConfig = ONLINE) -> dict:
    """Per arm: paired intervals of jumpstart and area against `none`, the threshold counts,
    and the mean curve."""
    never = (online.num_rounds + 1) * online.samples_per_round
    cap = lambda v: never if v is None else v
    out = {"never_counted_as": never}
    for a in ARMS:
        ms = [r["metrics"][a] for r in rows]
        out[a] = {
            "jumpstart": mt._interval([m["jumpstart"] for m in ms]),
            "area_gain": mt._interval([m["total_reward_transfer"] - m["total_reward_base"]
                                    for m in ms]),
            "fraction_reaching_threshold": float(np.mean(
                [m["threshold_transfer"] is not None for m in ms])),
            "threshold_difference": mt._interval([cap(m["threshold_transfer"])
                                               - cap(m["threshold_base"]) for m in ms]),
            "mean_curve": np.mean([r["curves"][a]["mean_steps"] for r in rows], 0).tolist(),
        }
    out["guard_starts_from_transferred"] = sum(
        r["guard"]["starts_from"] == "transferred" for r in rows)
    return out


def _result(seeds, rows, time_s, per_seed_s) -> dict:
    done = sorted(r["seed"] for r in rows)
    return {
        "what": "MC2D -> MC3D online: online LSPI seeded with transferred samples against "
                "online LSPI from nothing, Taylor & Stone's metrics "
                "(experiments/mc3d_online.py)",
        "seeds": done, "complete": done == sorted(seeds), "arms": list(ARMS),
        "settings": {"init_rows": INIT, "threshold": THRESHOLD,
                     "performance": "4000 - mean steps to the goal (cap 4000)",
                     "online": {f: getattr(ONLINE, f) for f in (
                         "num_rounds", "samples_per_round", "num_envs", "explore_epsilon",
                         "n_eval_starts", "eval_cap", "warm_start",
                         "explore_uniform_until_data")},
                     "learner": {"basis": "constant + 5^4 RBF", "gamma": MC3D_CONFIG.gamma,
                                 "ridge": MC3D_CONFIG.ridge,
                                 "max_iterations": MC3D_CONFIG.max_iterations},
                     "mapping": "as experiments/mc3d_transfer.py (its seed streams)"},
        "summary": summary(rows) if rows else {},
        "rows": rows, "time_s": time_s, "per_seed_s": per_seed_s,
        "environment": environment_info(),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-19", type=mt._seeds)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--resume", action="store_true", help="keep the seeds --out holds")
    args = ap.parse_args(argv)
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows, per_seed_s, before = [], {}, 0.0
    if args.resume and path.exists():
        rows, per_seed_s, before = mt.resumed(json.loads(path.read_text()), args.seeds)
    setup = mt.Setup()
    run = make_online(setup)
    t0 = time.perf_counter()
    for seed in args.seeds:
        if str(seed) in per_seed_s:
            continue
        t_seed = time.perf_counter()
        r = seed_result(setup, run, seed)
        rows.append(r)
        per_seed_s[str(seed)] = time.perf_counter() - t_seed
        c = r["curves"]
        print(f"seed {seed}: transferred {[round(v) for v in c['transferred']['mean_steps']]} "
              f"none {[round(v) for v in c['none']['mean_steps']]} | kept {r['map_set_choice']},"
              f" guard {r['guard']['choice']} ({r['guard']['rule']}) "
              f"[{time.perf_counter() - t0:.0f} s]", flush=True)
        path.write_text(json.dumps(_result(args.seeds, rows, before + time.perf_counter() - t0,
                                           per_seed_s), indent=1))
    res = _result(args.seeds, rows, before + time.perf_counter() - t0, per_seed_s)
    path.write_text(json.dumps(res, indent=1))
    print(f"wrote {path} ({res['time_s']:.0f} s)")
    return res


if __name__ == "__main__":
    main()
