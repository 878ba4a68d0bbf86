"""The state pytree as JSON nodes plus arrays (`encode`), and back (`decode_leaves`, `build`).

Each node is one of `namedtuple` / `dataclass` (class `module` + `qualname` + `fields` +
`children`), `tuple`, `list`, `dict` (string keys), `none`, `static` (a Python
str/int/float/bool kept as is), or `leaf` (`index`, `shape`, `dtype`, SHA-256 of the bytes).

PRNG key arrays are stored as their key data plus the key implementation's name; dtypes that
NumPy does not know natively (bfloat16) are stored as same-width unsigned integers and viewed
back. Every leaf's shape, dtype and checksum are checked on decoding (the zip CRC also guards
every member), so a truncated or altered file gives a `ValueError`, never a crash inside
NumPy or JAX.

Classes are rebuilt by name only from the `rbmtransfer` package (imported by module path),
from the classes found in a `like` template, or from an explicit `allowed` list: a file can
never make `load` import an arbitrary module. `compare` lists every difference between a
template's nodes and a file's.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib
import re

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer.io.fileformat import bad_file, leaf_name

_PACKAGE = "rbmtransfer"
_MODULE_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def _is_namedtuple(x) -> bool:
    return isinstance(x, tuple) and hasattr(type(x), "_fields")


def encode(x, path: str, arrays: list, classes: dict | None = None):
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
                "children": [encode(v, f"{path}.{f}", arrays, classes)
                             for f, v in zip(fields, values)]}
    if isinstance(x, (tuple, list)):
        return {"type": type(x).__name__ if type(x) in (tuple, list) else _unsupported(x, path),
                "children": [encode(v, f"{path}[{i}]", arrays, classes) for i, v in enumerate(x)]}
    if isinstance(x, dict):
        keys = list(x)
        if not all(isinstance(k, str) for k in keys):
            raise ValueError(f"state{path}: dict keys must be strings to be saved, got {keys!r}")
        return {"type": "dict", "keys": keys,
                "children": [encode(x[k], f"{path}[{k!r}]", arrays, classes) for k in keys]}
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


def decode_leaves(path, tree, arrays) -> dict[int, jax.Array]:
    try:
        leaves = list(_walk_leaves(tree))
    except (KeyError, TypeError, ValueError) as err:
        raise bad_file(path, f"its tree structure is malformed ({err})") from err
    if sorted(n.get("index", -1) for _, n in leaves) != list(range(len(leaves))) or \
            set(arrays) != {leaf_name(i) for i in range(len(leaves))}:
        raise bad_file(path, f"it holds {len(arrays)} arrays but its tree names {len(leaves)}")
    out = {}
    for lpath, node in leaves:
        arr = arrays[leaf_name(node["index"])]
        try:
            want_shape, stored = tuple(node["shape"]), np.dtype(node["stored_dtype"])
            dtype = jnp.dtype(node["dtype"])
        except (KeyError, TypeError) as err:
            raise bad_file(path, f"leaf state{lpath} has malformed metadata ({err})") from err
        if arr.shape != want_shape or arr.dtype != stored:
            raise bad_file(path, f"leaf state{lpath} is {arr.dtype}{list(arr.shape)} but its "
                                  f"metadata says {stored}{list(want_shape)}")
        if hashlib.sha256(np.asarray(arr, order="C").tobytes()).hexdigest() != node.get("sha256"):
            raise bad_file(path, f"leaf state{lpath} fails its checksum (the file is corrupted)")
        if stored != dtype:
            arr = arr.view(dtype)
        value = np.array(arr) if node.get("numpy") else jnp.asarray(arr)
        if "key_impl" in node:
            try:
                value = jax.random.wrap_key_data(value, impl=node["key_impl"])
            except Exception as err:  # noqa: BLE001
                raise bad_file(path, f"leaf state{lpath}: bad PRNG key data ({err})") from err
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


def build(node, path, leaves, registry):
    t = node["type"]
    if t == "leaf":
        return leaves[node["index"]]
    if t == "none":
        return None
    if t == "static":
        return node["value"]
    if t in ("namedtuple", "dataclass"):
        cls = _resolve_class(node, path, registry)
        values = [build(c, f"{path}.{f}", leaves, registry)
                  for f, c in zip(node["fields"], node["children"])]
        return cls(*values) if t == "namedtuple" else cls(**dict(zip(node["fields"], values)))
    if t in ("tuple", "list"):
        items = [build(c, f"{path}[{i}]", leaves, registry)
                 for i, c in enumerate(node["children"])]
        return tuple(items) if t == "tuple" else items
    return {k: build(c, f"{path}[{k!r}]", leaves, registry)
            for k, c in zip(node["keys"], node["children"])}


def _describe_leaf(node) -> str:
    return f"{node['dtype']}{list(node['shape'])}"


def _describe(node) -> str:
    t = node["type"]
    if t == "leaf":
        return ("key " if "key_impl" in node else "") + _describe_leaf(node)
    if t in ("namedtuple", "dataclass"):
        return f"{node['module']}.{node['qualname']}"
    if t == "static":
        return f"{node['pytype']} {node['value']!r}"
    return {"none": "None"}.get(t, t)


def compare(want, found, path, problems):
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
                compare(w[k], f[k], sub, problems)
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
            compare(a, b, f"{path}[{i}]", problems)

