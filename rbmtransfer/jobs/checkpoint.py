"""A sweep's partial results on disk after every chunk, so that an interrupted job resumes.

`<name>.partial.json`, beside the job's result, holds the finished seeds' records
(`rbmtransfer.jobs.records`) and what a resumed run must match; the final `<name>.json` holds
the same `per_seed` block, and the partial file goes. A job uses it in four calls: `plan` ->
(`todo`, `record` per chunk) -> `results` -> `write_final` (`rbmtransfer.jobs.job`).
"""
from __future__ import annotations

import json
import os
import pathlib
from typing import Any, Callable, Iterable, Mapping, NamedTuple

import numpy as np

from rbmtransfer.environment import environment_info
from rbmtransfer.jobs import progress
from rbmtransfer.jobs.records import dumps, leaf_names, split, stack, write_json

__all__ = ["Plan", "add_wall", "check_fresh", "dumps", "finish", "partial_path", "plan",
           "progress_bar", "record", "results", "load", "save_partial", "split", "stack", "todo",
           "write_final", "write_json"]

_PARTIAL = ".partial.json"


def partial_path(path: str | os.PathLike) -> pathlib.Path:
    """The partial-results file of a result path: `.../ip_cp.json` -> `.../ip_cp.partial.json`.

    >>> str(partial_path("out/ip_cp.json"))
    'out/ip_cp.partial.json'
    """
    path = pathlib.Path(path)
    return path.with_name(path.stem + _PARTIAL)


def _other_environments(environments: Iterable[Mapping], current: Mapping | None) -> dict:
    # {"earlier_environments": [...]} of those unlike `current`, each once; {} if none.
    out: list = []
    for env in environments:
        if env is not None and env != current and env not in out:
            out.append(env)
    return {"earlier_environments": out} if out else {}


def save_partial(path: str | os.PathLike, config: Mapping[str, Any], seeds: Iterable[int],
                 done: Mapping[int, Mapping[str, np.ndarray]],
                 wall_s: Mapping[str, float] | None = None, *,
                 chunk: int | None = None,
                 earlier_environments: Iterable[Mapping] = ()) -> pathlib.Path:
    """Writes (atomically) the partial file of result `path`; returns its path.

    The file, written after every chunk of seeds:

        {"partial": true, "config": {...}, "seeds": [asked, in order], "dtypes": {leaf: dtype},
         "wall_s": {...}, "environment": {...}, "per_seed": {"<seed>": {leaf: value}, ...}}

    `per_seed` holds the records of the finished seeds (`records.split`), keyed by the
    integer seed alone (`rbmtransfer.sweep` keys a seed by its integer, so a seed's results
    do not depend on which chunk, or which run, computed it). When the last chunk is done
    the job writes its final `<name>.json` (the report, `"partial": false`, the same
    `per_seed` block; `write_final`) and removes the partial file. Every file is written to
    a temporary file in the same directory and renamed over the target, so an interruption
    never leaves a half-written file and a finished result is replaced only by a complete
    one. `environment` (`rbmtransfer.environment_info`) is that of the process that wrote
    the file and is not part of the configuration: a run may be resumed on another machine
    or after an upgrade; the environments of the earlier runs whose seeds a file holds,
    where they differ from the writer's, are listed in `earlier_environments`.

    Args:
        path: the job's final result path (`.../ip_cp.json`).
        config: JSON-able description of the run that `load` must match (experiment,
            preset, chunk, ...).
        seeds: all seeds asked for, in order.
        done: seed -> record of the finished seeds (`split`).
        wall_s: accumulated wall times (seconds) to carry over to a resumed run.
        chunk: the chunk size, the default of a resumed run (the same chunks give the same
            compiled program, so bit-identical results).
        earlier_environments: those of the runs that computed some of `done` (`Plan`).
    """
    env = environment_info()
    res = {"config": dict(config), "seeds": [int(s) for s in seeds],
           "seeds_done": len(done), "chunk": chunk, "wall_s": dict(wall_s or {}),
           "environment": env, **_other_environments(earlier_environments, env)}
    return write_json(partial_path(path), dumps(res, done, partial=True))


def _read(path: pathlib.Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"--resume: cannot read {str(path)!r}: {err}") from err


