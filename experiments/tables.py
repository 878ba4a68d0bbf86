"""Prints the result tables (Markdown) of the README and the docs from experiments/results/*.json.

    python experiments/tables.py [validate|validate_goal NAME [ALSO]|mc3d_transfer|mc3d_online|
                                  figures|align|identify|matrix|select|robustness|bench|
                                  headline]

`headline` prints the README's table: IP->CP control steps of the paper's rows, the
baselines and the learned correspondence (`HEADLINE`); `tests/test_readme.py` checks that
the README holds exactly this output. The documentation's results pages are built from the
other sections (`docs/hooks.py`).

`matrix` prints the committed matrix (experiments/results/matrix/) and, where they exist, the
fresh-seed one (experiments/results/matrix_fresh/, `run matrix --first-seed 1000`) and the
held-out one (experiments/results/matrix_heldout/, `--first-seed 2000`).

Every number comes from a measured JSON file; nothing here is typed by hand except the
paper's published values, which the JSON files record themselves under "paper".
"""
import json
import pathlib

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def _load(rel):
    path = RESULTS / rel
    return json.loads(path.read_text()) if path.exists() else None


def _pm(mean, ci, digits=0):
    if mean is None:
        return "n/a"
    return f"{mean:.{digits}f} ± {ci:.{digits}f}"


def _header(first, sizes):
    """The header rows of a table with one column per sample count."""
    print(f"{first} | " + " | ".join(str(s) for s in sizes))
    print("---|" + "---|" * len(sizes))


# The README's rows of the IP->CP table (`headline`): the paper's RBMs and their control,
# the two baselines, and the learned correspondence (the search and MASTER's scale-1 form).
HEADLINE = ("ftrrbm", "trrbm", "ftrrbm_shuffled_source", "random", "hand_coded", "search",
            "master")


def _method_table(d, metric, digits, methods=None):
    """One row per method (all, or `methods` in their order), one column per sample count:
    mean ± 95% CI of `metric`."""
    sizes = d["samples"]
    _header(metric.replace("_", " "), sizes)
    for method in d[metric] if methods is None else methods:
        v = d[metric][method]
        cells = (["n/a"] * len(sizes) if v is None else
                 [_pm(m, c, digits) for m, c in zip(v["mean"], v["ci95"])])
        print(f"{method} | " + " | ".join(cells))


def headline():
    """The README's IP->CP table: control steps of the `HEADLINE` rows."""
    d = _load("ip_cp/ip_cp.json")
    if d is not None:
        _method_table(d, "control_steps", 0, HEADLINE)


def figures(name):
    d = _load(f"{name}/{name}.json")
    if d is None:
        return
    print(f"\n#### {name.replace('_', '->').upper()} ({d['n_seeds']} seeds, mean ± 95% CI)\n")
    for metric, digits in (("lspi_iterations", 1), ("control_steps", 0)):
        _method_table(d, metric, digits)
        print()
    paper = d.get("paper", {})
    if "lspi_iterations" in paper:
        print("paper, LSPI iterations: " + "; ".join(
            f"{n} samples: FTrRBM {v['ftrrbm']} vs random {v['random']}"
            for n, v in paper["lspi_iterations"].items()))
    m = d["transfer_metrics"]
    stat = lambda key, digits=0: _pm(m[key]["mean"], m[key]["ci95"], digits)
    print(f"\nonline LSPI (x = {m['x']}): jumpstart {stat('jumpstart')}, "
          f"asymptote transfer {stat('asymptotic_performance_transfer')} "
          f"vs nothing {stat('asymptotic_performance_nothing')}, "
          f"transfer ratio {stat('transfer_ratio', 2)}, "
          f"seeds reaching {m['threshold_control_steps']:.0f} steps: transfer "
          f"{m['samples_to_threshold_transfer']['reached_fraction']:.2f}, nothing "
          f"{m['samples_to_threshold_nothing']['reached_fraction']:.2f}")
    fid = d["transition_fidelity"]
    print("\ntransition fidelity (normalised error of s', 0 = true physics): " + ", ".join(
        f"{k} {_pm(v['normalised_error']['mean'], v['normalised_error']['ci95'], 2)}"
        for k, v in fid.items() if v is not None))
    print(f"\nwall time: {d['wall_s']}")


