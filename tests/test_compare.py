"""`rbmtransfer compare` and `run ... --compare`: a re-run against a committed result, as
statistics (rbmtransfer/compare.py)."""
import argparse
import json
import pathlib

import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import cli, compare
from rbmtransfer.jobs import report

RESULTS = pathlib.Path(__file__).parent.parent / "experiments" / "results"
METHODS = ("ftrrbm", "random", "search")
SAMPLES = (1000, 2000, 5000)


def _value(seed: int, i: int, j: int) -> float:
    """A method's control steps on a seed: a function of the seed number alone."""
    r = np.random.default_rng([seed, i, j])
    return float(np.float32(200.0 * (i + 1) + 10.0 * j + r.normal(0.0, 50.0)))


def _figures(seeds, *, experiment="ip_cp", methods=METHODS, samples=SAMPLES) -> dict:
    """A result shaped like experiments/results/ip_cp/ip_cp.json (its per-seed part)."""
    steps = {m: [[_value(s, i, j) for j in range(len(samples))] for s in seeds]
             for i, m in enumerate(methods)}
    iters = {m: [[int(np.random.default_rng([s, i, j, 1]).integers(5, 20))
                  for j in range(len(samples))] for s in seeds] for i, m in enumerate(methods)}
    return {"experiment": experiment, "n_seeds": len(seeds), "samples": list(samples),
            "methods": list(methods), "config": {"experiment": experiment, "small": False},
            "per_seed_values": {"seeds": list(seeds), "control_steps": steps,
                                "lspi_iterations": iters}}


def _matrix(seeds, *, with_seeds=True) -> dict:
    """A result shaped like experiments/results/matrix/matrix.json."""
    pairs = {}
    for k, pair in enumerate(("ip-cp", "mc-cp")):
        rows = {row: [round(_value(s, i, k), 1) for s in seeds]
                for i, row in enumerate(("random", "guarded", "unguarded"))}
        pairs[pair] = {"n_samples": 5000, "rows": list(rows), "per_seed_control_steps": rows,
                       **({"seeds": list(seeds)} if with_seeds else {})}
    return {"experiment": "matrix", "small": False, "n_seeds": len(seeds), "pairs": pairs}


def _robustness(seeds) -> dict:
    """A result shaped like experiments/results/robustness_ip/robustness_ip.json."""
    res = _figures(seeds, experiment="robustness_ip",
                   methods=("1000/ftrrbm", "500/ftrrbm", "random", "hand_coded"))
    res["small"] = False
    return res


def _write(tmp_path, name: str, res: dict) -> str:
    path = tmp_path / name
    path.write_text(json.dumps(res))
    return str(path)


def _shift(res: dict, metric: str, method: str, by, seeds=None) -> dict:
    """A copy of `res` with `by` added to one method's values (on `seeds`, default all)."""
    res = json.loads(json.dumps(res))
    psv = res["per_seed_values"]
    for k, s in enumerate(psv["seeds"]):
        if seeds is None or s in seeds:
            psv[metric][method][k] = [v + by for v in psv[metric][method][k]]
    return res


# ================================================================== the comparison


