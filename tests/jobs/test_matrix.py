"""`rbmtransfer run matrix`: its pairs, its smoke run, its resume, its goals and its errors."""
import argparse
import contextlib
import importlib.util
import io
import json
import shutil

import jax
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import cli, guard
from rbmtransfer.jobs import checkpoint, matrix, matrix_seed

SMOKE_PAIR = "lp-cp"  # the LSPI-learnt source, a hand-coded map with the force sign kept


def _args(out, **kw):
    base = dict(seeds=2, json=True, quiet=True, out=str(out), small=True, save=None,
                load=None, chunk=None, resume=False, pairs=SMOKE_PAIR, first_seed=None)
    return argparse.Namespace(**{**base, **kw})


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The CLI's `--json` smoke run: stdout holds the JSON object and nothing else."""
    out = tmp_path_factory.mktemp("matrix")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        status = cli.main(["run", "matrix", "--small", "--pairs", SMOKE_PAIR, "--seeds", "2",
                           "--json", "--no-compile-cache", "--out", str(out)])
    assert status == 0
    return json.loads(stdout.getvalue()), out


def test_the_matrix_covers_the_pairs_the_issue_names():
    sources = {matrix.PAIRS[p][0] for p in matrix.PAIRS}
    targets = {matrix.PAIRS[p][1] for p in matrix.PAIRS}
    assert len(matrix.PAIRS) >= 8 and len(sources) >= 3 and len(targets) >= 3
    assert {"ip-cp", "mc-cp", "lp-cp", "ip-cpgym", "ip-lp", "ip-gxcp"} <= set(matrix.PAIRS)


def test_every_cell_of_sources_by_targets_is_a_pair_or_skipped_with_a_reason():
    cells = {f"{s}-{t}" for s in matrix.SOURCES for t in matrix.TARGETS}
    assert cells == set(matrix.PAIRS) | set(matrix.SKIPPED)
    assert not set(matrix.PAIRS) & set(matrix.SKIPPED)
    assert all(len(why) > 10 for why in matrix.SKIPPED.values())
    assert len(matrix.SOURCES) >= 5 and len(matrix.TARGETS) >= 7
    # A source wider than its target is searched by the beam, which drops variables.
    setup = matrix.make_pair_setup("mc3d-mcgym", matrix.SMALL)
    assert setup.pair.source.state_dim == 4 and setup.pair.target.state_dim == 2


@pytest.mark.parametrize("source", ["mc", "mc3d", "acrobot"])
def test_a_goal_sources_greedy_samples_run_long_enough_to_reach_the_goal(key, source):
    # 2000 samples from 8 environments (250 steps each) reach the goal; from the default
    # 100 environments (20 steps each) no episode leaves the valley (or the bottom).
    if source == "acrobot":
        pytest.importorskip("gymnax")
    setup = matrix.make_pair_setup({"mc": "mc-mc3d", "mc3d": "mc3d-mcgym",
                                    "acrobot": "acrobot-cp"}[source])
    assert setup.source_spec.num_envs == 8
    k_src, k_pol, k_greedy = jax.random.split(key, 3)
    if source == "mc":  # SARSA's policy: a short training run is enough to pump
        setup = setup._replace(preset=setup.preset._replace(sarsa_episodes=100))
    src, greedy = matrix_seed.source_data(k_src, k_pol, k_greedy, setup, 2000)
    assert src.shape == (setup.source_spec.n_random, 2 * setup.pair.source.state_dim + 1)
    assert int(greedy.terminated_t.sum()) >= 2
    short = setup._replace(source_spec=setup.source_spec._replace(num_envs=None))
    _, greedy_short = matrix_seed.source_data(k_src, k_pol, k_greedy, short, 2000)
    assert int(greedy_short.terminated_t.sum()) == 0


@pytest.mark.parametrize("pair", list(matrix.PAIRS))
def test_every_pair_builds_with_its_rows(pair):
    if matrix.missing_package(pair):
        pytest.skip(f"needs {matrix.missing_package(pair)}")
    setup = matrix.make_pair_setup(pair, matrix.SMALL)
    has_hand = matrix.PAIRS[pair][2] is not None
    assert setup.rows == tuple(r for r in matrix.ROWS if has_hand or r != "hand_coded")
    if matrix.TARGETS[matrix.PAIRS[pair][1]].learner == "lp":
        assert setup.lspi_config.ridge == 1e-8 and setup.lspi_config.solver == "qr"
    if matrix.TARGETS[matrix.PAIRS[pair][1]].learner == "acrobot":
        assert setup.lspi_config.ridge == 3e-3 and setup.basis.num_features == 1 + 5 ** 4