def align(name):
    """The learned-correspondence rows: paired differences and what the learners chose."""
    d = _load(f"{name}/{name}.json")
    if d is None or "align" not in d:
        return
    sizes = d["samples"]
    print(f"\n#### {name.replace('_', '->').upper()}: learned correspondence, paired "
          f"differences of control steps ({d['n_seeds']} seeds, mean ± 95% CI)\n")
    _header("difference", sizes)
    for key, v in d["paired_differences"].items():
        if "mean" in v:
            print(f"{key} | " + " | ".join(_pm(m, c) for m, c in zip(v["mean"], v["ci95"])))
    for key, v in d["paired_differences"].items():
        if "ratio_of_means" in v:
            print(f"\n{key} (ratio of means): " + ", ".join(
                f"{n}: {r:.2f}" for n, r in zip(sizes, v["ratio_of_means"])))
    a = d["align"]
    print("\nlearner | passed its null | score / null (mean ± CI) | hand-coded or mirror "
          "| slots, signs, scales of seed 0")
    print("---|---|---|---|---")
    for k in ("search", "search_dynamics_only", "master", "search_no_dynamics"):
        v = a[k]
        hc = v.get("hand_coded_or_mirror_fraction")
        r = v["ratio_stat"]
        print(f"{k} | {v['informative_fraction']:.2f} | {_pm(r['mean'], r['ci95'], 3)} | "
              f"{'n/a' if hc is None else f'{hc:.2f}'} | {v['slots'][0]}, {v['signs'][0]}, "
              f"{[round(x, 2) for x in v['scales'][0]]}")
    kept = a["search_filtered_kept_fraction"]
    print(f"\nreward agreement changes the choice on {a['reward_changes_choice_fraction']:.2f} "
          f"of the seeds; the residual filter keeps {_pm(kept['mean'], kept['ci95'], 2)} "
          "of the search's samples")


def robustness(source):
    d = _load(f"robustness_{source}/robustness_{source}.json")
    if d is None:
        return
    sizes = d["samples"]
    print(f"\n#### Robustness, {source.upper()}->CP: control steps (mean ± 95% CI)\n")
    _header("method", sizes)
    for key, v in d["control_steps"].items():
        if v is None:
            continue
        print(f"{key} | " + " | ".join(_pm(m, c) for m, c in zip(v["mean"], v["ci95"])))
    if "paper" in d:
        print(f"\npaper: {json.dumps(d['paper'])}")
    if "paired_differences" in d:
        print("\npaired differences of control steps (mean ± 95% CI):\n")
        _header("difference", sizes)
        for key, v in d["paired_differences"].items():
            print(f"{key} | " + " | ".join(_pm(m, c) for m, c in zip(v["mean"], v["ci95"])))
        print("\nsearch passed its null: " + ", ".join(
            f"{k}: {v['informative_fraction']:.2f}" for k, v in d["search_verdict"].items()))
    print(f"\nwall time: {d.get('wall_s')}")


