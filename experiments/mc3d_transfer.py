"""Mountain Car 2D -> 3D: LSPI on transferred samples against random target samples at the
same budget (issue 48's first goal), with the measurements that explain the result.

    python experiments/mc3d_transfer.py [--seeds 0-19] [--budgets 2000,5000,10000]
                                       [--starts 30] [--out PATH]

Per seed (`seed_result`; `jax.random.key(seed)` split into one stream per role, the same
streams at every budget):

- Source: MC2D (gymnasium preset) under the hand-written pump policy (push along the
  velocity: right when v >= 0, else left; the repository has no ready MC2D SARSA policy for
  this pair, and dev_mc3d uses the same pump), `n` rows from 8 environments.
- The mapping: `guard.map_set_mapping` as dev_mc3d sets it up, fitted once per seed on 2000
  random MC2D and 3000 random MC3D triplets (`transfer.random_triplets`, auto-reset episodes
  from the valley bottom); those 3000 target rows are the mapping's, not the learner's.
- The arms, `n` rows each, every one learnt by the validated MC3D learner
  (`validate_mc3d.MC3D_CONFIG` on `mountain_car_3d_basis()`) and evaluated from the same
  `--starts` task starts with cap 4000 (4000: the goal never reached):
  - `random`: random-action MC3D episodes from the task's starts (`tasks.random_transitions`,
    `RANDOM_ENVS` environments): the samples a user without a source has; every arm is
    paired with it;
  - `uniform`: states uniform over MC3D's whole box, uniform actions
    (`validate_goal.uniform_transitions`), for reference: a sampler that needs a simulator
    that can be reset anywhere;
  - each of the 7 options of `map_set_mapping` (`guard.mapset.OPTIONS`: the injective
    search's one-axis map, the other axis, MASTER's one-to-many map, and their unions) applied
    to the same source rows;
  - `map_set_choice`: the option `decide` keeps (from target data only);
  - `guard`: the map set wrapped by `guard.guarded_mapping` (the MC3D learner, `GUARD`), its
    target-data fallback the `random` arm's own samples (`target_samples`, as `run matrix`
    hands them), so a refusal to target data gives exactly the random arm.
- Why, per option: the share of its rows that reach the goal (terminal rows), its true
  one-step dynamics error (as dev_mc3d: RMS over rows and variables of transferred s' minus
  MC3D's own step from the transferred s and action, each variable over the spread of the
  change in the 3000 random MC3D triplets) and its error in the fitted target model; per
  seed, the map set's choice and the guard's choice, rule and model returns. Per set (every
  arm): its goal share, the share of the 5^4 cells of the state box that hold a sample
  state, its action counts and the greedy policy's first action at each evaluation start.

Summaries per budget: mean steps with 95% t intervals, the paired difference of every arm
against `random` and against `uniform` (arm minus control: negative is fewer steps, better)
with its 95% t interval, and the fraction of seeds solved (every start reaches the goal
within the cap, as validate_mc3d counts it).

Settings chosen on development seeds 500-504 at budget 2000 (`--seeds 500-504 --budgets
2000`, `experiments/results/mc3d_transfer_dev.json`; never on the evaluation seeds):
- `RANDOM_ENVS = 8` (the source's own 8 environments): the random arm's episodes from 8
  environments solved MC3D on 4 of the 5 development seeds at 2000 rows, with no goal row
  among them (cells covered 0.8-1.8%); from 256 (the library's default) every episode stays
  within a few steps of the valley bottom (0.16% of the cells) and solved none. 8 is the
  stronger control, so it is kept.
- `GUARD`: `GuardConfig(horizon=4000)`, the task's own horizon: no policy reaches MC3D's
  goal in under about 170 steps, so with the default 200-step model rollouts every candidate
  returns -200 and nothing can be told apart (seen on the development seeds: with 4000 the
  model returns differ, with 200 they all tie). Nothing else of the guard is changed.
Nothing else is chosen here: the learner, basis, cap and starts are validate_mc3d's, the
mapping and its data dev_mc3d's. The target is `tasks.make("mountain_car_3d")` as validated
(RL-Library's inelastic east wall; dev_mc3d turned it off for its exactness check. The two
differ only at x or y = 0.6: MC2D's episodes end at x >= 0.5, and the map search's random
MC3D rows stay near the valley bottom).

The evaluation runs seeds 0-19 (`--seeds 0-19`, the default); budgets and the 30 starts are
as planned. A stopped run keeps the seeds it finished (`--resume` goes on from them).

Writes `experiments/results/mc3d_transfer.json` (with its `environment`).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime, environment_info, guard, tasks, transfer
from rbmtransfer.align.search.settings import MASTER_SETTINGS, SearchConfig
from rbmtransfer.guard.mapset import OPTIONS, describe_map_set, map_set_mapping, option_name
from rbmtransfer.guard.settings import CANDIDATES, RULES
from rbmtransfer.jobs.validate_goal import uniform_transitions
from rbmtransfer.jobs.validate_mc3d import MC3D_CONFIG
from rbmtransfer.rl.basis import mountain_car_3d_basis
from rbmtransfer.rl.evaluation import evaluate
from rbmtransfer.rl.lspi import lspi
from rbmtransfer.rl.policy import greedy_policy
from rbmtransfer.stats import summarise
from rbmtransfer.tasks import mountain_car_3d

OUT = pathlib.Path(__file__).resolve().parent / "results" / "mc3d_transfer.json"
BUDGETS = (2000, 5000, 10000)
SEEDS = tuple(range(20))
DEVELOPMENT_SEEDS = (500, 501, 502, 503, 504)
N_STARTS, CAP = 30, 4000
SOURCE_ENVS, RANDOM_ENVS = 8, 8
CELLS = 5
N_SOURCE_RANDOM, N_TARGET_RANDOM = 2000, 3000
GUARD = guard.GuardConfig(horizon=4000)
OPTION_NAMES = tuple(option_name(o) for o in OPTIONS)
ARMS = ("random", "uniform", *OPTION_NAMES, "map_set_choice", "guard")
NAMES = dict(source_names=["x", "v"], target_names=["x", "y", "vx", "vy"],
             source_actions=["left", "neutral", "right"],
             target_actions=list(mountain_car_3d.ACTIONS))


def pump_2d(_, s):
    """The MC2D source policy: push along the velocity (right when v >= 0, else left)."""
    return jnp.where(s[1] >= 0, 2, 0).astype(jnp.int32)


class Setup:
    """The tasks, the mapping, the guard and the learner (built once)."""

    def __init__(self, n_starts: int = N_STARTS, cap: int = CAP, per_dim: int = 5,
                 guard_config: guard.GuardConfig = GUARD, map_rows: int = 300,
                 beam_width: int = 16, n_source_random: int = N_SOURCE_RANDOM,
                 n_target_random: int = N_TARGET_RANDOM):
        self.t2, self.p2 = tasks.make("mountain_car", "gymnasium")
        self.t3, self.p3 = tasks.make("mountain_car_3d")
        self.low, self.high = mountain_car_3d.state_box(self.p3)
        self.na = int(self.p3.action_values.shape[0])
        self.basis = mountain_car_3d_basis(per_dim)
        self.n_starts, self.cap = n_starts, cap
        self.mapset = map_set_mapping(
            self.t2, self.p2, self.t3, self.p3,
            SearchConfig(n_score_rows=map_rows, reward_aware=False),
            MASTER_SETTINGS._replace(n_score_rows=map_rows, beam_width=beam_width))
        self.guarded = guard.guarded_mapping(self.mapset, self.t3, self.p3,
                                             guard.GuardLearner(self.basis, MC3D_CONFIG),
                                             guard_config)
        policy = greedy_policy(self.basis, self.na)
        t3, p3, basis, na = self.t3, self.p3, self.basis, self.na

        low, high = self.low, self.high

        @_runtime.jit
        def solve(tr, k_eval):
            res = lspi(tr, basis, na, MC3D_CONFIG)
            ev = evaluate(k_eval, t3, p3, policy, res.weights, n_starts, cap=cap)
            steps = ev.steps.astype(jnp.float32)
            # Coverage: the share of the 5^4 cells of the state box holding a sample state.
            unit = (tr.s_tm1 - low[None]) / (high - low)[None]
            cell = jnp.clip(jnp.floor(unit * CELLS), 0, CELLS - 1).astype(jnp.int32)
            flat = (cell * (CELLS ** jnp.arange(4))[None]).sum(1)
            cover = jnp.zeros(CELLS ** 4).at[flat].set(1.0).mean()
            goal = jnp.mean(tr.terminated_t.astype(jnp.float32))
            # The set's actions, and the greedy policy's first action at the evaluation
            # starts (`evaluate` draws them from the first half of its key).
            k_reset = jax.random.split(k_eval)[0]
            s0 = jax.vmap(t3.reset, in_axes=(0, None))(jax.random.split(k_reset, n_starts),
                                                       p3)[0].s
            first = jax.vmap(policy, in_axes=(None, 0))(res.weights, s0).astype(jnp.int32)
            return (steps.mean(), steps.max(), res.iterations, res.converged, goal, cover,
                    jnp.bincount(tr.a_tm1, length=na), jnp.bincount(first, length=na))
        self.solve = solve

        @_runtime.jit
        def draw_fit(k_src, k_tgt):
            return (transfer.random_triplets(k_src, self.t2, self.p2, n_source_random),
                    transfer.random_triplets(k_tgt, t3, p3, n_target_random))
        self.draw_fit = draw_fit

        @_runtime.jit(static_argnames=("n",))
        def draw(k_pol, k_rand, k_uni, n):
            pol = tasks.to_triplets(transfer.policy_transitions(
                k_pol, self.t2, self.p2, pump_2d, None, n, num_envs=SOURCE_ENVS), self.p2)
            rand = tasks.random_transitions(k_rand, t3, p3, n, num_envs=RANDOM_ENVS)
            uni = uniform_transitions(k_uni, t3, p3, n, self.low, self.high)
            return pol, rand, uni
        self.draw = draw

        @_runtime.jit
        def measure(sets, tgt):
            """[7] each option's true one-step error (dev_mc3d's)."""
            spread = jnp.std(tgt[:, 5:] - tgt[:, :4], axis=0)

            def one(x):
                s, a, s2 = tasks.from_triplets(x, p3)
                real = jax.vmap(t3.dynamics, (None, 0, 0, None))(jax.random.key(0), s, a, p3)
                return jnp.sqrt(jnp.mean(((s2 - real) / spread[None]) ** 2))
            return jax.vmap(one)(sets)
        self.measure = measure

    def label(self, x):
        return tasks.label(x, self.t3, self.p3)


def _keys(seed: int):
    names = ("src", "tgt", "fit", "pol", "apply", "rand", "uni", "eval")
    return dict(zip(names, jax.random.split(jax.random.key(seed), len(names))))


def fit(setup: Setup, seed: int):
    """The guard's (and so the map set's) fit for one seed: `(keys, GuardState, tgt)`."""
    k = _keys(seed)
    src, tgt = setup.draw_fit(k["src"], k["tgt"])
    return k, setup.guarded.fit(k["fit"], src, tgt), tgt


def _solved(setup: Setup, tr, k_eval) -> dict:
    """LSPI on `tr`, its greedy policy's mean steps from the evaluation starts, and the set's
    goal share and cell coverage."""
    mean, most, it, conv, goal, cover, acts, first = jax.device_get(setup.solve(tr, k_eval))
    return {"steps": float(mean), "solved": bool(most < setup.cap), "iterations": int(it),
            "converged": bool(conv), "goal_share": float(goal), "cell_coverage": float(cover),
            "action_counts": acts.tolist(), "first_greedy_actions": first.tolist()}


def draw_sets(setup: Setup, seed: int, n: int, fitted=None) -> dict:
    """One seed's sets at budget `n`: `sets` (the `Transitions` LSPI learns from: `random`,
    `uniform` and each option), the source rows, the map set's and the guard's decisions
    and kept sets, and each option's true one-step error.

    `fitted`: this seed's `fit(setup, seed)` (made here when None), which no budget changes.
    """
    k, state, tgt = fit(setup, seed) if fitted is None else fitted
    pol, rand, uni = setup.draw(k["pol"], k["rand"], k["uni"], n=n)
    options = setup.mapset.options(k["apply"], state.inner, pol)           # [7, n, 9]
    _, decision = setup.mapset.decide(k["apply"], state.inner, pol)
    rand_trip = tasks.to_triplets(rand, setup.p3)
    g_kept, g_dec = setup.guarded.decide(k["apply"], state, pol, rand_trip)
    sets = {"random": rand, "uniform": uni}
    sets.update({name: setup.label(options[i]) for i, name in enumerate(OPTION_NAMES)})
    choice = int(decision.choice)
    return {"keys": k, "state": state, "source": pol, "sets": sets, "decision": decision,
            "guard_kept": g_kept, "guard_decision": g_dec,
            # What the guard kept among the arms (it is then not solved again).
            "guard_equals": {"transferred": bool(jnp.array_equal(g_kept, options[choice])),
                             "target_data": bool(jnp.array_equal(g_kept, rand_trip))},
            "true_error": np.asarray(setup.measure(options, tgt))}


def seed_result(setup: Setup, seed: int, n: int, fitted=None) -> dict:
    """Every arm of one seed at budget `n` (module docstring; `draw_sets`); host values."""
    x = draw_sets(setup, seed, n, fitted)
    k, decision, g_dec, g_same = x["keys"], x["decision"], x["guard_decision"], x["guard_equals"]
    out = {arm: _solved(setup, tr, k["eval"]) for arm, tr in x["sets"].items()}
    choice = int(decision.choice)
    g_choice = CANDIDATES[int(g_dec.choice)]
    out["map_set_choice"] = dict(out[OPTION_NAMES[choice]])
    if g_choice == "transferred" and g_same["transferred"]:
        out["guard"] = dict(out["map_set_choice"])
    elif g_choice == "target_data" and g_same["target_data"]:
        out["guard"] = dict(out["random"])
    else:
        out["guard"] = _solved(setup, setup.label(x["guard_kept"]), k["eval"])
    err, pol, state = x["true_error"], x["source"], x["state"]
    d = jax.tree.map(np.asarray, decision)
    gd = jax.tree.map(np.asarray, g_dec)
    return {
        "seed": int(seed), "budget": int(n), "arms": out,
        "options": {name: {"goal_share": float(d.terminal_fraction[i]),
                           "true_one_step_error": float(err[i]),
                           "model_dynamics_error": float(d.dynamics[i]),
                           "informative": bool(d.informative[i]),
                           "teaches": bool(d.teaches[i])}
                    for i, name in enumerate(OPTION_NAMES)},
        "source_goal_share": float(jnp.mean(pol[:, 3] >= 0.5)),
        "map_set_choice": OPTION_NAMES[choice],
        "map_set_why": describe_map_set(state.inner, decision, **NAMES),
        "guard": {"choice": g_choice, "rule": RULES[int(gd.rule)],
                  "kept_equals": g_same,
                  "model_returns": dict(zip(CANDIDATES, map(float, gd.model_returns))),
                  "model_steps": dict(zip(CANDIDATES, map(float, gd.model_steps))),
                  "rollout_in_box": dict(zip(CANDIDATES, map(float, gd.rollout_in_box))),
                  "teaches": dict(zip(CANDIDATES, map(bool, gd.teaches))),
                  "holds_actions": dict(zip(CANDIDATES, map(bool, gd.holds_actions))),
                  "why": guard.describe_guard(g_dec)},
    }


def _interval(x: np.ndarray) -> dict:
    mean, ci = summarise(np.asarray(x, np.float64))
    return {"mean": float(mean), "ci95": float(ci),
            "interval": [float(mean - ci), float(mean + ci)]}


def _unseen(arm: dict) -> bool:
    """Every evaluation start's first greedy action is one the set holds no row of."""
    return all(c == 0 for c, f in zip(arm["action_counts"], arm["first_greedy_actions"]) if f)


