"""`rbmtransfer run select`: source selection per matrix target, judged in hindsight by the
matrix's per-seed results (here a hand-written small matrix), and its errors before any
compile."""
import json

import numpy as np
import tolerance as tol

from rbmtransfer import cli
from rbmtransfer.jobs.matrix_pairs import SMALL
from rbmtransfer.jobs.select import targets_of
from rbmtransfer.jobs.select_summary import hindsight

PAIRS = ("ip-cp", "mc-cp")
SEEDS = (0, 1)
# Per seed: guarded steps of each pair, and random (shared by a target's pairs).
GUARDED = {"ip-cp": [60.0, 70.0], "mc-cp": [20.0, 31.0]}
RANDOM = [20.0, 30.0]


def write_matrix(folder, pairs=PAIRS, preset=SMALL, seeds=SEEDS):
    """Small matrix results as `run matrix --small` writes them (the fields select reads)."""
    rows = ["random", "guarded", "unguarded", "search_plus_target"]
    for pair in pairs:
        per_seed = {str(s): {".control_steps": [RANDOM[i], GUARDED[pair][i], 0.0, 0.0],
                             ".guard.choice": 0} for i, s in enumerate(seeds)}
        res = {"pair": pair, "rows": rows, "per_seed": per_seed,
               "config": {"experiment": "matrix", "pair": pair, "small": True,
                          "preset": preset._asdict(), "first_seed": 0}}
        (folder / f"matrix_{pair}.json").write_text(json.dumps(res))


def test_hindsight_worked_by_hand():
    steps = {"none": np.array([10.0, 12.0, 11.0]), "a": np.array([30.0, 33.0, 29.0]),
             "b": np.array([11.0, 12.0, 12.0])}
    right = hindsight(["a", "a", "a"], steps, ["a", "b", "none"])
    assert right["best"] == "a" and right["within_best"] and right["helping_sources"] == ["a"]
    tol.exact(right["best_minus_chosen"]["mean"], 0.0)
    wrong = hindsight(["b", "b", "none"], steps, ["a", "b", "none"])
    # The choice gained 2/3 of a step on average against a's 19.7: the intervals are apart.
    assert not wrong["within_best"] and wrong["chose_none"] == 1
    assert wrong["best_minus_chosen"]["low"] > 0
    nothing = hindsight(["none"] * 3, {"none": steps["none"], "b": steps["b"]}, ["b", "none"])
    assert nothing["none_is_right"] and nothing["within_best"]
    # Steps to a goal (Mountain Car 3D): the fewest are best, and a source helps below 0.
    goal = hindsight(["b", "b", "b"], steps, ["a", "b", "none"], lower_is_better=True)
    assert goal["best"] == "none" and goal["helping_sources"] == [] and goal["none_is_right"]
    fewer = {"none": steps["a"], "a": steps["none"], "b": steps["b"]}
    assert hindsight(["a"] * 3, fewer, ["a", "b", "none"], True)["helping_sources"] == ["a", "b"]


def test_targets_group_the_pairs_in_matrix_order():
    assert targets_of(("ip-cp", "ip-lp", "lp-cp")) == {"cp": ("ip-cp", "lp-cp"),
                                                       "lp": ("ip-lp",)}


def test_a_missing_or_mismatched_matrix_is_named_before_any_compile(tmp_path, capsys,
                                                                    compiles):
    counter = compiles()
    base = ["run", "select", "--small", "--pairs", ",".join(PAIRS), "--seeds", "2",
            "--out", str(tmp_path / "out"), "--quiet"]
    assert cli.main(base + ["--matrix", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--matrix:" in err and "matrix_ip-cp.json not found" in err
    assert "run matrix --pairs ip-cp,mc-cp --seeds 2 --first-seed 0 --small" in err
    write_matrix(tmp_path, preset=SMALL._replace(cap=7))
    assert cli.main(base + ["--matrix", str(tmp_path)]) == 2
    assert "was run with the preset" in capsys.readouterr().err
    write_matrix(tmp_path, seeds=(5, 6))
    assert cli.main(base + ["--matrix", str(tmp_path)]) == 2
    assert "lacks seeds [0, 1]" in capsys.readouterr().err
    assert counter.count == 0


def test_the_small_run_ranks_each_seed_and_judges_it(tmp_path, capsys):
    write_matrix(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["run", "select", "--small", "--pairs", ",".join(PAIRS), "--seeds", "2",
                     "--matrix", str(tmp_path), "--out", str(out), "--json", "--quiet"]) == 0
    res = json.loads(capsys.readouterr().out)
    cp = res["targets"]["cp"]
    assert cp["sources"] == ["ip", "mc"] and len(cp["choice_per_seed"]) == 2
    assert all(c in ("ip", "mc", "none") for c in cp["choice_per_seed"])
    assert all(r.startswith(("chose ", "none: ")) for r in cp["reason_per_seed"])
    h = cp["hindsight"]
    # The hand-written matrix: ip's guarded row is the best (65 mean steps).
    assert h["best"] == "ip" and set(h["options"]) == {"ip", "mc", "none"}
    assert isinstance(res["goal_within_best_every_target"], bool)
    assert (out / "select.json").exists() and (out / "select_cp.json").exists()