def bench():
    rows = []
    t = _load("bench_tasks.json")
    if t:
        rows.append(("bench tasks: random-action Cart-Pole, 1024 envs x 1000 steps",
                     f"{t['project_steps_per_s'] / 1e6:.1f} M steps/s "
                     f"(compile {t['compile_s']:.1f} s)",
                     f"gymnasium vector {t['gymnasium_vector_steps_per_s'] / 1e6:.1f} M/s, gymnax "
                     f"{(t['gymnax_steps_per_s'] or 0) / 1e6:.1f} M/s",
                     f"{t['ratio_vs_gymnasium']:.1f}x / {t['ratio_vs_gymnax']:.1f}x", "3x / 5x"))
    r = _load("bench_rbm.json")
    if r:
        rows.append(("bench rbm: FTrRBM CD-1 epoch, IP->CP size, one seed",
                     f"{r['jax_epoch_ms']:.1f} ms", f"NumPy {r['numpy_epoch_ms']:.1f} ms",
                     f"{r['ratio_single']:.2f}x", ">= 1x"))
        n_dev = r.get("sweep_devices", 1)
        rows.append((f"bench rbm: same, 32 seeds vmapped and sharded over {n_dev} host "
                     f"device(s) (the {n_dev} cores), per seed",
                     f"{r['jax_sweep32_per_seed_epoch_ms']:.1f} ms",
                     f"NumPy {r['numpy_epoch_ms']:.1f} ms",
                     f"{r['ratio_sweep32']:.2f}x", ">= 3x"))
        if "jax_sweep32_one_device_per_seed_epoch_ms" in r:
            rows.append(("bench rbm: same 32-seed sweep on one device (one core's worth), per seed",
                         f"{r['jax_sweep32_one_device_per_seed_epoch_ms']:.1f} ms",
                         f"NumPy {r['numpy_epoch_ms']:.1f} ms",
                         f"{r['ratio_sweep32_one_device']:.2f}x", ""))
        rows.append(("bench rbm: full TrRBM epoch", f"{r['jax_trrbm_epoch_ms']:.1f} ms", "", "",
                     ""))
        rows.append(("bench rbm: paper-size training to plateau, compile included",
                     f"{r['train_to_plateau_s']:.1f} s ({r['epochs_to_plateau']} epochs, recon "
                     f"{r['recon_error_first_epoch']:.1f} -> {r['recon_error_best']:.1f})",
                     "paper: about 3.5 minutes", "", "<= 5 s"))
    ls = _load("bench_lspi.json")
    if ls:
        rows.append((f"bench lspi: one LSPI solve, {ls['num_samples']} samples, "
                     f"{ls['num_features']} features",
                     f"{ls['jax_solve_ms']:.0f} ms ({ls['jax_iterations']} iterations)",
                     f"NumPy float64 {ls['numpy_solve_ms']:.0f} ms", f"{ls['ratio_single']:.1f}x",
                     ">= 5x"))
        rows.append(("bench lspi: 32 solves vmapped, per solve",
                     f"{ls['jax_batch32_per_solve_ms']:.0f} ms",
                     f"NumPy {ls['numpy_solve_ms']:.0f} ms",
                     f"{ls['ratio_batch32']:.1f}x", ""))
    print("\nwhat | rbmtransfer | peer (same run) | ratio | goal")
    print("---|---|---|---|---")
    for row in rows:
        print(" | ".join(row))
    sw = _load("bench_sweep.json")
    if sw:
        print("\nseeds | chunk | peak RSS | wall (incl. compile) | per seed beyond the first chunk")
        print("---|---|---|---|---")
        for r in sorted(sw["rows"], key=lambda r: (r["mode"] != "chunked", r["seeds"])):
            per = r["per_seed_s_after_first_chunk"]
            chunk = f"{r['chunk']}" + (" (one call)" if r["mode"] == "one call" else "")
            print(f"{r['seeds']} | {chunk} | {r['peak_rss_mb']:.0f} MB | {r['wall_s']:.1f} s | "
                  + ("-" if per is None else f"{per:.2f} s"))
        print(f"\npeak RSS 128 / 32 seeds (chunked): {sw['rss_128_over_32']:.2f}; load average "
              f"{sw['machine']['load_average_1_5_15min_before']} before, "
              f"{sw['machine']['load_average_1_5_15min_after']} after")


def validate():
    d = _load("validate_lspi.json")
    if d:
        print("| training episodes | " + " | ".join(str(e) for e in d["episodes"]) + " |")
        print("| --- |" + " --- |" * len(d["episodes"]))
        print("| mean balancing steps | " + " | ".join(
            _pm(m, c) for m, c in zip(d["mean_steps"], d["ci95"])) + " |")
        print("| repetitions at the cap | " + " | ".join(
            f"{f:.0%}" for f in d["fraction_at_cap"]) + " |")
        print(f"\npublished mean at 1000 episodes: {d['published_mean_steps_1000']:.0f}; "
              f"passed (>= {d['target_mean_steps_1000']:.0f}): {d['passed']}")
    s = _load("validate_sarsa.json")
    if s:
        pm = lambda key, digits: _pm(s[key], s[f"{key}_ci95"], digits)
        print(f"\nSARSA ({s['seeds']} seeds): pendulum upright fraction "
              f"{pm('pendulum_upright_fraction', 3)} after "
              f"{s['episodes_trained']['pendulum']} episodes; Mountain Car steps to goal "
              f"{pm('mountain_car_mean_steps_to_goal', 1)} "
              f"after {s['episodes_trained']['mountain_car']} episodes (goal reached in "
              f"{s['mountain_car_reached_goal_fraction']:.1%} of evaluation rollouts)")


