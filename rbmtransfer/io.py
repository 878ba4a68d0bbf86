"""Saved models: a trained mapping's state, config, kind and library version in ONE .npz file.

File format (format_version 1): an uncompressed NumPy `.npz` (a zip of `.npy` arrays, written
with `allow_pickle=False` and read the same way, so loading a file never runs code) holding

- `leaf_00000`, `leaf_00001`, ...: the array leaves of the state pytree, in tree order;
- `__meta__`: UTF-8 JSON (as a uint8 array) with `format`, `format_version`,
  `library_version`, `kind`, `config` (any JSON-able dict), `created_utc`, and `tree`: the
  pytree's structure, each node one of
  `namedtuple` / `dataclass` (class `module` + `qualname` + `fields` + `children`),
  `tuple`, `list`, `dict` (string keys), `none`, `static` (a Python str/int/float/bool kept
  as is), or `leaf` (`index`, `shape`, `dtype`, SHA-256 of the bytes).

PRNG key arrays are stored as their key data plus the key implementation's name; dtypes that
NumPy does not know natively (bfloat16) are stored as same-width unsigned integers and viewed
back. Every leaf's shape, dtype and checksum are checked on load (the zip CRC also guards
every member), so a truncated or altered file gives a `ValueError`, never a crash inside
NumPy or JAX.

Classes are rebuilt by name only from the `rbmtransfer` package (imported by module path),
from the classes found in a `like` template, or from an explicit `allowed` list: a file can
never make `load` import an arbitrary module.

Version policy: a file written by a different release series (major version, or minor version
while the major version is 0) raises `ValueError` unless `allow_version_mismatch=True`, which
downgrades it to a warning; a different version in the same series only warns.
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib
import importlib
import json
import os
import pathlib
import re
import tempfile
import warnings
from typing import Any, Iterable
from typing import Mapping as MappingT

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _version

__all__ = ["save", "load", "FORMAT_VERSION"]

FORMAT = "rbmtransfer-model"
FORMAT_VERSION = 1
_META = "__meta__"
_SUFFIX = ".npz"
_PACKAGE = "rbmtransfer"
_MODULE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def _library_version() -> str:
    return _version.__version__


def _is_namedtuple(x) -> bool:
    return isinstance(x, tuple) and hasattr(type(x), "_fields")


def _leaf_name(i: int) -> str:
    return f"leaf_{i:05d}"


def _describe_leaf(node) -> str:
    return f"{node['dtype']}{list(node['shape'])}"


# ----------------------------------------------------------------------------------- encoding

def _encode(x, path: str, arrays: list, classes: dict | None = None):
    """Returns the JSON node for pytree `x`, appending its array leaves (NumPy) to `arrays`."""
    if x is None:
        return {"type": "none"}
    if _is_namedtuple(x) or (dataclasses.is_dataclass(x) and not isinstance(x, type)):
        cls = type(x)
        if classes is not None:
            classes[f"{cls.__module__}:{cls.__qualname__}"] = cls
        if _is_namedtuple(x):
            fields, values, kind = list(cls._fields), list(x), "namedtuple"
        else:
            fields = [f.name for f in dataclasses.fields(x)]
            values, kind = [getattr(x, f) for f in fields], "dataclass"
        return {"type": kind, "module": cls.__module__, "qualname": cls.__qualname__,
                "fields": fields,
                "children": [_encode(v, f"{path}.{f}", arrays, classes)
                             for f, v in zip(fields, values)]}
    if isinstance(x, (tuple, list)):
        return {"type": type(x).__name__ if type(x) in (tuple, list) else _unsupported(x, path),
                "children": [_encode(v, f"{path}[{i}]", arrays, classes) for i, v in enumerate(x)]}
    if isinstance(x, dict):
        keys = list(x)
        if not all(isinstance(k, str) for k in keys):
            raise ValueError(f"state{path}: dict keys must be strings to be saved, got {keys!r}")
        return {"type": "dict", "keys": keys,
                "children": [_encode(x[k], f"{path}[{k!r}]", arrays, classes) for k in keys]}
    if isinstance(x, (str, bool, int, float)) and not isinstance(x, np.generic):
        return {"type": "static", "value": x, "pytype": type(x).__name__}
    if isinstance(x, jax.core.Tracer):
        raise ValueError(f"state{path}: cannot save a traced value (call save outside jax.jit)")
    if not hasattr(x, "dtype") or not hasattr(x, "shape"):
        _unsupported(x, path)
    # NumPy leaves come back as NumPy (exact dtype, e.g. float64 without jax x64), others as jax.
    node = {"type": "leaf", "index": len(arrays),
            "numpy": isinstance(x, (np.ndarray, np.generic))}
    if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
        node["key_impl"] = str(jax.random.key_impl(x))
        x = jax.random.key_data(x)
    arr = np.asarray(x)
    ml_dtype = arr.dtype.kind == "V" and arr.dtype.type.__module__.startswith("ml_dtypes")
    if arr.dtype.kind not in "biufc" and not ml_dtype:
        raise ValueError(f"state{path}: cannot save an array of dtype {arr.dtype}")
    node["shape"], node["dtype"] = list(arr.shape), jnp.dtype(arr.dtype).name
    if arr.dtype.kind == "V":  # ml_dtypes (bfloat16, float8...): store the raw bits
        arr = arr.view(f"uint{8 * arr.dtype.itemsize}")
    node["stored_dtype"] = arr.dtype.name
    arr = np.asarray(arr, order="C")  # (ascontiguousarray would make 0-d arrays 1-d)
    node["sha256"] = hashlib.sha256(arr.tobytes()).hexdigest()
    arrays.append(arr)
    return node


def _unsupported(x, path):
    raise ValueError(f"state{path}: cannot save a {type(x).__name__}; a state must be a pytree "
                     "of NamedTuples/dataclasses, tuples, lists, str-keyed dicts, None, Python "
                     "scalars and arrays")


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
    path = _check_path(path)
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
    tree = _encode(state, "", arrays)
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION,
            "library_version": _library_version(), "kind": kind, "config": config_json,
            "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec="seconds"),
            "tree": tree}
    members = {_leaf_name(i): a for i, a in enumerate(arrays)}
    members[_META] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)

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


def _check_path(path) -> pathlib.Path:
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"path must be a file path, got {type(path).__name__}")
    path = pathlib.Path(path)
    if path.suffix != _SUFFIX:
        raise ValueError(f"path {str(path)!r} must end in {_SUFFIX!r} (rbmtransfer model files "
                         "are .npz archives)")
    return path


# ----------------------------------------------------------------------------------- decoding

def _bad_file(path, why) -> ValueError:
    return ValueError(f"{str(path)!r} is not a valid rbmtransfer model file: {why}")


def _read(path: pathlib.Path):
    """Reads meta and all leaves eagerly (npz members are lazy) inside one error guard."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            if not hasattr(npz, "files"):
                raise ValueError("not an .npz archive")
            names = set(npz.files)
            if _META not in names:
                raise ValueError("it has no metadata entry (not written by rbmtransfer.io.save)")
            raw = npz[_META]
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise ValueError("its metadata entry is not UTF-8 bytes")
            meta = json.loads(raw.tobytes().decode("utf-8"))
            arrays = {n: npz[n] for n in names if n != _META}
    except Exception as err:  # noqa: BLE001 - every reading failure becomes a clear ValueError
        raise _bad_file(path, f"{type(err).__name__}: {err}") from err
    return meta, arrays