def test_an_identical_result_agrees_in_every_cell(tmp_path, capsys):
    res = _figures(range(20))
    c = compare.compare_results(res, res)
    assert c["agrees"] and not c["differing"]
    tol.exact(c["n_cells"], 2 * len(METHODS) * len(SAMPLES))
    tol.exact(c["cell_level"], 0.05 / c["n_cells"])  # Bonferroni over the cells
    cell = c["cells"]["control_steps/search@5000"]
    tol.exact(cell["paired_interval"], [0.0, 0.0])
    tol.exact(cell["mean_new"], cell["mean_ref"])
    path = _write(tmp_path, "ip_cp.json", res)
    assert cli.main(["compare", path, path]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert out.startswith(f"compare: agrees with {path}: 18 of 18 cells on 20 shared seeds")


def test_json_gives_every_cells_statistics(tmp_path, capsys):
    path = _write(tmp_path, "ip_cp.json", _figures(range(5)))
    assert cli.main(["compare", "--json", path, path, "--level", "0.01"]) == 0
    c = json.loads(capsys.readouterr().out)
    assert c["agrees"]
    tol.exact(c["level"], 0.01)
    for cell in c["cells"].values():
        assert set(cell) == {"n", "mean_new", "mean_ref", "ci95_new", "ci95_ref", "paired_mean",
                             "paired_interval", "rejects", "intervals_overlap", "agrees"}
        tol.exact(cell["n"], 5)


def test_a_method_shifted_beyond_its_interval_does_not_agree(tmp_path, capsys):
    ref = _figures(range(20))
    new = _shift(ref, "control_steps", "search", 500.0)
    c = compare.compare_results(new, ref)
    assert not c["agrees"]
    tol.exact(sorted(c["differing"]), [f"control_steps/search@{n}" for n in SAMPLES])
    cell = c["cells"]["control_steps/search@1000"]
    assert cell["rejects"] and not cell["intervals_overlap"]
    tol.within(cell["paired_mean"], 500.0, rtol=1e-4)
    new_path, ref_path = _write(tmp_path, "new.json", new), _write(tmp_path, "ref.json", ref)
    assert cli.main(["compare", new_path, ref_path]) == 1
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert out.startswith(f"compare: does NOT agree with {ref_path}: 3 of 18 cells differ")
    assert "control_steps/search@1000 (paired 500 +- 0" in out
    assert cli.main(["compare", "--json", new_path, ref_path]) == 1  # the same exit with --json
    assert not json.loads(capsys.readouterr().out)["agrees"]


def test_one_seed_with_another_outcome_agrees_and_every_seed_beyond_the_intervals_does_not():
    # As a re-run on another CPU where RL amplified rounding on one seed: neither the paired
    # test (one large difference among zeros) nor the intervals see a different method.
    ref = _figures(range(20))
    new = _shift(ref, "control_steps", "ftrrbm", 600.0, seeds={7})
    c = compare.compare_results(new, ref)
    cell = c["cells"]["control_steps/ftrrbm@2000"]
    assert not cell["rejects"] and cell["intervals_overlap"] and c["agrees"]
    # Every seed moved past both intervals: the means rule sees it too.
    gap = cell["ci95_new"] + cell["ci95_ref"]
    moved = compare.compare_results(_shift(ref, "control_steps", "ftrrbm", 2 * gap), ref)
    cell = moved["cells"]["control_steps/ftrrbm@2000"]
    assert cell["rejects"] and not cell["intervals_overlap"] and not moved["agrees"]
    assert "means" in compare.format_verdict(moved)


def test_other_seeds_are_compared_on_the_seeds_both_hold_matched_by_number(tmp_path, capsys):
    ref = _figures(range(20))
    new = _figures(range(29, 9, -1))  # seeds 10..29, in another order
    c = compare.compare_results(new, ref)
    assert c["agrees"]
    tol.exact(c["seeds"]["shared"], list(range(10, 20)))
    tol.exact(c["seeds"]["only_new"], list(range(20, 30)))
    tol.exact(c["seeds"]["only_reference"], list(range(10)))
    tol.exact(c["cells"]["control_steps/random@2000"]["n"], 10)
    assert cli.main(["compare", _write(tmp_path, "new.json", new),
                     _write(tmp_path, "ref.json", ref)]) == 0
    assert "compared on the 10 seeds they share" in capsys.readouterr().out


def test_last_digit_noise_on_every_value_agrees():
    ref = _figures(range(20))
    new = json.loads(json.dumps(ref))
    rng = np.random.default_rng(0)
    for metric in ("control_steps", "lspi_iterations"):
        for rows in new["per_seed_values"][metric].values():
            for row in rows:  # a float32 ulp or two, either way, on every value
                row[:] = [v * (1 + float(rng.uniform(-2.5e-7, 2.5e-7))) for v in row]
    c = compare.compare_results(new, ref)
    assert c["agrees"]
    assert not any(cell["rejects"] for cell in c["cells"].values())


def test_cells_and_nulls_in_one_file_only_are_reported():
    ref = _figures(range(20))
    new = _figures(range(20), methods=("ftrrbm", "random"), samples=(1000, 2000, 5000, 8000))
    new["per_seed_values"]["control_steps"]["random"][3][0] = None  # a NaN in one file
    c = compare.compare_results(new, ref)
    tol.exact(c["n_cells"], 2 * 2 * 3)
    assert "lspi_iterations/ftrrbm@8000" in c["cells_only_new"]
    assert "control_steps/search@1000" in c["cells_only_reference"]
    cell = c["cells"]["control_steps/random@1000"]
    assert cell["nulls_match"] is False and not cell["agrees"]
    tol.exact(cell["n"], 19)
    verdict = compare.format_verdict(c)
    assert "cells only in the new file" in verdict and "cells only in the reference" in verdict
    assert "nulls on other seeds" in verdict


def test_matrix_and_robustness_results():
    ref = _matrix(range(20))
    c = compare.compare_results(ref, _matrix(range(20), with_seeds=False))  # seeds 0..n-1
    assert c["agrees"]
    tol.exact(c["n_cells"], 6)
    new = json.loads(json.dumps(ref))
    new["pairs"]["mc-cp"]["per_seed_control_steps"]["guarded"] = [
        v + 400.0 for v in ref["pairs"]["mc-cp"]["per_seed_control_steps"]["guarded"]]
    c = compare.compare_results(new, ref)
    tol.exact(c["differing"], ["control_steps/guarded@mc-cp"])
    assert "control_steps/guarded@mc-cp" in compare.format_verdict(c)
    rob = _robustness(range(20))
    c = compare.compare_results(rob, rob)
    assert c["agrees"] and "control_steps/1000/ftrrbm@2000" in c["cells"]
    shifted = _shift(rob, "lspi_iterations", "500/ftrrbm", 30)
    c = compare.compare_results(shifted, rob)
    tol.exact(sorted(c["differing"]), sorted(f"lspi_iterations/500/ftrrbm@{n}" for n in SAMPLES))


def _select(seeds) -> dict:
    """One target's result shaped like experiments/results/select/select_cp.json."""
    nan = float("nan")
    per = {str(s): {".score": [_value(s, 0, 0) / 100, _value(s, 1, 0) / 100],
                    ".null_score": [_value(s, 2, 0) / 100, _value(s, 3, 0) / 100],
                    ".guard.choice": [0, 2],
                    ".guard.model_returns": [[_value(s, 4, k), nan, -_value(s, 5, k), nan]
                                             for k in range(2)]} for s in seeds}
    return {"target": "cp", "sources": ["ip", "mc"], "seeds": list(seeds), "per_seed": per,
            "config": {"experiment": "select", "small": False}}


def test_one_targets_select_result_compares_the_searches_and_the_guards_returns(tmp_path):
    ref = _select(range(20))
    c = compare.compare_results(ref, json.loads(json.dumps(ref)))
    assert c["agrees"] and c["experiment"] == "select"
    # 2 sources x (score, null score, the two candidates the guard compared); the two it
    # did not are null on every seed.
    tol.exact(c["n_cells"], 8)
    assert "model_returns/mc.target_data@cp" in c["cells"]
    assert "model_returns/ip.mixed@cp" in c["untested"]
    new = json.loads(json.dumps(ref))
    for v in new["per_seed"].values():
        v[".score"][1] *= 1.5
    c = compare.compare_results(new, ref)
    tol.exact(c["differing"], ["score/mc@cp"])
    summary = _write(tmp_path, "select.json", {"experiment": "select", "targets": {}})
    with pytest.raises(ValueError, match="select_<target>.json"):
        compare.load_result(summary)


# ================================================================== bad input


def _bad_cases(tmp_path):
    ip = _figures(range(20))
    ragged = _figures(range(20))
    ragged["per_seed_values"]["control_steps"]["random"][2] = [1.0]
    not_json = tmp_path / "broken.json"
    not_json.write_text("{\"experiment\": ")
    return {
        "missing": (str(tmp_path / "missing.json"), "no such file"),
        "not json": (str(not_json), "not JSON"),
        "not a result": (_write(tmp_path, "bench.json", {"compile_s": 3.0}), "expected a result"),
        "ragged": (_write(tmp_path, "ragged.json", ragged), "control_steps['random']"),
        "partial": (_write(tmp_path, "ip_cp.partial.json", {"partial": True, "per_seed": {}}),
                    "partial results"),
        "other experiment": (_write(tmp_path, "mc.json", _figures(range(20),
                                                                  experiment="mc_cp")),
                             "expected two results of the same experiment"),
        "no shared seeds": (_write(tmp_path, "late.json", _figures(range(20, 30))),
                            "share 0 seeds"),
        "small": (_write(tmp_path, "small.json", {**ip, "config": {"small": True}}),
                  "--small"),
    }


@pytest.mark.parametrize("case", ["missing", "not json", "not a result", "ragged", "partial",
                                  "other experiment", "no shared seeds", "small"])
def test_bad_input_exits_2_with_a_one_line_message_naming_the_file(case, tmp_path, capsys):
    path, message = _bad_cases(tmp_path)[case]
    ref = _write(tmp_path, "ip_cp.json", _figures(range(20)))
    assert cli.main(["compare", path, ref]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and captured.err.startswith("rbmtransfer: error: ")
    assert path in captured.err and message in captured.err


def test_a_bad_level_exits_2(tmp_path, capsys):
    path = _write(tmp_path, "ip_cp.json", _figures(range(3)))
    assert cli.main(["compare", path, path, "--level", "1.5"]) == 2
    assert "level must lie in (0, 1)" in capsys.readouterr().err


# ================================================================== the committed results


def test_the_committed_ip_cp_result_against_itself_and_the_amd_epyc_rerun():
    ref = compare.load_result(RESULTS / "ip_cp" / "ip_cp.json")
    c = compare.compare_results(ref, ref)
    assert c["agrees"]
    tol.exact([c["n_cells"], len(c["seeds"]["shared"])], [170, 20])  # 2 x 17 methods x 5 sizes
    amd = compare.load_result(RESULTS / "ip_cp" / "ip_cp_amd_epyc_workaround.json")
    c = compare.compare_results(amd, ref, reference_name="ip_cp.json")
    # A re-run on another CPU: no verdict asserted (README; the reply reports what it gives).
    tol.exact([c["n_cells"], len(c["seeds"]["shared"])], [170, 20])
    assert compare.format_verdict(c).startswith("compare: ")


# ================================================================== run --compare


@pytest.mark.parametrize("job", [["ip-cp"], ["mc-cp"], ["robustness"], ["matrix"]])
def test_run_compare_with_a_missing_reference_fails_before_any_work(job, tmp_path, capsys,
                                                                   compiles):
    counter = compiles()
    missing = str(tmp_path / "missing.json")
    out = tmp_path / "out"
    assert cli.main(["run", *job, "--compare", missing, "--out", str(out), "--quiet"]) == 2
    assert counter.count == 0 and not out.exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--compare {missing}: no such file" in err


def test_run_compare_with_a_reference_of_another_experiment_fails_before_any_work(
        tmp_path, capsys, compiles):
    counter = compiles()
    mc = _write(tmp_path, "mc_cp.json", _figures(range(20), experiment="mc_cp"))
    assert cli.main(["run", "ip-cp", "--compare", mc, "--out", str(tmp_path / "o")]) == 2
    assert counter.count == 0
    assert "is a result of mc_cp, expected one of ip_cp" in capsys.readouterr().err


def test_a_run_stores_the_comparison_with_a_reference_it_then_overwrites(tmp_path, capsys):
    # The job's last step (`write_results`) on a result file that is also the reference:
    # the reference was read first, so the re-run is compared with the old file.
    path = tmp_path / "ip_cp.json"
    old = _figures(range(20))
    path.write_text(json.dumps(old))
    args = argparse.Namespace(compare=str(path), quiet=False, json=False, small=False,
                              seeds=None)
    reference = report.read_reference(args, "ip_cp")
    new = {**_shift(old, "control_steps", "random", 250.0), "plots": []}
    res = report.write_results(new, path, lambda r: "the report", args, reference=reference)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "the report"
    assert lines[-1].startswith(f"compare: does NOT agree with {path}: 3 of 18 cells differ")
    written = json.loads(path.read_text())
    assert written["comparison"]["agrees"] is False
    tol.exact(res["comparison"], written["comparison"])  # the returned dict is the one written
    tol.exact(sorted(written["comparison"]["differing"]),
              [f"control_steps/random@{n}" for n in SAMPLES])


@pytest.mark.parametrize("agrees, status", [(True, 0), (False, 1)])
def test_a_run_exits_1_when_its_comparison_does_not_agree(agrees, status, monkeypatch):
    monkeypatch.setattr(cli, "_resolve",
                        lambda group, name: lambda args: {"comparison": {"agrees": agrees}})
    assert cli.main(["run", "ip-cp", "--quiet", "--compare", "ref.json"]) == status