def validate_goal(name="mc3d", also=None):
    """`rbmtransfer validate mc3d` / `validate mc` / `validate acrobot` (`validate_goal`):
    LSPI's steps to the goal per sample budget; `also`: the result of a further learner the
    job ran on the same seeds (`validate_goal acrobot acrobot_box`)."""
    d = _load(f"validate_{name}.json")
    if d is None:
        return
    if also is not None:
        d = d["also"][also]
    n = d["repetitions"]
    print("| samples | mean steps | 95% CI | solved (every start) | per seed |")
    print("| ---: | ---: | ---: | ---: | --- |")
    for b, m, c, f, per in zip(d["budgets"], d["mean_steps"], d["ci95"], d["fraction_solved"],
                               d["steps_per_seed"]):
        print(f"| {b:,} | {m:.0f} | {c:.0f} | {round(f * n)}/{n} | "
              + " ".join(f"{x:.0f}" for x in per) + " |")
    drawn = ""
    if "samples" in d:       # runs since the samplers were named
        lo, hi = (f"{g:.0f}" for g in (min(d["mean_goal_samples"]), max(d["mean_goal_samples"])))
        goal = lo if lo == hi else f"{lo}-{hi}"
        drawn = f"; samples {d['samples']}, {goal} goal samples per set"
    print(f"\nthe hand-written pump policy: {d['pump_policy_mean_steps']:.0f} steps; cap "
          f"{d['cap']}; basis {d['basis']}, gamma {d['gamma']}, ridge {d['ridge']}; "
          f"development seeds {d['development_seeds']}{drawn}")


def mc3d_transfer(name="mc3d_transfer.json"):
    """`experiments/mc3d_transfer.py`: LSPI's steps to Mountain Car 3D's goal from MC2D samples
    mapped by each option of `map_set_mapping`, its choice and the guard, against random
    target samples of the same budget on the same seeds; then what each set holds."""
    d = _load(name)
    if d is None:
        return
    seeds, budgets, s = d["seeds"], d["budgets"], d["summary"]
    n = len(seeds)
    print(f"#### MC2D -> MC3D ({n} seeds, {seeds[0]}-{seeds[-1]}): mean steps to the goal "
          f"(cap {d['settings']['cap']}), the paired difference against random target samples "
          "(arm minus random, mean ± 95% CI; negative is fewer steps) and the seeds solved "
          "(every start reaches the goal)\n")
    _header("samples", budgets)
    for arm in d["arms"]:
        cells = []
        for b in budgets:
            r = s[str(b)]
            solved = f"{round(r['fraction_solved'][arm] * n)}/{n}"
            m = r["mean_steps"][arm]
            if arm == "random":
                cells.append(f"{_pm(m['mean'], m['ci95'])}, {solved}")
            else:
                v = r["vs_random"][arm]
                star = "**" if v["interval"][1] < 0 or v["interval"][0] > 0 else ""
                cells.append(f"{m['mean']:.0f} ({star}{v['mean']:+.0f} ± {v['ci95']:.0f}{star}),"
                             f" {solved}")
        print(f"{arm.replace('_', ' ')} | " + " | ".join(cells))
    rows = d["rows"]
    mean = lambda f: sum(map(f, rows)) / len(rows)
    unseen = lambda a: (sum(all(c == 0 for c, f in zip(r["arms"][a]["action_counts"],
                                                          r["arms"][a]["first_greedy_actions"])
                                if f) for r in rows) if "action_counts" in rows[0]["arms"][a]
                        else None)
    print("\nset | goal rows | state-box cells covered (of 625) | actions it lacks (of 5) | "
          "greedy policy starts with a lacking action | one-step error | model error")
    print("---|" * 7)
    for arm in d["arms"]:
        if arm in ("map_set_choice", "guard"):
            continue
        opt = arm not in ("random", "uniform")
        err = (f"{mean(lambda r: r['options'][arm]['true_one_step_error']):.2f} | "
               f"{mean(lambda r: r['options'][arm]['model_dynamics_error']):.3f}"
               if opt else "0 (real) | -")
        u = unseen(arm)
        lacks = ("n/a" if u is None else _spread(
            [sum(c == 0 for c in r["arms"][arm]["action_counts"]) for r in rows], "{:d}"))
        print(f"{arm.replace('_', ' ')} | {mean(lambda r: r['arms'][arm]['goal_share']):.2%} | "
              f"{mean(lambda r: r['arms'][arm]['cell_coverage']):.1%} | {lacks} | "
              f"{'n/a' if u is None else f'{u}/{len(rows)}'} | {err}")
    kept = lambda key: ", ".join(f"{c.replace('_', ' ')} {k}" for c, k in sorted(
        _counts(key(r) for r in rows).items(), key=lambda x: -x[1]))
    print(f"\nmean over the {len(rows)} seed-budget runs; one-step error: RMS of the "
          "transferred s' minus MC3D's own step, per variable over the spread of random "
          f"MC3D changes. Map set kept: {kept(lambda r: r['map_set_choice'])}. Guard kept: "
          f"{kept(lambda r: r['guard']['choice'])} (rules: "
          f"{kept(lambda r: r['guard']['rule'])})"
          + ("" if d["complete"] else " (a partial run: not every asked seed done)") + ".")

