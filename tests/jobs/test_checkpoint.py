"""Tests for rbmtransfer.jobs.checkpoint: per-seed records, partial files, resume."""
import json
import os
from typing import NamedTuple

import numpy as np
import pytest
import tolerance as tol

from rbmtransfer.jobs import checkpoint


class Res(NamedTuple):
    steps: np.ndarray  # [n, 2] float32
    its: np.ndarray    # [n] int32
    ok: np.ndarray     # [n, 3] bool


LIKE = {"res": Res(*Res._fields), "curve": "curve"}


def _batch(seeds):
    rng = np.random.default_rng(int(sum(seeds)))
    n = len(seeds)
    steps = rng.normal(size=(n, 2)).astype(np.float32)
    steps[0, 1] = np.nan  # NaN and inf survive the JSON round trip
    return {"res": Res(steps, rng.integers(0, 40, n).astype(np.int32), rng.random((n, 3)) > 0.5),
            "curve": np.where(np.arange(n * 4).reshape(n, 4) == 1, np.float32(np.inf),
                              np.arange(n * 4, dtype=np.float32).reshape(n, 4) / np.float32(3))}


def _equal(a, b):
    for x, y in zip(a["res"] + (a["curve"],), b["res"] + (b["curve"],)):
        assert x.dtype == y.dtype and x.shape == y.shape
        tol.exact(x, y)  # records only split, stacked, written and read: copied data


def test_split_stack_round_trip_in_any_seed_order():
    seeds = [4, 9, 2]
    batch = _batch(seeds)
    done = checkpoint.split(seeds, batch)
    assert sorted(done) == [2, 4, 9]
    _equal(checkpoint.stack(seeds, done, LIKE), batch)
    back = checkpoint.stack([2, 4], done, LIKE)
    tol.exact(back["res"].its, batch["res"].its[[2, 0]])
    with pytest.raises(ValueError, match="no results for seeds"):
        checkpoint.stack([2, 5], done, LIKE)
    with pytest.raises(ValueError, match="leading axis"):
        checkpoint.split([1, 2], batch)


def test_partial_file_round_trip_is_exact(tmp_path):
    path = tmp_path / "job.json"
    config = {"experiment": "x", "chunk": 2, "preset": {"sizes": [1, 2]}}
    seeds = [0, 1, 2, 3, 4]
    done = checkpoint.split([0, 1], _batch([0, 1]))
    written = checkpoint.save_partial(path, config, seeds, done, {"total": 1.5})
    assert written == tmp_path / "job.partial.json" and not path.exists()
    def strict(constant):
        raise AssertionError(f"not strict JSON: {constant}")

    saved = json.loads(written.read_text(), parse_constant=strict)
    assert saved["per_seed"]["0"]["['res'].steps"][1] == "nan"
    assert saved["partial"] is True and saved["seeds"] == seeds and saved["seeds_done"] == 2
    assert set(saved["per_seed"]) == {"0", "1"}  # keyed by the integer seed
    got, meta = checkpoint.load(path, config)
    assert meta["wall_s"] == {"total": 1.5}
    _equal(checkpoint.stack([0, 1], got, LIKE), checkpoint.stack([0, 1], done, LIKE))
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]  # no temporary left


def test_resume_refuses_other_configuration_and_missing_files(tmp_path):
    path = tmp_path / "job.json"
    with pytest.raises(ValueError, match="no partial results"):
        checkpoint.load(path, {"a": 1})
    checkpoint.save_partial(path, {"a": 1, "small": True}, [0], checkpoint.split([0], _batch([0])))
    with pytest.raises(ValueError, match=r"another configuration \(differs in \['small'\]\)"):
        checkpoint.load(path, {"a": 1, "small": False})
    path.write_text(json.dumps({"n_seeds": 20}))  # an old result without per-seed records
    os.unlink(checkpoint.partial_path(path))
    with pytest.raises(ValueError, match="no per-seed results"):
        checkpoint.load(path, {"a": 1, "small": True})


def test_resume_refuses_records_of_another_version_before_any_work(tmp_path):
    """A file whose records lack a leaf of this version's result (a field added since) is
    refused when it is loaded, not when the new seeds are stacked after running."""
    path = tmp_path / "job.json"
    checkpoint.save_partial(path, {"a": 1}, [0, 1], checkpoint.split([0, 1], _batch([0, 1])))
    done, _ = checkpoint.load(path, {"a": 1}, like=LIKE)
    assert sorted(done) == [0, 1]
    newer = {**LIKE, "added": "added"}
    with pytest.raises(ValueError, match=r"another version .*differs in the leaves .*added"):
        checkpoint.load(path, {"a": 1}, like=newer)


def test_check_fresh_and_finish_never_lose_finished_results(tmp_path):
    path = tmp_path / "job.json"
    path.write_text('{"finished": "earlier run"}')
    checkpoint.check_fresh(path)  # a finished result alone does not block a new run
    done = checkpoint.split([0], _batch([0]))
    checkpoint.save_partial(path, {"a": 1}, [0, 1], done)
    assert json.loads(path.read_text()) == {"finished": "earlier run"}  # not clobbered
    with pytest.raises(ValueError, match="--resume"):
        checkpoint.check_fresh(path)
    checkpoint.finish(path, checkpoint.dumps({"config": {"a": 1}, "n": 2}, done, partial=False))
    assert not checkpoint.partial_path(path).exists()
    final = json.loads(path.read_text())
    assert final["partial"] is False and final["n"] == 2
    # A finished result with per-seed records can be resumed from (to add seeds).
    got, _ = checkpoint.load(path, {"a": 1})
    assert sorted(got) == [0]


