"""The software and hardware a process runs on: `environment_info` and `rbmtransfer info`.

Every result the CLI's jobs write records `environment_info()` under `"environment"`, so a
number can be traced to the versions, CPU and XLA settings that produced it; `rbmtransfer
info` prints the same for a bug report. Nothing here imports an optional package or starts
JAX's backend unless asked: versions come from the loaded modules or the installed
distributions' metadata, the CPU from `/proc/cpuinfo` where there is one.
"""
from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
from typing import Any

from rbmtransfer import _exported, _runtime

__all__ = ["CPUINFO", "SIMD_FLAGS", "environment_info", "format_environment", "info_job"]

# Read on Linux; absent on macOS and Windows (the model then comes from `platform`).
CPUINFO = "/proc/cpuinfo"

# The vector extensions that decide which XLA:CPU kernels run (x86 names as Linux spells them
# in /proc/cpuinfo "flags", then ARM's "Features").
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw",
              "avx512vl", "avx512_vnni", "avx512_bf16", "avx512_fp16", "avx_vnni", "amx_tile",
              "amx_bf16", "amx_int8", "asimd", "asimddp", "sve", "sve2")

_PACKAGES = ("rbmtransfer", "jax", "jaxlib", "numpy", "optax", "chex", "gymnasium", "gymnax")


def _version(name: str) -> str | None:
    # The loaded module's own version first: it is what runs, even where another copy is
    # installed (a source tree on PYTHONPATH); else the metadata, without importing it.
    if name == "jaxlib":
        try:
            return _runtime.jaxlib_version()
        except ImportError:
            return None
    version = getattr(sys.modules.get(name), "__version__", None)
    if version is not None:
        return str(version)
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _cpuinfo(path: str) -> dict[str, str]:
    """The fields of the first processor in `path` ({} where it cannot be read)."""
    fields: dict[str, str] = {}
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                if not line.strip():
                    if fields:
                        break
                    continue
                key, sep, value = line.partition(":")
                if sep:
                    fields.setdefault(key.strip(), value.strip())
    except OSError:
        return {}
    return fields


def _cpu() -> dict[str, Any]:
    fields = _cpuinfo(CPUINFO)
    model = fields.get("model name") or platform.processor() or None
    flags = fields.get("flags", fields.get("Features"))
    present = None if flags is None else set(flags.split())
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {"model": model,
            "simd_flags": None if present is None else [f for f in SIMD_FLAGS if f in present],
            "cores": os.cpu_count(), "usable_cores": usable}


def _backend(start: bool) -> dict[str, Any] | None:
    if not (start or _runtime.backend_in_use()):
        return None
    import jax

    try:
        devices = jax.devices()
    # Any failure, not only RuntimeError: JAX_PLATFORMS naming a platform without its plugin
    # ends in an AssertionError inside JAX, and a bug report needs the rest all the same.
    except Exception as err:
        return {"name": None, "device_count": None, "device_kind": None,
                "error": f"{type(err).__name__}: {err}".rstrip(": ")}
    return {"name": jax.default_backend(), "device_count": len(devices),
            "device_kind": devices[0].device_kind, "error": None}