def _check_meta(path, meta):
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise _bad_file(path, f"its metadata does not say format {FORMAT!r}")
    fv = meta.get("format_version")
    if not isinstance(fv, int) or isinstance(fv, bool) or fv < 1:
        raise _bad_file(path, f"bad format_version {fv!r}")
    if fv > FORMAT_VERSION:
        raise ValueError(f"{str(path)!r} uses model file format {fv}, newer than this library's "
                         f"format {FORMAT_VERSION}; upgrade rbmtransfer to read it")
    for key, typ in (("library_version", str), ("kind", str), ("config", dict), ("tree", dict)):
        if not isinstance(meta.get(key), typ):
            raise _bad_file(path, f"metadata field {key!r} is missing or not a {typ.__name__}")


def _series(version: str):
    parts = version.split(".")
    try:
        major, minor = int(parts[0]), int(parts[1]) if len(parts) > 1 else 0
    except ValueError:
        return version
    return (major, minor) if major == 0 else (major,)


def _check_version(path, found: str, allow_mismatch: bool):
    current = _library_version()
    if found == current:
        return
    msg = f"{str(path)!r} was saved by rbmtransfer {found}; this is rbmtransfer {current}"
    if _series(found) != _series(current) and not allow_mismatch:
        raise ValueError(f"{msg}: the release series differ, so the model may not load "
                         "correctly; pass allow_version_mismatch=True to load it anyway")
    warnings.warn(msg, UserWarning, stacklevel=3)


