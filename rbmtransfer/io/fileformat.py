"""The model file: its format, reading it back, and the version policy.

Format (format_version 1): an uncompressed NumPy `.npz` (a zip of `.npy` arrays, written
with `allow_pickle=False` and read the same way, so loading a file never runs code) holding

- `leaf_00000`, `leaf_00001`, ...: the array leaves of the state pytree, in tree order;
- `__meta__`: UTF-8 JSON (as a uint8 array) with `format`, `format_version`,
  `library_version`, `kind`, `config` (any JSON-able dict), `created_utc`, and `tree`: the
  pytree's structure (`rbmtransfer.io.tree` describes its nodes).

Version policy: a file written by a different release series (major version, or minor version
while the major version is 0) raises `ValueError` unless `allow_version_mismatch=True`, which
downgrades it to a warning; a different version in the same series only warns.
"""
from __future__ import annotations

import json
import os
import pathlib
import warnings

import numpy as np

from rbmtransfer import _version

FORMAT = "rbmtransfer-model"
FORMAT_VERSION = 1
META = "__meta__"
_SUFFIX = ".npz"


def library_version() -> str:
    return _version.__version__


def leaf_name(i: int) -> str:
    return f"leaf_{i:05d}"


def check_path(path) -> pathlib.Path:
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"path must be a file path, got {type(path).__name__}")
    path = pathlib.Path(path)
    if path.suffix != _SUFFIX:
        raise ValueError(f"path {str(path)!r} must end in {_SUFFIX!r} (rbmtransfer model files "
                         "are .npz archives)")
    return path


def bad_file(path, why) -> ValueError:
    return ValueError(f"{str(path)!r} is not a valid rbmtransfer model file: {why}")


def read(path: pathlib.Path):
    """Reads meta and all leaves eagerly (npz members are lazy) inside one error guard."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            if not hasattr(npz, "files"):
                raise ValueError("not an .npz archive")
            names = set(npz.files)
            if META not in names:
                raise ValueError("it has no metadata entry (not written by rbmtransfer.io.save)")
            raw = npz[META]
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise ValueError("its metadata entry is not UTF-8 bytes")
            meta = json.loads(raw.tobytes().decode("utf-8"))
            arrays = {n: npz[n] for n in names if n != META}
    except Exception as err:  # noqa: BLE001 - every reading failure becomes a clear ValueError
        raise bad_file(path, f"{type(err).__name__}: {err}") from err
    return meta, arrays


def check_meta(path, meta):
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise bad_file(path, f"its metadata does not say format {FORMAT!r}")
    fv = meta.get("format_version")
    if not isinstance(fv, int) or isinstance(fv, bool) or fv < 1:
        raise bad_file(path, f"bad format_version {fv!r}")
    if fv > FORMAT_VERSION:
        raise ValueError(f"{str(path)!r} uses model file format {fv}, newer than this library's "
                         f"format {FORMAT_VERSION}; upgrade rbmtransfer to read it")
    for key, typ in (("library_version", str), ("kind", str), ("config", dict), ("tree", dict)):
        if not isinstance(meta.get(key), typ):
            raise bad_file(path, f"metadata field {key!r} is missing or not a {typ.__name__}")


def _series(version: str):
    parts = version.split(".")
    try:
        major, minor = int(parts[0]), int(parts[1]) if len(parts) > 1 else 0
    except ValueError:
        return version
    return (major, minor) if major == 0 else (major,)


def check_version(path, found: str, allow_mismatch: bool):
    current = library_version()
    if found == current:
        return
    msg = f"{str(path)!r} was saved by rbmtransfer {found}; this is rbmtransfer {current}"
    if _series(found) != _series(current) and not allow_mismatch:
        raise ValueError(f"{msg}: the release series differ, so the model may not load "
                         "correctly; pass allow_version_mismatch=True to load it anyway")
    warnings.warn(msg, UserWarning, stacklevel=3)

