"""`save` and `load`: a trained mapping's state, config, kind and library version in ONE
`.npz` file (`rbmtransfer.io.fileformat` gives the format and the version policy).
"""
from __future__ import annotations

import datetime
import json
import os
import pathlib
import tempfile
from typing import Any, Iterable
from typing import Mapping as MappingT

import numpy as np

from rbmtransfer.io.fileformat import (
    FORMAT,
    FORMAT_VERSION,
    META,
    bad_file,
    check_meta,
    check_path,
    check_version,
    leaf_name,
    library_version,
    read,
)
from rbmtransfer.io.tree import build, compare, decode_leaves, encode


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray) and o.ndim == 0:
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")


def save(path, state, *, kind: str, config: MappingT[str, Any] | None = None,
         overwrite: bool = False) -> pathlib.Path:
    """Saves a trained mapping's state with its kind, config and library version in one file.

    The file is written to a temporary file in the same folder and moved into place in one
    step, so a failure never leaves a half-written file and never clobbers an existing one.
    An existing `path` is refused unless `overwrite=True`.

    Args:
        path: destination; must end in `.npz`; its folder must exist.
        state: the pytree to save (e.g. what `Mapping.fit` returns): nested NamedTuples,
            dataclasses, tuples, lists, str-keyed dicts, None, Python scalars and arrays
            (jax or NumPy, any numeric dtype incl. bfloat16, and PRNG key arrays).
        kind: the model kind, e.g. `"ftrrbm"`; checked by `load(..., kind=...)`.
        config: JSON-able dict of the settings that produced the state (NumPy scalars are
            converted); stored verbatim.
        overwrite: replace an existing file.

    Returns:
        The path written, as a `pathlib.Path`.

    Raises:
        ValueError: bad path, existing file without `overwrite`, non-JSON-able config, or a
            state leaf that cannot be saved (the message gives the leaf's path).

    >>> import tempfile, pathlib
    >>> import jax, jax.numpy as jnp
    >>> from typing import NamedTuple
    >>> class Params(NamedTuple):
    ...     w: jax.Array
    ...     b: jax.Array
    >>> tmp = pathlib.Path(tempfile.mkdtemp()) / "model.npz"
    >>> _ = save(tmp, Params(jnp.ones((2, 3)), jnp.zeros(3)), kind="demo", config={"lr": 0.1})
    >>> state, meta = load(tmp, like=Params(jnp.zeros((2, 3)), jnp.zeros(3)))
    >>> state.w.shape, meta["kind"], meta["config"]
    ((2, 3), 'demo', {'lr': 0.1})
    """
    path = check_path(path)
    if not isinstance(kind, str) or not kind:
        raise ValueError(f"kind must be a non-empty string, got {kind!r}")
    config = {} if config is None else config
    if not isinstance(config, MappingT):
        raise ValueError(f"config must be a dict, got {type(config).__name__}")
    try:
        config_json = json.loads(json.dumps(dict(config), default=_json_default))
    except (TypeError, ValueError) as err:
        raise ValueError(f"config must be JSON-serialisable: {err}") from err
    if not isinstance(overwrite, bool):
        raise ValueError(f"overwrite must be True or False, got {overwrite!r}")
    if not path.parent.is_dir():
        raise ValueError(f"path {str(path)!r}: folder {str(path.parent)!r} does not exist")
    if path.exists() and not overwrite:
        raise ValueError(f"path {str(path)!r} already exists; pass overwrite=True to replace it")

    arrays: list[np.ndarray] = []
    tree = encode(state, "", arrays)
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION,
            "library_version": library_version(), "kind": kind, "config": config_json,
            "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec="seconds"),
            "tree": tree}
    members = {leaf_name(i): a for i, a in enumerate(arrays)}
    members[META] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, allow_pickle=False, **members)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:  # a hard link never replaces a file created since the check above
                os.link(tmp, path)
            except FileExistsError:
                raise ValueError(f"path {str(path)!r} already exists; pass overwrite=True "
                                 "to replace it") from None
            except OSError:  # file systems without hard links
                if path.exists():
                    raise ValueError(f"path {str(path)!r} already exists; pass "
                                     "overwrite=True to replace it") from None
                os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load(path, *, like=None, kind: str | None = None, allowed: Iterable[type] = (),
         allow_version_mismatch: bool = False) -> tuple[Any, dict]:
    """Loads a model file written by `save`; checks integrity, version, kind and shapes.

    Args:
        path: a `.npz` file written by `save`.
        like: optional template pytree (e.g. freshly initialised params of the expected size).
            Every leaf's shape and dtype, every class and every static value must match;
            otherwise a `ValueError` lists each difference with the leaf's path, the expected
            and the found value. Its classes are also allowed for reconstruction.
        kind: if given, the file's model kind must equal it.
        allowed: extra NamedTuple/dataclass classes (outside `rbmtransfer`) the file may name.
        allow_version_mismatch: load a file from another release series with a warning
            instead of an error.

    Returns:
        `(state, meta)`: the state pytree (array leaves saved from NumPy come back as NumPy
        arrays, all others as jax arrays; Python scalars and strings as themselves) and a
        dict with `kind`, `config`, `version` (the library version that wrote the file),
        `format_version` and `created_utc`.

    Raises:
        ValueError: missing, truncated, corrupted or foreign file; wrong kind; version from
            another release series; a class not allowed; or a mismatch with `like`.
    """
    path = check_path(path)
    if kind is not None and not isinstance(kind, str):
        raise ValueError(f"kind must be a string or None, got {kind!r}")
    registry = {}
    for cls in allowed:
        if not isinstance(cls, type):
            raise ValueError(f"allowed must hold classes, got {cls!r}")
        registry[f"{cls.__module__}:{cls.__qualname__}"] = cls
    want = None if like is None else encode(like, "", [], registry)  # also registers its classes
    if not path.is_file():
        raise ValueError(f"no model file at {str(path)!r}")
    meta, arrays = read(path)
    check_meta(path, meta)
    check_version(path, meta["library_version"], allow_version_mismatch)
    if kind is not None and meta["kind"] != kind:
        raise ValueError(f"{str(path)!r} holds a {meta['kind']!r} model, expected kind {kind!r}")
    # Malformed metadata that passed the zip CRC (a hand-edited file) must still give a clear
    # error: any lookup/type failure while walking the recorded tree is reported as such.
    try:
        leaves = decode_leaves(path, meta["tree"], arrays)
        if want is not None:
            problems: list[str] = []
            compare(want, meta["tree"], "", problems)
            if problems:
                raise ValueError(f"{str(path)!r} does not match the template:\n  "
                                 + "\n  ".join(problems))
        state = build(meta["tree"], "", leaves, registry)
    except (KeyError, TypeError, AttributeError, IndexError) as err:
        raise bad_file(path, f"its tree structure is malformed "
                              f"({type(err).__name__}: {err})") from err
    info = {"kind": meta["kind"], "config": meta["config"], "version": meta["library_version"],
            "format_version": meta["format_version"], "created_utc": meta.get("created_utc")}
    return state, info