def test_the_smoke_run_writes_per_seed_rows_the_guard_and_the_heat_map(smoke):
    res, out = smoke
    r = res["pairs"][SMOKE_PAIR]
    assert r["rows"] == list(matrix.ROWS)
    for m in matrix.ROWS:
        assert len(r["per_seed_control_steps"][m]) == 2
        assert all(np.isfinite(r["per_seed_control_steps"][m]))
    assert sum(r["guard_choice"].values()) == 2
    assert all(c in guard.CANDIDATES for c in r["guard_choice_per_seed"])
    assert all(d.startswith("guard ") for d in r["guard_describe_per_seed"])
    assert all(x in guard.RULES for x in r["guard_rule_per_seed"])
    assert r["bimodal"] is False and set(r["success_rate"]) == set(matrix.ROWS)
    assert res["first_seed"] == 0 and res["seeds"] == [0, 1]
    assert all(res["skipped_pairs"][c] == why for c, why in matrix.SKIPPED.items())
    assert SMOKE_PAIR not in res["not_asked"] and "ip-cp" in res["not_asked"]
    assert isinstance(res["goals"]["describe_consistent"], bool)
    assert set(r["paired_difference_vs_random"]) == set(matrix.ROWS) - {"random"}
    assert (out / "matrix.png").stat().st_size > 0
    on_disk = json.loads((out / "matrix.json").read_text())
    assert on_disk["pairs"][SMOKE_PAIR]["per_seed_control_steps"] == r["per_seed_control_steps"]
    assert on_disk["environment"]["versions"]["jax"]
    assert on_disk["development"] == json.loads(json.dumps(matrix.DEVELOPMENT))
    per_pair = json.loads((out / f"matrix_{SMOKE_PAIR}.json").read_text())
    assert sorted(per_pair["per_seed"]) == ["0", "1"] and per_pair["partial"] is False


def test_resume_adds_a_seed_and_keeps_the_earlier_ones(smoke, tmp_path):
    # Resumed in a copy: the smoke run's own files stay as the other tests read them.
    res, out = smoke
    copy = shutil.copytree(out, tmp_path / "matrix")
    more = matrix.matrix_job(_args(copy, seeds=3, resume=True))
    before = res["pairs"][SMOKE_PAIR]["per_seed_control_steps"]
    after = more["pairs"][SMOKE_PAIR]["per_seed_control_steps"]
    assert more["n_seeds"] == 3
    assert all(after[m][:2] == before[m] for m in matrix.ROWS)


def test_resume_refuses_another_first_seed(smoke, tmp_path):
    _, out = smoke
    copy = shutil.copytree(out, tmp_path / "matrix")
    with pytest.raises(ValueError, match="first_seed"):
        matrix.matrix_job(_args(copy, resume=True, first_seed=1000))
    with pytest.raises(ValueError, match="--first-seed must be"):
        matrix.matrix_job(_args(copy, first_seed=-1))


def test_first_seed_shifts_the_seeds(tmp_path):
    p = checkpoint.plan(tmp_path / "r.json", {"first_seed": 1000}, seeds=3, default_seeds=20,
                        chunk=None, default_chunk=5, resume=False, first_seed=1000)
    tol.exact(p.seeds, np.array([1000, 1001, 1002], np.uint32))
    tol.exact(checkpoint.todo(p), p.seeds)


def test_an_unknown_pair_names_the_valid_ones(capsys):
    assert cli.main(["run", "matrix", "--pairs", "ip-cp,cp-ip", "--small"]) == 2
    err = capsys.readouterr().err
    assert "cp-ip" in err and all(p in err for p in matrix.PAIRS)


def test_pairs_given_to_another_job_is_an_error(capsys):
    assert cli.main(["run", "ip-cp", "--pairs", "ip-cp", "--small"]) == 2
    assert "unrecognized arguments: --pairs" in capsys.readouterr().err
    assert cli.main(["run", "ip-cp", "--first-seed", "1000", "--small"]) == 2
    assert "unrecognized arguments: --first-seed" in capsys.readouterr().err


def test_without_gymnax_the_default_pairs_leave_the_gymnax_pair_out(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name: None if name == "gymnax" else real(name))
    assert matrix.check_pairs(None) == tuple(p for p in matrix.PAIRS
                                             if "gxcp" not in p and "acrobot" not in p)
    assert matrix.missing_package("ip-gxcp") == "gymnax"
    assert matrix.missing_package("acrobot-cp") == "gymnax"  # a source's package too
    assert matrix.check_pairs("ip-gxcp") == ("ip-gxcp",)  # asked for: its setup says why


def test_check_pairs_keeps_the_matrix_order():
    assert matrix.check_pairs("ip-lp, ip-cp") == ("ip-cp", "ip-lp")
    if matrix.missing_package("ip-gxcp") is None:
        assert matrix.check_pairs(None) == tuple(matrix.PAIRS)
    with pytest.raises(ValueError, match="valid pairs"):
        matrix.check_pairs("")


def _summary(guarded, unguarded, hand=None, at_cap=None):
    """A pair's summary with paired differences (mean, low, high) as given; `at_cap`
    (guarded, random) seeds at the cap of a bimodal target."""
    def d(mean, lo, hi):
        return {"mean": mean, "low": lo, "high": hi, "significantly_below_random": hi < 0,
                "significantly_above_random": lo > 0}
    rows = {"guarded": d(*guarded), "unguarded": d(*unguarded)}
    steps = {"random": {"mean": 1000.0}, "guarded": {"mean": 1000.0 + guarded[0]}}
    if hand is not None:
        steps["hand_coded"] = {"mean": hand}
    out = {"paired_difference_vs_random": rows, "control_steps": steps}
    if at_cap is not None:
        out["bimodal"] = True
        out["success_rate"] = {m: {"count": k, "n": 20} for m, k in zip(("guarded", "random"),
                                                                         at_cap)}
    return out