def mc3d_online(name="mc3d_online.json"):
    """`experiments/mc3d_online.py`: online LSPI in Mountain Car 3D seeded with the map set's
    transferred MC2D samples, and as the guard seeds it, against online LSPI from nothing:
    Taylor & Stone's metrics with paired intervals, then the mean curves."""
    d = _load(name)
    if d is None:
        return
    seeds, s, st = d["seeds"], d["summary"], d["settings"]
    n, on = len(seeds), st["online"]
    print(f"#### MC2D -> MC3D online ({n} seeds, {seeds[0]}-{seeds[-1]}): against online LSPI "
          "from nothing (paired, mean ± 95% CI); performance is the steps saved below the "
          f"{on['eval_cap']}-step cap, threshold {st['threshold']:.0f} (the goal in "
          f"{on['eval_cap'] - st['threshold']:.0f} steps on average)\n")
    print("start | jumpstart | area gain (steps x samples) | seeds reaching the threshold | "
          "samples to threshold, difference")
    print("---|---|---|---|---")
    iv = lambda v: f"{v['mean']:+.0f} ± {v['ci95']:.0f}"
    for arm in d["arms"]:
        a = s[arm]
        print(f"{arm} | {iv(a['jumpstart'])} | {iv(a['area_gain'])} | "
              f"{round(a['fraction_reaching_threshold'] * n)}/{n} | "
              + ("-" if arm == "none" else iv(a["threshold_difference"])))
    used = d["rows"][0]["curves"]["none"]["samples_used"]
    print("\nmean steps to the goal after | " + " | ".join(f"{u} samples" for u in used))
    print("---|" + "---|" * len(used))
    for arm in d["arms"]:
        print(f"{arm} | " + " | ".join(f"{v:.0f}" for v in s[arm]["mean_curve"]))
    print(f"\nthe guard kept the transferred samples on {s['guard_starts_from_transferred']} of "
          f"{n} seeds (else it starts from nothing); a curve that never reaches the threshold "
          f"counts at {s['never_counted_as']} samples; {on['num_rounds']} rounds of "
          f"{on['samples_per_round']} epsilon-greedy samples ({on['explore_epsilon']}), "
          f"{on['n_eval_starts']} evaluation starts"
          + ("" if d["complete"] else " (a partial run: not every asked seed done)") + ".")


def _counts(values):
    out = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return out


def select(folder="select", what="Source selection"):
    """`rbmtransfer run select`: the source `rank_sources` picks per target, against the best
    source in hindsight (each option is its pair's guarded row of the matrix; "none" random);
    `folder` "select_heldout" for the held-out seeds' run."""
    d = _load(f"{folder}/select.json")
    if d is None:
        return
    n = d["n_seeds"]
    print(f"#### {what} ({n} seeds, {d['first_seed']}-{d['first_seed'] + n - 1}): "
          "mean control steps, and the paired difference against random target samples "
          "(mean ± 95% CI); * the best in hindsight\n")
    print("target | options | chosen (seeds) | chosen row | best minus chosen | within the "
          "best's interval | no source helps")
    print("---|" * 7)
    for t, r in d["targets"].items():
        h = r["hindsight"]
        opts = ", ".join(f"{o}{'*' if o == h['best'] else ''} {v['control_steps']['mean']:.0f} "
                         f"({v['vs_random']['mean']:+.0f} ± {v['vs_random']['ci95']:.0f})"
                         for o, v in h["options"].items())
        counts = ", ".join(f"{o} {k}" for o, k in r["choice_counts"].items() if k)
        c, b = h["chosen"], h["best_minus_chosen"]
        print(f"{t} | {opts} | {counts} | {c['control_steps']['mean']:.0f} "
              f"({c['vs_random']['mean']:+.0f} ± {c['vs_random']['ci95']:.0f}) | "
              f"{b['mean']:+.0f} ± {b['ci95']:.0f} | {h['within_best']} | "
              f"{h['none_is_right']}")
    print(f"\ngoal (every target within the best): {d['goal_within_best_every_target']}")


