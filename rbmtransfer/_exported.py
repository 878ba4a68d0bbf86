"""A disk cache of the jobs' traced programs (`jax.export`), so that a second run of a job
skips tracing and lowering, as JAX's compile cache lets it skip XLA's compile.

On a second run of `rbmtransfer run ip-cp`, about half of the time went into tracing and
lowering the stage sweeps again (the compile itself came from the compile cache). A
program saved here is loaded and called instead: JAX then only wraps its StableHLO in a
call, and XLA's compile cache, which keys on that module, finds the compiled code.

The saved program is found by a key that must determine the traced program: the caller's
`name` (which must name everything the function closes over: the package's jobs use their
preset's full `repr`), a hash of the package's own source files, the shapes, dtypes and
shardings of the arguments, the versions of jax, jaxlib and the other packages a trace
reads (numpy, optax, chex, gymnasium, gymnax), the devices, `XLA_FLAGS`, the
threefry lowering and the jax settings that change a trace. A change to any of them is a
new program; nothing is ever looked up by the function object alone. So only callers that
can vouch for `name` use it: `sweep.run(..., program_key=...)`, which the package's jobs
pass. Turned on by `enable_export_cache` (the `rbmtransfer` command calls it beside the
compile cache); `RBMTRANSFER_EXPORT_CACHE=off` turns it off.

Every call goes through the exported program, on the first run too, so that a first and a
second run compile the same module (and the second finds it in the compile cache). Where
the export fails (a primitive `jax.export` cannot serialise), the plain jitted program runs
and the failure is remembered for the process.
"""
from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import json
import os
import pathlib
from typing import Callable

import jax

from rbmtransfer import _prng, _runtime

EXPORT_VARIABLE = "RBMTRANSFER_EXPORT_CACHE"
_OFF = ("off", "0", "false", "no")
# The jax settings that change what a function traces to.
_TRACE_SETTINGS = ("jax_enable_x64", "jax_default_prng_impl", "jax_threefry_partitionable",
                   "jax_numpy_rank_promotion", "jax_numpy_dtype_promotion",
                   "jax_default_matmul_precision")

# The packages whose code a trace runs.
_PACKAGES = ("jax", "jaxlib", "numpy", "optax", "chex", "gymnasium", "gymnax")

_folder: list[str] = []
# key -> the jitted call of the loaded program, or None where its export failed.
_loaded: dict[str, Callable | None] = {}
_registered: set[str] = set()


def default_export_dir() -> str:
    """`export` beside the compile cache's default folder (`_runtime.default_cache_dir()`)."""
    return os.path.join(os.path.dirname(_runtime.default_cache_dir()), "export")


def enable_export_cache(path: str | None = None) -> str | None:
    """Turns the cache on in `path`, else in the folder `RBMTRANSFER_EXPORT_CACHE` names,
    else in `default_export_dir()`; returns the folder, or None where
    `RBMTRANSFER_EXPORT_CACHE=off` (or jax cannot serialise: no `flatbuffers`)."""
    setting = os.environ.get(EXPORT_VARIABLE, "")
    if path is None and setting.lower() in _OFF:
        return None
    try:
        import flatbuffers  # noqa: F401 - jax.export's serialisation needs it
    except ImportError:
        return None
    folder = path or setting or default_export_dir()
    os.makedirs(folder, exist_ok=True)
    _folder[:] = [folder]
    return folder


def export_folder() -> str | None:
    return _folder[0] if _folder else None


@functools.lru_cache(maxsize=1)
def package_fingerprint() -> str:
    """sha256 of the package's source files (their paths and bytes)."""
    root = pathlib.Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    """The versions of the packages a trace may read (gymnasium's and gymnax's task
    constants among them); None where one is not installed."""
    def version(name):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return None
    return tuple(f"{n}={version(n)}" for n in _PACKAGES)


def _spec(x) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None))


