"""The `run` jobs' package: `rbmtransfer.jobs`, and its old name `rbmtransfer.experiments`."""
import argparse
import importlib
import json

import pytest

import rbmtransfer.jobs
from rbmtransfer.jobs.job import JobSpec, Sweep, check_args, run_job

OLD_MODULES = ("aligned", "checkpoint", "figures", "matrix", "offline", "online", "preset",
               "progress", "report", "robustness", "validate")


@pytest.mark.parametrize("name", OLD_MODULES)
def test_the_old_package_name_gives_the_same_module_objects(name):
    new = importlib.import_module(f"rbmtransfer.jobs.{name}")
    old = importlib.import_module(f"rbmtransfer.experiments.{name}")
    assert old is new
    package = importlib.import_module("rbmtransfer.experiments")
    assert getattr(package, name) is new


def test_the_old_package_name_keeps_the_jobs():
    from rbmtransfer import experiments
    from rbmtransfer.experiments.matrix import matrix_job

    assert matrix_job is rbmtransfer.jobs.matrix_job
    for job in ("ip_cp_job", "mc_cp_job", "matrix_job", "robustness_job"):
        assert getattr(experiments, job) is getattr(rbmtransfer.jobs, job)


def _args(out, **kw):
    base = dict(seeds=3, json=True, quiet=True, out=str(out), small=False, save=None,
                load=None, chunk=2, resume=False, first_seed=None)
    return argparse.Namespace(**{**base, **kw})


def _toy_spec(calls, names=("toy",), **kw):
    """A job whose per-seed result is `2 * seed` (one sweep per name), run by `run_job` like
    the real ones."""
    def run(todo, *, chunk, bar, on_chunk):
        for start in range(0, len(todo), chunk):
            block = todo[start:start + chunk]
            calls.append(block.tolist())
            on_chunk(block, {"x": 2.0 * block}, {"total": 1.0})
            bar.update(len(block))
        return {"total": 1.0}

    def summarise(raw):
        return {"x": raw["result"]["x"].tolist(), "seeds": raw["seeds"].tolist(),
                "n_before": raw["n_before"]}

    def sweeps(a):
        return [Sweep(name=name, desc=name, config={"toy": name}, run=run, like={"x": "x"},
                      summarise=summarise) for name in names]

    return JobSpec(**{"name": "toy", "command": "toy", "sweeps": sweeps,
                      "plot": lambda res, out: [], "report": lambda res: "", "chunk": 2, **kw})


def test_run_job_runs_plans_records_and_resumes_a_sweep(tmp_path):
    calls = []
    res = run_job(_toy_spec(calls), _args(tmp_path))
    assert res["x"] == [0.0, 2.0, 4.0] and calls == [[0, 1], [2]]
    on_disk = json.loads((tmp_path / "toy.json").read_text())
    assert on_disk["partial"] is False and sorted(on_disk["per_seed"]) == ["0", "1", "2"]
    # --resume with more seeds runs only the new ones, in the file's chunks.
    more = run_job(_toy_spec(calls), _args(tmp_path, seeds=5, chunk=None, resume=True))
    assert more["x"] == [0.0, 2.0, 4.0, 6.0, 8.0] and more["n_before"] == 3
    assert calls[2:] == [[3, 4]]


def test_the_default_chunk_is_the_memory_budgets_at_most_max_chunk(tmp_path):
    from rbmtransfer.jobs import figures

    calls = []
    tiny = 1e3  # bytes a seed: the memory budget alone would take every seed in one chunk
    run_job(_toy_spec(calls, seed_bytes=tiny), _args(tmp_path / "a", seeds=7, chunk=None))
    assert calls == [list(range(7))]
    calls.clear()
    run_job(_toy_spec(calls, seed_bytes=tiny, max_chunk=3),
            _args(tmp_path / "b", seeds=7, chunk=None))
    assert calls == [[0, 1, 2], [3, 4, 5], [6]]
    assert figures.MAX_CHUNK["ip_cp"] == 4  # make run: 20 seeds in 5 chunks


def test_run_job_gathers_several_sweeps(tmp_path):
    calls = []
    spec = _toy_spec(calls, names=("toy_a", "toy_b"), first_seed=True,
                     gather=lambda a, summaries, t: {"n": len(summaries),
                                                     "first": summaries[0]["seeds"][0]})
    res = run_job(spec, _args(tmp_path, first_seed=10))
    assert res["n"] == 2 and res["first"] == 10 and calls == [[10, 11], [12]] * 2
    for name in ("toy_a", "toy_b", "toy"):
        assert json.loads((tmp_path / f"{name}.json").read_text())


def test_run_job_lets_each_finished_sweeps_programs_go(tmp_path, monkeypatch):
    # A job of many sweeps must not hold every program it compiled (each maps memory
    # regions, and the process has a limit on them), so the caches are cleared between.
    import jax

    calls = []
    monkeypatch.setattr(jax, "clear_caches", lambda: calls.append("cleared"))
    run_job(_toy_spec(calls, names=("toy_a", "toy_b", "toy_c"), gather=lambda a, s, t: {}),
            _args(tmp_path))
    assert calls == [[0, 1], [2], "cleared", [0, 1], [2], "cleared", [0, 1], [2]]


@pytest.mark.parametrize("kw, spec_kw, message", [
    ({"seeds": 0}, {}, "^--seeds must be a positive integer, got 0$"),
    ({"seeds": 1}, {"least_seeds": 2}, "^--seeds must be at least 2 for a paired interval"),
    ({"save": "maps.npz"}, {"refuse": ("save", "load")}, "^--save is not supported by the toy"),
    ({"first_seed": -1}, {"first_seed": True}, "^--first-seed must be an integer >= 0"),
])
def test_check_args_names_the_option(tmp_path, kw, spec_kw, message):
    with pytest.raises(ValueError, match=message):
        check_args(_toy_spec([], **spec_kw), _args(tmp_path, **kw))


def test_check_args_ignores_first_seed_where_the_job_has_none(tmp_path):
    assert check_args(_toy_spec([]), _args(tmp_path, first_seed=7)).first_seed == 0