def load(path: str | os.PathLike, config: Mapping[str, Any], like=None
           ) -> tuple[dict[int, dict[str, np.ndarray]], dict]:
    """The finished seeds to resume from: the partial file of `path`, else `path` itself.

    Args:
        path: the job's final result path (`.../ip_cp.json`).
        config: the run's configuration; the file's must be equal (as JSON).
        like: the result's structure (`records.stack`'s); where given, every record must
          hold its leaves (a file of another version of the package may not).

    Returns:
        `(done, saved)`: seed -> record (arrays of the stored dtypes), and the file's
        top-level JSON (its `config`, `seeds`, `wall_s`, ...).

    Raises:
        ValueError: neither file holds per-seed results, or they were written for another
            configuration.
    """
    path = pathlib.Path(path)
    src = partial_path(path)
    if not src.exists():
        src = path
    if not src.exists():
        raise ValueError(f"--resume: no partial results at {str(partial_path(path))!r} "
                         f"(nor a result at {str(path)!r}) to resume from")
    saved = _read(src)
    if "per_seed" not in saved or "config" not in saved:
        raise ValueError(f"--resume: {str(src)!r} holds no per-seed results (written before "
                         "results were kept per seed); run without --resume")
    want = json.loads(json.dumps(dict(config)))
    if saved["config"] != want:
        diff = sorted(k for k in set(want) | set(saved["config"])
                      if want.get(k) != saved["config"].get(k))
        raise ValueError(f"--resume: {str(src)!r} was written for another configuration "
                         f"(differs in {diff}); run without --resume or with the same options")
    dtypes = saved.get("dtypes", {})
    done = {int(s): {name: np.asarray(v, dtype=dtypes.get(name)) for name, v in rec.items()}
            for s, rec in saved["per_seed"].items()}
    if like is not None:
        want_leaves = set(leaf_names(like))
        for s, rec in done.items():
            if set(rec) != want_leaves:
                diff = sorted(want_leaves ^ set(rec))
                raise ValueError(f"--resume: {str(src)!r} holds records of another version "
                                 f"of rbmtransfer (seed {s} differs in the leaves {diff}); "
                                 "run without --resume")
    return done, saved


def check_fresh(path: str | os.PathLike) -> None:
    """Refuses to start a run that would overwrite the partial results of an interrupted one.

    Raises:
        ValueError: `partial_path(path)` exists (resume it with --resume, or remove it).
    """
    src = partial_path(path)
    if src.exists():
        raise ValueError(f"{str(src)!r} holds the partial results of an interrupted run: "
                         "pass --resume to continue it, or remove the file to start over")