def _walk_leaves(node, path=""):
    """Yields (path, leaf node) for every leaf node of a JSON tree (also validates node shape)."""
    if not isinstance(node, dict) or "type" not in node:
        raise ValueError(f"state{path}: malformed tree node")
    t = node["type"]
    if t == "leaf":
        yield path, node
    elif t in ("namedtuple", "dataclass"):
        for f, c in zip(node["fields"], node["children"], strict=True):
            yield from _walk_leaves(c, f"{path}.{f}")
    elif t in ("tuple", "list"):
        for i, c in enumerate(node["children"]):
            yield from _walk_leaves(c, f"{path}[{i}]")
    elif t == "dict":
        for k, c in zip(node["keys"], node["children"], strict=True):
            yield from _walk_leaves(c, f"{path}[{k!r}]")
    elif t not in ("none", "static"):
        raise ValueError(f"state{path}: unknown node type {t!r}")


def _decode_leaves(path, tree, arrays) -> dict[int, jax.Array]:
    try:
        leaves = list(_walk_leaves(tree))
    except (KeyError, TypeError, ValueError) as err:
        raise _bad_file(path, f"its tree structure is malformed ({err})") from err
    if sorted(n.get("index", -1) for _, n in leaves) != list(range(len(leaves))) or \
            set(arrays) != {_leaf_name(i) for i in range(len(leaves))}:
        raise _bad_file(path, f"it holds {len(arrays)} arrays but its tree names {len(leaves)}")
    out = {}
    for lpath, node in leaves:
        arr = arrays[_leaf_name(node["index"])]
        try:
            want_shape, stored = tuple(node["shape"]), np.dtype(node["stored_dtype"])
            dtype = jnp.dtype(node["dtype"])
        except (KeyError, TypeError) as err:
            raise _bad_file(path, f"leaf state{lpath} has malformed metadata ({err})") from err
        if arr.shape != want_shape or arr.dtype != stored:
            raise _bad_file(path, f"leaf state{lpath} is {arr.dtype}{list(arr.shape)} but its "
                                  f"metadata says {stored}{list(want_shape)}")
        if hashlib.sha256(np.asarray(arr, order="C").tobytes()).hexdigest() != node.get("sha256"):
            raise _bad_file(path, f"leaf state{lpath} fails its checksum (the file is corrupted)")
        if stored != dtype:
            arr = arr.view(dtype)
        value = np.array(arr) if node.get("numpy") else jnp.asarray(arr)
        if "key_impl" in node:
            try:
                value = jax.random.wrap_key_data(value, impl=node["key_impl"])
            except Exception as err:  # noqa: BLE001
                raise _bad_file(path, f"leaf state{lpath}: bad PRNG key data ({err})") from err
        out[node["index"]] = value
    return out


def _resolve_class(node, path, registry):
    module, qualname = node.get("module"), node.get("qualname")
    if not isinstance(module, str) or not isinstance(qualname, str):
        raise ValueError(f"state{path}: class name missing in the file")
    name = f"{module}:{qualname}"
    cls = registry.get(name)
    if cls is None:
        in_package = module == _PACKAGE or module.startswith(_PACKAGE + ".")
        if not (in_package and _MODULE_RE.match(module) and "<" not in qualname):
            raise ValueError(f"state{path}: class {module}.{qualname} is not part of the "
                             f"{_PACKAGE} package; pass it in allowed=[...] (or a like= "
                             "template holding it) to load it")
        try:
            obj = importlib.import_module(module)
            for part in qualname.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"state{path}: class {module}.{qualname} not found in this "
                             f"rbmtransfer ({err})") from err
        cls = obj
    fields = list(node["fields"])
    if node["type"] == "namedtuple":
        ok = (isinstance(cls, type) and issubclass(cls, tuple)
              and list(getattr(cls, "_fields", ())) == fields)
        have = list(getattr(cls, "_fields", ()))
    else:
        ok = dataclasses.is_dataclass(cls) and isinstance(cls, type)
        have = [f.name for f in dataclasses.fields(cls)] if ok else []
        ok = ok and have == fields
    if not ok:
        raise ValueError(f"state{path}: class {module}.{qualname} now has fields {have}, the "
                         f"file has {fields}")
    return cls