def _spread(values, fmt):
    values = [v for v in values if v is not None]
    if not values:
        return ""
    lo, hi = min(values), max(values)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else (
        f"{fmt.format(lo)}-{fmt.format(hi)}")


def bench_spread():
    """The `bench tasks` and `bench rbm` rows as the range over the runs in results/bench_runs/
    (min-max of each run's figure; each run reports its fastest and median repetition)."""
    runs = sorted((RESULTS / "bench_runs").glob("run*"))
    tasks = [json.loads((r / "bench_tasks.json").read_text()) for r in runs
             if (r / "bench_tasks.json").exists()]
    rbms = [json.loads((r / "bench_rbm.json").read_text()) for r in runs
            if (r / "bench_rbm.json").exists()]
    if not (tasks or rbms):
        return
    loads = [t["load_average_1_5_15min"][w][0] for t in tasks + rbms for w in ("before", "after")]
    print(f"\n{len(tasks)} runs of bench tasks, {len(rbms)} of bench rbm; 1-minute load average "
          f"{min(loads):.1f}-{max(loads):.1f} on {tasks[0]['cpu_count'] if tasks else ''} cores")
    print("\nwhat | rbmtransfer (fastest rep) | peer (fastest rep) | ratio: fastest rep | "
          "ratio: median rep | goal")
    print("---|---|---|---|---|---")
    if tasks:
        m = lambda key: [t[key] / 1e6 for t in tasks]
        print("bench tasks: random-action Cart-Pole, 1024 envs x 1000 steps | "
              f"{_spread(m('project_steps_per_s'), '{:.1f}')} M steps/s | gymnasium vector "
              f"{_spread(m('gymnasium_vector_steps_per_s'), '{:.1f}')} M/s | "
              f"{_spread([t['ratio_vs_gymnasium'] for t in tasks], '{:.1f}')}x | "
              f"{_spread([t['median_ratio_vs_gymnasium'] for t in tasks], '{:.1f}')}x | 3x")
        if all(t["gymnax_steps_per_s"] for t in tasks):
            print("bench tasks: same, against gymnax | | gymnax "
                  f"{_spread(m('gymnax_steps_per_s'), '{:.1f}')} M/s | "
                  f"{_spread([t['ratio_vs_gymnax'] for t in tasks], '{:.1f}')}x | "
                  f"{_spread([t['median_ratio_vs_gymnax'] for t in tasks], '{:.1f}')}x | 5x")
    if rbms:
        n_dev = rbms[0].get("sweep_devices", 1)
        med = lambda key: [r["median_epoch_ms"][key] for r in rbms]
        rows = [("FTrRBM CD-1 epoch, IP->CP size, one seed", "jax_epoch_ms", "jax",
                 "ratio_single", ">= 1x"),
                (f"same, 32 seeds sharded over {n_dev} host devices, per seed",
                 "jax_sweep32_per_seed_epoch_ms", "jax_sweep32_per_seed", "ratio_sweep32",
                 ">= 3x"),
                ("same 32-seed sweep on one device, per seed",
                 "jax_sweep32_one_device_per_seed_epoch_ms", "jax_sweep32_one_device_per_seed",
                 "ratio_sweep32_one_device", "")]
        for label, key, med_key, ratio, goal in rows:
            median_ratio = [n / j for n, j in zip(med("numpy"), med(med_key))]
            print(f"bench rbm: {label} | {_spread([r[key] for r in rbms], '{:.1f}')} ms | NumPy "
                  f"{_spread([r['numpy_epoch_ms'] for r in rbms], '{:.1f}')} ms | "
                  f"{_spread([r[ratio] for r in rbms], '{:.2f}')}x | "
                  f"{_spread(median_ratio, '{:.2f}')}x | {goal}")
        print(f"bench rbm: full TrRBM epoch | "
              f"{_spread([r['jax_trrbm_epoch_ms'] for r in rbms], '{:.1f}')} ms | | | |")
        print("bench rbm: paper-size training to plateau, compile included | "
              f"{_spread([r['train_to_plateau_s'] for r in rbms], '{:.1f}')} s | paper: about "
              "3.5 minutes | | | <= 5 s")