def finish(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Writes the final result `text` to `path` (atomically) and removes the partial file."""
    out = write_json(path, text)
    partial_path(path).unlink(missing_ok=True)
    return out


# --------------------------------------------------------------------------------------------
# A job's use of the above, in four calls: plan -> (todo, record per chunk) -> results ->
# write_final.


class Plan(NamedTuple):
    """A resumable run of a job.

    Attributes:
        path: the job's final result path (the partial file lies beside it).
        config: what a resumed run must match (JSON-able; not the seeds or the chunk).
        seeds: [n] uint32, all seeds asked for, in order.
        chunk: seeds per compiled call.
        done: seed -> record of the finished seeds (filled by `record`).
        wall_s: wall times carried over from the interrupted run(s).
        earlier_environments: the `environment` blocks of the run(s) resumed from.
    """
    path: pathlib.Path
    config: dict
    seeds: np.ndarray
    chunk: int
    done: dict
    wall_s: dict
    earlier_environments: tuple = ()


def plan(path: str | os.PathLike, config: Mapping[str, Any], *, seeds: int | None,
         default_seeds: int, chunk: int | None, default_chunk: int | Callable[[int], int],
         resume: bool, first_seed: int = 0) -> Plan:
    """Sets up a run: fresh (refusing to overwrite another run's partial results) or resumed.

    A resumed run takes its seed count and chunk from the file unless given, and keeps its
    finished seeds; `--seeds` may ask for more (or fewer) seeds than the file holds. A fresh
    run's chunk is at most its seed count (`sweep.run` pads every call to the chunk).

    Args:
        path: the job's final result path.
        config: the run's configuration (must equal the file's when resuming).
        seeds: seed count asked for (`--seeds`), None for the default.
        default_seeds: the job's default seed count.
        chunk: seeds per call asked for (`--chunk`), None for the default.
        default_chunk: the job's default chunk (from its memory budget), or a function of
            the seed count giving it.
        resume: continue from the partial file (or a finished result) of `path`.
        first_seed: the seeds are `first_seed, ..., first_seed + seeds - 1`. A job that
          offers it puts it in `config` too, so that a resume refuses another first seed.

    Returns:
        The `Plan`.

    >>> import tempfile, pathlib
    >>> p = plan(pathlib.Path(tempfile.mkdtemp()) / "r.json", {"a": 1}, seeds=None,
    ...          default_seeds=3, chunk=None, default_chunk=2, resume=False)
    >>> p.seeds.tolist(), p.chunk, todo(p).tolist()
    ([0, 1, 2], 2, [0, 1, 2])
    """
    path = pathlib.Path(path)
    done, wall, saved = {}, {}, {}
    if resume:
        done, saved = load(path, config)
        wall = dict(saved.get("wall_s") or {})
    else:
        check_fresh(path)
    earlier = (*saved.get("earlier_environments", ()), saved.get("environment"))
    if seeds is None:
        seeds = len(saved["seeds"]) if "seeds" in saved else default_seeds
    if chunk is None and saved.get("chunk"):
        chunk = saved["chunk"]  # the same calls as the interrupted run: the same program
    else:
        if chunk is None:
            chunk = default_chunk(seeds) if callable(default_chunk) else default_chunk
        chunk = min(chunk, seeds)
    if isinstance(first_seed, bool) or not isinstance(first_seed, (int, np.integer)) or not (
            0 <= first_seed and first_seed + seeds <= 2 ** 32):
        raise ValueError(f"first_seed must be an integer >= 0 (seeds are uint32), got "
                         f"{first_seed!r}")
    seeds_arr = np.arange(first_seed, first_seed + seeds, dtype=np.uint32)
    return Plan(path, json.loads(json.dumps(dict(config))), seeds_arr,
                int(chunk), done, wall, tuple(e for e in earlier if e is not None))


def progress_bar(desc: str, p: Plan, enabled: bool):
    """A tqdm bar on stderr counting seeds: finished (resumed ones included) / asked."""
    done = sum(1 for s in p.seeds.tolist() if s in p.done)
    return progress.bar(desc, len(p.seeds), enabled, initial=done)


def todo(p: Plan) -> np.ndarray:
    """The asked seeds not yet finished, in order: [k] uint32 (maybe empty)."""
    return np.asarray([s for s in p.seeds.tolist() if s not in p.done], dtype=np.uint32)


def add_wall(a: Mapping[str, float], b: Mapping[str, float]) -> dict:
    """Sums two wall-time dicts key by key (a resumed run adds to the interrupted one's).

    >>> add_wall({"total": 1.0, "x": 2.0}, {"total": 0.5})
    {'total': 1.5, 'x': 2.0}
    """
    out = dict(a)
    for k, v in b.items():
        out[k] = out.get(k, 0.0) + v
    return out


def record(p: Plan, block: Iterable[int], tree, wall_s: Mapping[str, float]) -> None:
    """Adds a finished chunk's results to `p.done` and rewrites the partial file.

    Args:
        p: the plan.
        block: the chunk's `k` seeds.
        tree: the chunk's results, leaves `[k, ...]`.
        wall_s: this run's wall times so far (added to the carried-over ones).
    """
    p.done.update(split(block, tree))
    save_partial(p.path, p.config, p.seeds, p.done, add_wall(p.wall_s, wall_s),
                 chunk=p.chunk, earlier_environments=p.earlier_environments)


def results(p: Plan, like):
    """All asked seeds' results, stacked in order (`stack`): leaves `[n, ...]` NumPy."""
    return stack(p.seeds.tolist(), p.done, like)


def write_final(p: Plan, res: Mapping[str, Any]) -> pathlib.Path:
    """Writes the final result (report `res` plus `config`, `chunk`, `seeds`,
    `earlier_environments` where the resumed runs' differ from `res["environment"]`, and the
    asked seeds' `per_seed` records, `"partial": false`) atomically, and removes the partial
    file."""
    done = {s: p.done[s] for s in p.seeds.tolist()}
    other = _other_environments(p.earlier_environments, res.get("environment"))
    return finish(p.path, dumps({**res, **other, "config": p.config, "chunk": p.chunk,
                                 "seeds": p.seeds.tolist()}, done, partial=False))