def _build(node, path, leaves, registry):
    t = node["type"]
    if t == "leaf":
        return leaves[node["index"]]
    if t == "none":
        return None
    if t == "static":
        return node["value"]
    if t in ("namedtuple", "dataclass"):
        cls = _resolve_class(node, path, registry)
        values = [_build(c, f"{path}.{f}", leaves, registry)
                  for f, c in zip(node["fields"], node["children"])]
        return cls(*values) if t == "namedtuple" else cls(**dict(zip(node["fields"], values)))
    if t in ("tuple", "list"):
        items = [_build(c, f"{path}[{i}]", leaves, registry)
                 for i, c in enumerate(node["children"])]
        return tuple(items) if t == "tuple" else items
    return {k: _build(c, f"{path}[{k!r}]", leaves, registry)
            for k, c in zip(node["keys"], node["children"])}


def _describe(node) -> str:
    t = node["type"]
    if t == "leaf":
        return ("key " if "key_impl" in node else "") + _describe_leaf(node)
    if t in ("namedtuple", "dataclass"):
        return f"{node['module']}.{node['qualname']}"
    if t == "static":
        return f"{node['pytype']} {node['value']!r}"
    return {"none": "None"}.get(t, t)


def _compare(want, found, path, problems):
    """Appends a line per difference between template node `want` and file node `found`."""
    where = f"state{path}" if path else "state"
    tw, tf = want["type"], found["type"]
    same_kind = tw == tf and (
        tw not in ("namedtuple", "dataclass")
        or (want["module"], want["qualname"]) == (found["module"], found["qualname"]))
    if not same_kind:
        problems.append(f"{where}: expected {_describe(want)}, found {_describe(found)}")
        return
    if tw == "leaf":
        if (want["shape"], want["dtype"], "key_impl" in want) != \
                (found["shape"], found["dtype"], "key_impl" in found):
            problems.append(f"{where}: expected {_describe(want)}, found {_describe(found)}")
    elif tw == "static":
        if (want["pytype"], want["value"]) != (found["pytype"], found["value"]):
            problems.append(f"{where}: expected {_describe(want)}, found {_describe(found)}")
    elif tw in ("namedtuple", "dataclass", "dict"):
        names = "fields" if tw != "dict" else "keys"
        w = dict(zip(want[names], want["children"]))
        f = dict(zip(found[names], found["children"]))
        for k in w:
            sub = f"{path}.{k}" if tw != "dict" else f"{path}[{k!r}]"
            if k not in f:
                problems.append(f"state{sub}: expected {_describe(w[k])}, missing in the file")
            else:
                _compare(w[k], f[k], sub, problems)
        for k in f:
            if k not in w:
                sub = f"{path}.{k}" if tw != "dict" else f"{path}[{k!r}]"
                problems.append(f"state{sub}: in the file ({_describe(f[k])}) but not in the "
                                "template")
    elif tw in ("tuple", "list"):
        cw, cf = want["children"], found["children"]
        if len(cw) != len(cf):
            problems.append(f"{where}: expected a {tw} of length {len(cw)}, found length {len(cf)}")
        for i, (a, b) in enumerate(zip(cw, cf)):
            _compare(a, b, f"{path}[{i}]", problems)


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
    path = _check_path(path)
    if kind is not None and not isinstance(kind, str):
        raise ValueError(f"kind must be a string or None, got {kind!r}")
    registry = {}
    for cls in allowed:
        if not isinstance(cls, type):
            raise ValueError(f"allowed must hold classes, got {cls!r}")
        registry[f"{cls.__module__}:{cls.__qualname__}"] = cls
    want = None if like is None else _encode(like, "", [], registry)  # also registers its classes
    if not path.is_file():
        raise ValueError(f"no model file at {str(path)!r}")
    meta, arrays = _read(path)
    _check_meta(path, meta)
    _check_version(path, meta["library_version"], allow_version_mismatch)
    if kind is not None and meta["kind"] != kind:
        raise ValueError(f"{str(path)!r} holds a {meta['kind']!r} model, expected kind {kind!r}")
    # Malformed metadata that passed the zip CRC (a hand-edited file) must still give a clear
    # error: any lookup/type failure while walking the recorded tree is reported as such.
    try:
        leaves = _decode_leaves(path, meta["tree"], arrays)
        if want is not None:
            problems: list[str] = []
            _compare(want, meta["tree"], "", problems)
            if problems:
                raise ValueError(f"{str(path)!r} does not match the template:\n  "
                                 + "\n  ".join(problems))
        state = _build(meta["tree"], "", leaves, registry)
    except (KeyError, TypeError, AttributeError, IndexError) as err:
        raise _bad_file(path, f"its tree structure is malformed "
                              f"({type(err).__name__}: {err})") from err
    info = {"kind": meta["kind"], "config": meta["config"], "version": meta["library_version"],
            "format_version": meta["format_version"], "created_utc": meta.get("created_utc")}
    return state, info