def test_goals_worked_by_hand():
    pairs = {"ip-cp": _summary((900, 600, 1200), (900, 600, 1200), hand=2300),
             "lp-cp": _summary((-50, -200, 100), (-1100, -1300, -900)),
             "ip-lp": _summary((-300, -500, -100), (-300, -500, -100), at_cap=(9, 10))}
    g = matrix.goals(pairs)
    # ip-lp: 700 < 900 and its interval below 0; lp-cp: 950 >= 900.
    assert g["never_hurts"] == {"ip-cp": True, "lp-cp": True, "ip-lp": False}
    assert g["success_rate_kept"] == {"ip-lp": False}     # 9 < 10 seeds at the cap
    assert g["describe_consistent"] is True
    assert g["no_negative_transfer"] is False       # ip-lp's guarded interval lies below 0
    assert g["gains_kept"] == {"ip-cp": True, "ip-cpgym": None}   # 1900 >= 0.8 * 2300
    assert g["guard_earns_its_place"] == ["lp-cp"]
    pairs["ip-cp"] = _summary((700, 600, 800), (0, -10, 10), hand=2300)   # 1700 < 1840
    assert matrix.goals(pairs)["gains_kept"]["ip-cp"] is False


def test_goals_read_fewer_steps_as_better_on_a_steps_to_goal_target():
    # Mountain Car 3D counts steps to the goal: a difference below 0 is a gain.
    def lower(guarded, unguarded):
        out = _summary(guarded, unguarded)
        out["lower_is_better"] = True
        for d in out["paired_difference_vs_random"].values():
            d["significantly_worse_than_random"] = d["significantly_above_random"]
            d["significantly_better_than_random"] = d["significantly_below_random"]
        return out

    pairs = {"mc-mc3d": lower((-300, -500, -100), (400, 200, 600))}
    g = matrix.goals(pairs)
    assert g["no_negative_transfer"] is True and g["never_hurts"] == {"mc-mc3d": True}
    assert g["guard_earns_its_place"] == ["mc-mc3d"]
    # 1150 steps against random's 1000: more than 10% more, its interval above 0 (worse).
    pairs = {"mc-mc3d": lower((150, 50, 250), (150, 50, 250))}
    g = matrix.goals(pairs)
    assert g["no_negative_transfer"] is False and g["never_hurts"] == {"mc-mc3d": False}
    assert g["guard_earns_its_place"] == []
    setup = matrix.make_pair_setup("mc-mc3d", matrix.SMALL)
    assert setup.target_spec.lower_is_better and setup.rows == (
        "random", "guarded", "unguarded", "search_plus_target")
    assert setup.guarded.fit is not None and setup.target_spec.guard_horizon == 4000


def test_success_rate_worked_by_hand():
    # Per-seed means over the evaluation starts: a seed is at the cap only when every start
    # reached it (3000); 2999.9 had one start fall short.
    steps = np.array([3000.0, 2999.9, 6.0, 3000.0, 7.0])
    sr = matrix.success_rate(steps, 3000)
    tol.exact((sr["count"], sr["n"], sr["rate"]), (2, 5, 0.4))
    # Wilson 95%: (p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z = 1.96.
    z = 1.959964
    mid, half = (0.4 + z * z / 10) / (1 + z * z / 5), z * np.sqrt(
        0.24 / 5 + z * z / 100) / (1 + z * z / 5)
    tol.same_math((sr["low"], sr["high"]), (mid - half, mid + half), terms=tol.MIN_TERMS)
    tol.exact(matrix.success_rate(np.zeros(3), 3000)["low"], 0.0)


# The words now, and those of records written before they named terminal states.
@pytest.mark.parametrize("no_end", ["a terminal state", "a failure"])
def test_describe_consistent_catches_a_kept_set_that_never_fails(no_end):
    pairs = {"ip-lp": _summary((0, -1, 1), (0, -1, 1))}
    pairs["ip-lp"]["guard_describe_per_seed"] = [
        f"guard kept the transferred set ...; it never shows the learner {no_end}; ..."]
    assert matrix.goals(pairs)["describe_consistent"] is False
    pairs["ip-lp"]["guard_describe_per_seed"] = [f"guard REFUSED ...; it never shows the "
                                                 f"learner {no_end}; ..."]
    assert matrix.goals(pairs)["describe_consistent"] is True


def test_only_the_lp_target_is_bimodal_and_only_the_goal_tasks_count_steps_to_a_goal():
    tol.exact({t: s.bimodal for t, s in matrix.TARGETS.items()},
              {"cp": False, "cpgym": False, "gxcp": False, "lp": True, "mc3d": False,
               "mcgym": False, "acrobot": False})
    assert [t for t, s in matrix.TARGETS.items() if s.lower_is_better] == [
        "mc3d", "mcgym", "acrobot"]