def summary(rows: list[dict], budgets) -> dict:
    """Per budget: per-seed steps of every arm, means, paired differences, solved shares and
    the per-option measurements (seed order as `rows`)."""
    per = {}
    for n in budgets:
        rs = [r for r in rows if r["budget"] == n]
        steps = {a: np.array([r["arms"][a]["steps"] for r in rs]) for a in ARMS}
        per[str(n)] = {
            "seeds": [r["seed"] for r in rs],
            "steps_per_seed": {a: steps[a].tolist() for a in ARMS},
            "mean_steps": {a: _interval(steps[a]) for a in ARMS},
            "vs_random": {a: _interval(steps[a] - steps["random"]) for a in ARMS},
            "vs_uniform": {a: _interval(steps[a] - steps["uniform"]) for a in ARMS},
            "fraction_solved": {a: float(np.mean([r["arms"][a]["solved"] for r in rs]))
                                for a in ARMS},
            "mean_goal_share": {a: float(np.mean([r["arms"][a]["goal_share"] for r in rs]))
                                for a in ARMS},
            "mean_cell_coverage": {a: float(np.mean([r["arms"][a]["cell_coverage"]
                                                     for r in rs])) for a in ARMS},
            # The share of seeds whose greedy policy starts, at every evaluation start, with
            # an action of which the set holds no row (LSPI's ridge leaves its Q near 0,
            # above the about -1 / (1 - gamma) of the actions the set holds).
            "fraction_first_action_unseen": {a: float(np.mean([_unseen(r["arms"][a])
                                                               for r in rs])) for a in ARMS},
            "actions_missing": {a: [int(sum(c == 0 for c in r["arms"][a]["action_counts"]))
                                    for r in rs] for a in ARMS},
            "mean_true_one_step_error": {o: float(np.mean(
                [r["options"][o]["true_one_step_error"] for r in rs])) for o in OPTION_NAMES},
            "mean_model_dynamics_error": {o: float(np.mean(
                [r["options"][o]["model_dynamics_error"] for r in rs])) for o in OPTION_NAMES},
            "map_set_choice_counts": {o: sum(r["map_set_choice"] == o for r in rs)
                                      for o in OPTION_NAMES},
            "guard_choice_counts": {c: sum(r["guard"]["choice"] == c for r in rs)
                                    for c in CANDIDATES},
        }
    return per