def matrix(folder="matrix", what="Transfer matrix"):
    d = _load(f"{folder}/matrix.json")
    if d is None:
        return
    cols = ("guarded", "unguarded", "search_plus_target", "hand_coded")
    seeds = d.get("seeds") or list(range(d["n_seeds"]))
    goal = sorted({r["target"] for r in d["pairs"].values() if r.get("lower_is_better")})
    print(f"\n#### {what} ({d['n_seeds']} seeds, {seeds[0]}-{seeds[-1]}): mean control steps, "
          "and the paired difference against random target samples (mean ± 95% CI; in bold "
          "where significantly worse than random); on the L&P target also the seeds at the "
          "cap" + (f"; on the goal targets ({', '.join(goal)}) the steps are steps to the "
                   "goal, fewer is better" if goal else "") + "\n")
    print("pair | random | " + " | ".join(cols) + " | search informative | guard kept (seeds)")
    print("---|" * (len(cols) + 4))
    for pair, r in d["pairs"].items():
        rates = r.get("success_rate", {}) if r.get("bimodal") else {}
        at = lambda m: (f" [{rates[m]['count']}/{rates[m]['n']} at cap]" if m in rates else "")
        cells = []
        for m in cols:
            diff = r["paired_difference_vs_random"].get(m)
            if diff is None:
                cells.append("n/a")
                continue
            star = "**" if diff.get("significantly_worse_than_random",
                                    diff["significantly_below_random"]) else ""
            cells.append(f"{r['control_steps'][m]['mean']:.0f} ({star}{diff['mean']:+.0f} ± "
                         f"{diff['ci95']:.0f}{star}){at(m)}")
        rand = r["control_steps"]["random"]
        kept = ", ".join(f"{c.replace('_', ' ')} {k}" for c, k in r["guard_choice"].items()
                         if k)
        rules = r.get("guard_rule_per_seed")
        if rules and "teaching" in rules:
            kept += f" ({rules.count('teaching')} by the teaching rule)"
        if rules and "refused_by_mapping" in rules:
            kept += f" (the search's own verdict refused {rules.count('refused_by_mapping')})"
        print(f"{pair} | {_pm(rand['mean'], rand['ci95'])}{at('random')} | " + " | ".join(cells)
              + f" | {r['search_informative']}/{d['n_seeds']} | {kept}")
    skipped = d.get("skipped_pairs") or {}
    if skipped:
        print("\nskipped: " + "; ".join(f"{p} ({why})" for p, why in skipped.items()))
    if d.get("not_asked"):
        print(f"\nnot in this run: {', '.join(d['not_asked'])}")
    w = d["wall_s"]
    print(f"\nwall: {w['total']:.0f} s in all; per pair "
          + ", ".join(f"{p} {t:.0f} s" for p, t in w["per_pair"].items()))
    print(f"goals: {d['goals']}")


def identify():
    """`experiments/identify.py` on the reported seeds: does the search recover a secret
    transform of the cart-pole (4 variables) and of the twin cart-pole (8)?"""
    rows = []
    for rel, what in (("identify/identify_0_10.json", "cart-pole, 4 variables"),
                      ("identify/identify_twin_0_10.json", "twin cart-pole, 8 variables")):
        d = _load(rel)
        if d is None:
            continue
        v = d["variants"]["default"]
        per, n = v["per_seed"], len(v["per_seed"])
        exact = [r for r in per if r["exact"]]
        err = max((abs(x - 1) for r in exact for x in r["scale_over_truth"]), default=None)
        ratios = [r["ratio"] for r in per]
        rows.append(f"{what} | {d['seeds'][0]}-{d['seeds'][-1]} | {len(exact)}/{n} | "
                    f"{v['summary']['scales_within_10pct']}/{n} | "
                    + ("n/a" if err is None else f"{err:.1%}") + " | "
                    f"{sum(r['ambiguous'] for r in per)}/{n} | "
                    f"{v['summary']['confidently_wrong']}/{n} | "
                    f"{min(ratios):.2g}-{max(ratios):.2g} | {v['summary']['fit_s_per_seed']:.1f} s")
    if rows:
        print("pair | seeds | slots, signs, actions exact | every scale within 10% | "
              "largest scale error (exact fits) | flagged ambiguous | confidently wrong | "
              "score / null | fit time per seed, compile included")
        print("---|" * 9)
        print("\n".join(rows))