def program_key(name: str, args: tuple) -> str:
    """The cache key of the program `name` called on `args` (module docstring)."""
    leaves, treedef = jax.tree.flatten(args)
    devices = jax.devices()
    parts = [name, package_fingerprint(), *_versions(), str(treedef),
             os.environ.get("XLA_FLAGS", ""), _prng.threefry_lowering(),
             f"{devices[0].platform}:{devices[0].device_kind}:{len(devices)}",
             *(f"{s}={getattr(jax.config, s, None)}" for s in _TRACE_SETTINGS),
             *(f"{x.shape}{x.dtype}{getattr(x, 'sharding', None)}" for x in leaves)]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _node_types(treedef) -> set:
    """The node types of a `PyTreeDef`, at every depth."""
    found, todo = set(), [treedef]
    while todo:
        node = todo.pop()
        data = node.node_data()
        if data is not None:
            found.add(data[0])
        todo.extend(node.children())
    return found


def _register(types) -> list[str]:
    """Registers the NamedTuple classes among `types` for serialisation (once a process);
    returns their "module:qualname" names. Other custom nodes are left (serialising them
    then fails, and the program is not saved)."""
    names = []
    for cls in types:
        if not (isinstance(cls, type) and issubclass(cls, tuple) and hasattr(cls, "_fields")):
            continue
        name = f"{cls.__module__}:{cls.__qualname__}"
        if name not in _registered:
            jax.export.register_namedtuple_serialization(cls, serialized_name=name)
            _registered.add(name)
        names.append(name)
    return names


def _import_types(names: list[str]) -> None:
    classes = []
    for name in names:
        module, qualname = name.split(":")
        obj = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        classes.append(obj)
    _register(classes)


def _load(path: str):
    """The saved program at `path`, or None (none, or unreadable: it is exported again)."""
    if not os.path.exists(path):
        return None
    try:
        with open(path, "rb") as f:
            head, blob = f.read().split(b"\n", 1)
        _import_types(json.loads(head))
        return jax.export.deserialize(bytearray(blob))
    except Exception:  # noqa: BLE001 - a damaged, older or foreign file
        return None


def _save(path: str, exported) -> None:
    """Saves `exported` at `path` (a types line, then the serialised program), atomically;
    leaves nothing where it cannot be serialised."""
    try:
        types = _register(_node_types(exported.in_tree) | _node_types(exported.out_tree))
        blob = exported.serialize()
    except Exception:  # noqa: BLE001 - a pytree node jax.export cannot serialise
        return
    if any("<locals>" in name for name in types):  # a later process could not import it
        return
    tmp = f"{path}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(json.dumps(sorted(types)).encode() + b"\n" + bytes(blob))
        os.replace(tmp, path)
    except OSError:  # a full or read-only folder: the run goes on without saving
        if os.path.exists(tmp):
            os.remove(tmp)


def _load_or_export(jitted, key: str, args: tuple, options: dict) -> Callable | None:
    path = os.path.join(_folder[0], f"{key}.jaxexport")
    exported = _load(path)
    if exported is None:
        try:
            exported = jax.export.export(jitted.plain)(*jax.tree.map(_spec, args))
        except Exception:  # noqa: BLE001 - the plain program runs (and re-raises a real error)
            return None
        _save(path, exported)
    return jax.jit(exported.call, compiler_options=options or None)


def _program(jitted, name: str, args: tuple) -> Callable | None:
    """The loaded (or newly exported) program of `name` on `args`, once a process; None where
    its export failed."""
    key = program_key(name, args)
    if key not in _loaded:
        _loaded[key] = _load_or_export(jitted, key, args, _runtime.compiler_options())
    return _loaded[key]


def compiled(jitted, name: str | None, *args):
    """`jitted.lower(*args).compile()` (a `_runtime.jit` program compiled ahead of time, so
    that a timed call excludes the compile), from the saved program of `name` where the
    cache is on and `name` is given: a later process then skips the trace, as `call` does."""
    program = None if name is None or not _folder else _program(jitted, name, args)
    return (jitted if program is None else program).lower(*args).compile()


def call(jitted, name: str | None, *args):
    """`jitted(*args)` (a `_runtime.jit` program), through the saved program of `name` where
    the cache is on and `name` is given (module docstring)."""
    program = None if name is None or not _folder else _program(jitted, name, args)
    return jitted(*args) if program is None else program(*args)