def test_write_json_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "r.json"
    path.write_text("old")

    with pytest.raises(TypeError):
        checkpoint.write_json(path, 3)  # not text: fails inside the temporary file
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["r.json"]


def test_plan_record_results_and_write_final_resume_where_it_stopped(tmp_path):
    path = tmp_path / "job.json"
    config = {"experiment": "x"}
    p = checkpoint.plan(path, config, seeds=5, default_seeds=20, chunk=2, default_chunk=8,
                        resume=False)
    assert p.seeds.tolist() == [0, 1, 2, 3, 4] and p.chunk == 2
    checkpoint.record(p, [0, 1], _batch([0, 1]), {"total": 2.0})
    # Interrupted here. The resumed run takes the seed count and the chunk from the file.
    with pytest.raises(ValueError, match="--resume"):
        checkpoint.plan(path, config, seeds=None, default_seeds=20, chunk=None,
                        default_chunk=8, resume=False)
    q = checkpoint.plan(path, config, seeds=None, default_seeds=20, chunk=None,
                        default_chunk=8, resume=True)
    assert q.seeds.tolist() == [0, 1, 2, 3, 4] and q.chunk == 2 and q.wall_s == {"total": 2.0}
    assert checkpoint.todo(q).tolist() == [2, 3, 4]
    checkpoint.record(q, [2, 3, 4], _batch([2, 3, 4]), {"total": 1.0})
    assert checkpoint.todo(q).size == 0
    got = checkpoint.results(q, LIKE)
    tol.exact(got["res"].its[:2], _batch([0, 1])["res"].its)
    tol.exact(got["res"].its[2:], _batch([2, 3, 4])["res"].its)
    checkpoint.write_final(q, {"n_seeds": 5})
    final = json.loads(path.read_text())
    assert final["partial"] is False
    assert sorted(final["per_seed"], key=int) == ["0", "1", "2", "3", "4"]
    assert final["config"] == config and final["chunk"] == 2
    assert not checkpoint.partial_path(path).exists()
    assert final["seeds"] == [0, 1, 2, 3, 4]
    again = checkpoint.plan(path, config, seeds=None, default_seeds=20, chunk=None,
                            default_chunk=8, resume=True)
    assert again.seeds.tolist() == [0, 1, 2, 3, 4] and checkpoint.todo(again).size == 0
    # More seeds on top of a finished run: only the new ones are left to do.
    more = checkpoint.plan(path, config, seeds=7, default_seeds=20, chunk=None,
                           default_chunk=8, resume=True)
    assert checkpoint.todo(more).tolist() == [5, 6]


def test_environment_is_recorded_but_not_compared_on_resume(tmp_path, monkeypatch):
    path, config = tmp_path / "job.json", {"experiment": "x"}
    old = {"versions": {"jax": "0.0.1"}}  # the machine of the interrupted run
    monkeypatch.setattr(checkpoint, "environment_info", lambda: old)
    p = checkpoint.plan(path, config, seeds=4, default_seeds=20, chunk=2, default_chunk=8,
                        resume=False)
    checkpoint.record(p, [0, 1], _batch([0, 1]), {"total": 1.0})
    partial = json.loads(checkpoint.partial_path(path).read_text())
    assert partial["environment"] == old and "earlier_environments" not in partial
    monkeypatch.undo()
    # Resumed elsewhere: accepted; the files name this run's environment and the earlier one.
    q = checkpoint.plan(path, config, seeds=None, default_seeds=20, chunk=None,
                        default_chunk=8, resume=True)
    checkpoint.record(q, [2], _batch([2]), {"total": 1.0})
    now = checkpoint.environment_info()
    partial = json.loads(checkpoint.partial_path(path).read_text())
    assert partial["environment"] == now and partial["earlier_environments"] == [old]
    r = checkpoint.plan(path, config, seeds=None, default_seeds=20, chunk=None,
                        default_chunk=8, resume=True)
    checkpoint.record(r, [3], _batch([3]), {"total": 1.0})
    checkpoint.write_final(r, {"environment": now})
    final = json.loads(path.read_text())
    assert final["environment"] == now and final["earlier_environments"] == [old]  # once


def test_progress_bar_counts_resumed_seeds_out_of_those_asked(tmp_path):
    p = checkpoint.plan(tmp_path / "job.json", {}, seeds=5, default_seeds=20, chunk=2,
                        default_chunk=8, resume=False)
    p.done.update(checkpoint.split([0, 1, 9], _batch([0, 1, 9])))  # 9 was not asked for
    bar = checkpoint.progress_bar("job", p, enabled=True)  # on stderr
    assert (bar.n, bar.total) == (2, 5)
    bar.update(2)
    assert bar.n == 4
    bar.close()