def _seeds(text: str):
    if "-" in text:
        lo, hi = map(int, text.split("-"))
        return tuple(range(lo, hi + 1))
    return tuple(int(s) for s in text.split(","))


def _result(args, rows: list, time_s: float, per_seed_s: dict) -> dict:
    done = sorted({r["seed"] for r in rows})
    return {
        "what": "MC2D -> MC3D: LSPI steps to the goal on transferred samples against random "
                "target samples at the same budget (experiments/mc3d_transfer.py)",
        "seeds": done, "complete": done == sorted(args.seeds),
        "budgets": list(args.budgets), "arms": list(ARMS),
        "development_seeds": list(DEVELOPMENT_SEEDS),
        "settings": {"n_starts": args.starts, "cap": CAP, "basis": "constant + 5^4 RBF",
                     "gamma": MC3D_CONFIG.gamma, "ridge": MC3D_CONFIG.ridge,
                     "max_iterations": MC3D_CONFIG.max_iterations,
                     "source": "mountain_car (gymnasium), pump policy, "
                               f"{SOURCE_ENVS} environments",
                     "random_envs": RANDOM_ENVS, "mapping_source_rows": N_SOURCE_RANDOM,
                     "mapping_target_rows": N_TARGET_RANDOM,
                     "guard": {f: getattr(GUARD, f) for f in ("horizon", "n_starts",
                                                              "lspi_iterations", "min_gain",
                                                              "candidates")}},
        "summary": summary(rows, args.budgets) if rows else {},
        "rows": rows,
        "time_s": time_s,
        "per_seed_s": per_seed_s,
        "environment": environment_info(),
    }


