"""A sweep's per-seed records, as arrays and as JSON, and atomic writes of result files.

A record is one seed's results: leaf name (`jax.tree_util.keystr` of its path in the job's
result pytree) -> array. In JSON its values are nested lists that restore the stored dtype
exactly (a float32 widened to a JSON double reads back to the same float32; NaN and
infinity, which strict JSON lacks, are written as the strings "nan", "inf" and "-inf").
"""
from __future__ import annotations

import json
import os
import pathlib
import tempfile
from typing import Any, Iterable, Mapping

import jax
import numpy as np

__all__ = ["dumps", "leaf_names", "split", "stack", "write_json"]


def write_json(path: str | os.PathLike, text: str) -> pathlib.Path:
    """Writes `text` to `path` atomically: a temporary file in the same directory, renamed.

    A reader (or an interrupted writer) sees the old file or the new one, never a part.

    >>> import tempfile, pathlib
    >>> p = write_json(pathlib.Path(tempfile.mkdtemp()) / "r.json", '{"a": 1}')
    >>> p.read_text()
    '{"a": 1}'
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file private (0600); a result file gets the usual permissions.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _leaves(tree) -> list[tuple[str, Any]]:
    return [(jax.tree_util.keystr(p), x)
            for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]]


def leaf_names(like) -> list[str]:
    """The leaf names of a result structure, as `split` names a record's leaves."""
    return [name for name, _ in _leaves(like)]


def split(seeds: Iterable[int], tree) -> dict[int, dict[str, np.ndarray]]:
    """Per-seed records of a batched result: seed -> {leaf name: `leaf[i]`}.

    Args:
        seeds: the `k` integer seeds of the batch, in order.
        tree: pytree of arrays, each leaf `[k, ...]`.

    Returns:
        dict int seed -> dict leaf name -> NumPy array (the leaf without its seed axis).

    >>> done = split([5, 7], {"x": np.array([[1.0], [2.0]])})
    >>> sorted(done), done[7]["['x']"].tolist()
    ([5, 7], [2.0])
    """
    seeds = [int(s) for s in seeds]
    leaves = [(name, np.asarray(x)) for name, x in _leaves(tree)]
    for name, x in leaves:
        if x.ndim == 0 or x.shape[0] != len(seeds):
            raise ValueError(f"leaf {name} must have a leading axis of {len(seeds)} seeds, "
                             f"got shape {x.shape}")
    return {s: {name: x[i] for name, x in leaves} for i, s in enumerate(seeds)}


def stack(seeds: Iterable[int], done: Mapping[int, Mapping[str, np.ndarray]], like):
    """The batched result of `seeds` (in order) from per-seed records; inverse of `split`.

    Args:
        seeds: integer seeds, each a key of `done`.
        done: seed -> {leaf name: array}, as `split` (or `load`) returns.
        like: a pytree with the result's structure (its leaves are not used, e.g. the
            field names: `MyResult(*MyResult._fields)`; not None, an empty subtree).

    Returns:
        The pytree of `like`'s structure with NumPy leaves `[len(seeds), ...]`.

    >>> stack([7, 5], split([5, 7], {"x": np.array([1.0, 2.0])}), {"x": "x"})
    {'x': array([2., 1.])}
    """
    names = leaf_names(like)
    seeds = [int(s) for s in seeds]
    missing = [s for s in seeds if s not in done]
    if missing:
        raise ValueError(f"no results for seeds {missing[:10]}")
    for s in seeds:
        if set(done[s]) != set(names):
            raise ValueError(f"seed {s} holds leaves {sorted(done[s])}, expected {names}")
    treedef = jax.tree_util.tree_structure(like)
    return jax.tree_util.tree_unflatten(
        treedef, [np.stack([done[s][name] for s in seeds]) for name in names])


def _tolist(x: np.ndarray):
    # Strict JSON has no NaN or infinity: those become the strings "nan", "inf", "-inf",
    # which np.asarray(..., dtype=float32) parses back.
    if not np.issubdtype(x.dtype, np.floating) or np.isfinite(x).all():
        return x.tolist()
    flat = x.reshape(-1)
    obj = flat.astype(object)
    bad = ~np.isfinite(flat)
    obj[bad] = [repr(float(v)) for v in flat[bad]]
    return obj.reshape(x.shape).tolist()


def _payload(done: Mapping[int, Mapping[str, np.ndarray]]) -> tuple[dict, dict]:
    dtypes, per_seed = {}, {}
    for s in sorted(done):
        rec = {}
        for name, x in done[s].items():
            x = np.asarray(x)
            dtypes[name] = str(x.dtype)
            rec[name] = _tolist(x)
        per_seed[str(s)] = rec
    return dtypes, per_seed


def dumps(res: Mapping[str, Any], done: Mapping[int, Mapping[str, np.ndarray]], *,
          partial: bool) -> str:
    """JSON text of a report `res` with `partial`, `dtypes` and the `per_seed` records.

    The report is indented as the jobs always wrote it; each seed's record takes one line.

    >>> print(dumps({"n": 1}, {3: {"x": np.float32(0.5)}}, partial=True))
    {
     "n": 1,
     "partial": true,
     "dtypes": {
      "x": "float32"
     },
     "per_seed": {
      "3": {"x": 0.5}
     }
    }
    """
    dtypes, per_seed = _payload(done)
    if "per_seed" in res:
        raise ValueError("a report must not hold its own 'per_seed' entry (the records go there)")
    marker = "\x00per_seed\x00"   # a string no report holds: replaced by the records
    head = json.dumps({**res, "partial": partial, "dtypes": dtypes, "per_seed": marker},
                      indent=1)
    body = ",\n".join(f"  {json.dumps(s)}: {json.dumps(rec, allow_nan=False)}"
                      for s, rec in per_seed.items())
    return head.replace(json.dumps(marker), "{\n" + body + "\n }" if body else "{}")