def _runs(values, fmt="{:.0f}"):
    """Each repetition's value, and the range where there are several."""
    text = ", ".join(fmt.format(v) for v in values)
    return text if len(values) < 2 else f"{text} (range {fmt.format(max(values) - min(values))})"


def compile_time(name="compile_time.json"):
    """`experiments/compile_time.py first-run` (`compile_time.json`) or `export`
    (`export_time.json`): `run ip-cp --seeds 1` on cold caches and again on the caches it
    filled, in each of the job's two modes (threefry unrolled or rolled; traced programs
    saved or traced again)."""
    d = _load(name)
    if d is None:
        return
    print("mode | first run, wall s | first run, CPU s | second run, wall s | "
          "second run, CPU s | load average before")
    print("---|" * 6)
    for mode in d["modes"]:
        recs = [r[mode] for r in d["runs"]]
        cell = lambda run, key: _runs([r[run][key] for r in recs])
        loads = _runs([r[run]["load_before"] for r in recs for run in ("first", "second")],
                      "{:.1f}")
        print(f"{mode} | {cell('first', 'wall_s')} | {cell('first', 'cpu_s')} | "
              f"{cell('second', 'wall_s')} | {cell('second', 'cpu_s')} | {loads}")
    same = all(r["same_control_steps"] for r in d["runs"])
    print(f"\n{d['repeats']} repetitions, taking turns; both modes gave the same control steps "
          f"on every repetition: {'yes' if same else 'no'}")


def chunk_time():
    """`experiments/compile_time.py chunks`: `run ip-cp` (20 seeds) cold, in one chunk and in
    its default chunks of 4: its wall time and when each chunk's partial results were written."""
    d = _load("chunk_time.json")
    if d is None:
        return
    print("chunking | wall s | CPU s | partial results written at (s) | agrees with the "
          "committed run")
    print("---|" * 5)
    for mode in d["modes"]:
        recs = [r[mode]["first"] for r in d["runs"]]
        marks = "; ".join(", ".join(f"{t:.0f}" for t in r["partial_written_at_s"]) or "none"
                          for r in recs)
        agrees = ", ".join(str(r.get("agrees")) for r in recs)
        print(f"{mode} | {_runs([r['wall_s'] for r in recs])} | "
              f"{_runs([r['cpu_s'] for r in recs])} | {marks} | {agrees}")


def main(section="all", *args):
    if section in ("all", "validate"):
        validate()
        validate_goal("mc3d")
        validate_goal("mc")
        validate_goal("acrobot")
        validate_goal("acrobot", "acrobot_box")
    if section in ("all", "figures"):
        figures("ip_cp")
        figures("mc_cp")
    if section in ("all", "align"):
        align("ip_cp")
        align("mc_cp")
    if section in ("all", "matrix"):
        matrix()
        matrix("matrix_fresh", "Transfer matrix on fresh seeds")
        matrix("matrix_heldout", "Transfer matrix on held-out seeds")
    if section in ("all", "identify"):
        identify()
    if section in ("all", "robustness"):
        robustness("ip")
        robustness("mc")
    if section in ("all", "bench"):
        bench()
        bench_spread()
    if section in ("all", "compile"):
        compile_time()
        compile_time("export_time.json")
        chunk_time()
    if section == "compile_time":
        compile_time()
    if section == "chunk_time":
        chunk_time()
    if section == "validate_goal":
        validate_goal(*args)
    if section in ("all", "mc3d_transfer"):
        mc3d_transfer()
    if section in ("all", "mc3d_online"):
        mc3d_online()
    if section in ("all", "select"):
        select()
        select("select_heldout")
    if section == "headline":
        headline()


if __name__ == "__main__":
    import sys

    main(*sys.argv[1:])