def resumed(old: dict, seeds) -> tuple[list, dict, float]:
    """`(rows, per_seed_s, time_s)` of an earlier run's result `old`, kept for `seeds`."""
    rows = [r for r in old["rows"] if r["seed"] in seeds]
    per_seed_s = {k: v for k, v in old["per_seed_s"].items() if int(k) in seeds}
    return rows, per_seed_s, old["time_s"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-19", type=_seeds)
    ap.add_argument("--budgets", default=",".join(map(str, BUDGETS)),
                    type=lambda t: tuple(int(b) for b in t.split(",")))
    ap.add_argument("--starts", default=N_STARTS, type=int)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--resume", action="store_true",
                    help="keep the seeds --out already holds (same budgets and starts)")
    args = ap.parse_args(argv)
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows, per_seed_s, before = [], {}, 0.0
    if args.resume and path.exists():
        old = json.loads(path.read_text())
        if old["budgets"] != list(args.budgets) or old["settings"]["n_starts"] != args.starts:
            raise SystemExit(f"{path} has other budgets or starts: cannot resume")
        rows, per_seed_s, before = resumed(old, args.seeds)
    setup = Setup(n_starts=args.starts)
    t0 = time.perf_counter()
    for seed in args.seeds:
        if str(seed) in per_seed_s:
            continue
        t_seed = time.perf_counter()
        fitted = fit(setup, seed)
        for n in args.budgets:
            r = seed_result(setup, seed, n, fitted)
            rows.append(r)
            print(f"seed {seed} n {n}: " + " ".join(
                f"{a} {r['arms'][a]['steps']:.0f}" for a in ARMS)
                + f" | kept {r['map_set_choice']}, guard {r['guard']['choice']} "
                f"({r['guard']['rule']}) [{time.perf_counter() - t0:.0f} s]", flush=True)
        per_seed_s[str(seed)] = time.perf_counter() - t_seed
        # Written after every seed, so that a stopped run keeps what it measured.
        res = _result(args, rows, before + time.perf_counter() - t0, per_seed_s)
        path.write_text(json.dumps(res, indent=1))
    res = _result(args, rows, before + time.perf_counter() - t0, per_seed_s)
    path.write_text(json.dumps(res, indent=1))
    print(f"wrote {path} ({res['time_s']:.0f} s)")
    return res


if __name__ == "__main__":
    main()