def environment_info(*, start_backend: bool = False) -> dict[str, Any]:
    """The versions, CPU, platform and XLA settings of this process, as a JSON-able dict.

    Args:
        start_backend: start JAX's backend to report it. Off by default: once started, JAX
            ignores later settings of `XLA_FLAGS` and of its device count, so a function
            that only describes the process does not start it; `jax_backend` is then None
            unless one of the package's programs has run (as in every job, which computes
            first), which started it.

    Returns:
        dict with
        `versions`: python, rbmtransfer, jax, jaxlib, numpy, optax, chex, gymnasium, gymnax
            -> version string (None: not installed);
        `cpu`: `model` (None: unknown), `simd_flags` (those of `SIMD_FLAGS` the CPU has;
            None where the OS does not say), `cores`, `usable_cores` (this process may run
            on; None where unknown);
        `platform` (`platform.platform()`), `machine` (`platform.machine()`);
        `jax_backend`: None, or `name`, `device_count`, `device_kind` and `error` (why it
            failed to start, else None);
        `xla_flags`: `XLA_FLAGS` now, `user_xla_flags`: as the user set it (None: unset);
        `xla_workaround`: `rbmtransfer._runtime.status()`, the XLA:CPU crash workaround in
            this process (`workaround` and `reason`);
        `compiler_options`: `rbmtransfer._runtime.compiler_options()`, the options every
            program of the package compiles with (the workaround's, where it is on);
        `fit_compiler_options`: `rbmtransfer._runtime.fit_compiler_options()`, the options
            the alignment fits' own jit adds;
        `compilation_cache`: JAX's persistent compilation cache folder (None: off);
        `export_cache`: the folder of the jobs' saved traced programs
            (`rbmtransfer._exported`; None: off).

    >>> info = environment_info()
    >>> sorted(info)  # doctest: +NORMALIZE_WHITESPACE
    ['compilation_cache', 'compiler_options', 'cpu', 'export_cache', 'fit_compiler_options',
     'jax_backend', 'machine', 'platform', 'user_xla_flags', 'versions', 'xla_flags',
     'xla_workaround']
    >>> sorted(info["cpu"]), sorted(info["xla_workaround"])
    (['cores', 'model', 'simd_flags', 'usable_cores'], ['reason', 'workaround'])
    """
    return {
        "versions": {"python": platform.python_version(),
                     **{name: _version(name) for name in _PACKAGES}},
        "cpu": _cpu(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "jax_backend": _backend(start_backend),
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "user_xla_flags": _runtime.USER_XLA_FLAGS,
        "xla_workaround": _runtime.status(),
        "compiler_options": _runtime.compiler_options(),
        "fit_compiler_options": _runtime.fit_compiler_options(),
        "compilation_cache": _compilation_cache(),
        "export_cache": _exported.export_folder(),
    }


def _compilation_cache() -> str | None:
    """JAX's persistent compilation cache folder in this process (None: off)."""
    jax = sys.modules.get("jax")
    return None if jax is None else jax.config.jax_compilation_cache_dir


# How `rbmtransfer info` names each state of `rbmtransfer._runtime.status()`.
_WORKAROUND = {
    "flag set": "flag set by rbmtransfer",
    "user": "the user's own setting",
    "off": "turned off by the user",
    "not needed": "none needed",
}


def format_environment(info: dict[str, Any]) -> str:
    """`environment_info()` as readable lines (what `rbmtransfer info` prints).

    >>> print(format_environment(environment_info()))  # doctest: +ELLIPSIS
    rbmtransfer ...
    python ...
    """
    v = info["versions"]
    cpu, backend = info["cpu"], info["jax_backend"]
    libraries = ", ".join(f"{name} {v[name] or 'not installed'}" for name in _PACKAGES[1:])
    flags = cpu["simd_flags"]
    cores = f"{cpu['cores']} cores" + (f" ({cpu['usable_cores']} usable)"
                                       if cpu["usable_cores"] is not None else "")
    if backend is None:
        jax_line = "backend not started"
    elif backend["error"]:
        jax_line = f"backend failed to start: {backend['error']}"
    else:
        jax_line = (f"backend {backend['name']}, {backend['device_count']} device(s) "
                    f"({backend['device_kind']})")
    status = info["xla_workaround"]
    kind = status.get("workaround", "undecided")
    unset = "(unset)"
    return "\n".join([
        f"rbmtransfer {v['rbmtransfer']}",
        f"python      {v['python']}",
        f"libraries   {libraries}",
        f"cpu         {cpu['model'] or 'unknown'}, {cores}",
        f"simd        {'unknown' if flags is None else ' '.join(flags) or 'none listed'}",
        f"platform    {info['platform']} ({info['machine']})",
        f"jax         {jax_line}",
        f"XLA_FLAGS   {info['xla_flags'] if info['xla_flags'] is not None else unset}",
        f"  as given  {info['user_xla_flags'] if info['user_xla_flags'] is not None else unset}",
        f"workaround  {_WORKAROUND.get(kind, kind)}: {status.get('reason', 'not decided')}",
        "            (XLA:CPU's YNN fusions crash jaxlib 0.10-0.11 on some x86-64 CPUs)",
        f"programs    {_options(info.get('compiler_options'))}",
        f"fit jit     {_options(info.get('fit_compiler_options'))}",
        f"jit cache   {info['compilation_cache'] or 'off'}",
    ])


def _options(options: dict | None) -> str:
    if options is None:  # a result saved before the field existed
        return "not recorded"
    return ", ".join(f"{k}={v!r}" if v == "" else f"{k}={v}"
                     for k, v in options.items()) or "XLA's defaults"


def info_job(args) -> dict[str, Any]:
    """`rbmtransfer info [--json]`: this process's `environment_info`, printed as readable
    lines unless `--json`.

    Starts JAX's backend (after the package's import has settled `XLA_FLAGS`, so the
    workaround's state is the one every job would run with) to report the backend and its
    devices; computes nothing.
    """
    info = environment_info(start_backend=True)
    if not (getattr(args, "json", False) or getattr(args, "quiet", False)):
        print(format_environment(info))
    return info
