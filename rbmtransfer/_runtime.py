"""Process-wide XLA and JAX settings: the crash workaround, the package's compiler options
and the compile cache.

jaxlib 0.10 and 0.11 on x86-64 can crash (SIGSEGV inside YNNPACK's transpose, in an XLA:CPU
pool thread) or hang in YNN fusions of rank-7 and rank-8 multiply-reduce ops, which the
correspondence search's vmapped fit compiles to. It happens on some CPUs (AVX2-only AMD
EPYC) and not on others (AVX-512 Intel Xeon), so the package cannot wait to see it. Every
program the package jits (`jit`) compiles with YNN fusions off as a compiler option of its
own (`ynn_compiler_options`), so the workaround does not depend on import order. For the
user's own jits, the import also appends `--xla_cpu_experimental_ynn_fusion_type=` to
`XLA_FLAGS`, which XLA reads once, when JAX starts its CPU backend (too late if the user ran
a computation before importing the package; JAX has no public way to tell).

- Only jaxlib releases that know the flag get it (0.8.1 and later); XLA aborts on a flag it
  does not know, and jaxlib 0.8.0 has no YNN fusions to turn off.
- A setting of the flag already in `XLA_FLAGS` is the user's: it is left as it is, and the
  package's programs get no option (the user's setting applies).
- `RBMTRANSFER_XLA_WORKAROUND=off` in the environment turns both off.
- The change is to `os.environ`, so child processes inherit it.

`status()` says which of these happened in this process (for `rbmtransfer info` and the
`environment` block of every result).

`fit_compiler_options()` are the alignment fits' extra options
(`rbmtransfer.align.adapter`): XLA:CPU's classic loop emitters
(`xla_cpu_use_fusion_emitters=False`). The search's program is many small fusions, which
they compile in about 30% less time than the newer fusion emitters and run as fast or
faster. They are not the process's setting: the RBM's training loops run about 40% slower
with them.

A jit's compiler options apply only where it compiles as a program of its own (called,
or vmapped, directly). Traced into a caller's `jit` (or scan, or grad), where JAX refuses
them, it compiles as part of the caller's program, with the caller's options
(`call_top_level`).

`enable_compilation_cache()` turns on JAX's persistent compilation cache, so that a second
run of the same job loads its compiled programs instead of compiling them again. The
`rbmtransfer` command calls it (`--no-compile-cache` or `RBMTRANSFER_COMPILATION_CACHE=off`
turn it off); importing the package does not.
"""
from __future__ import annotations

import functools
import importlib.metadata
import os
import re
import sys
import threading

YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type"
OPT_OUT_VARIABLE = "RBMTRANSFER_XLA_WORKAROUND"
CACHE_VARIABLE = "RBMTRANSFER_COMPILATION_CACHE"
# Every program is cached, however fast it compiles: many of the jobs' programs compile in
# 0.1-1 s (JAX's default threshold of 1 s would leave most of a job's compile time
# uncached), and the thousands of small ones (eager ops, a test's little jits) compile in
# 0.03-0.1 s each where loading one takes a few milliseconds.
CACHE_MIN_COMPILE_SECONDS = 0.0
# The oldest jaxlib whose XLA knows the flag (read from the release wheels' libraries).
FIRST_JAXLIB_WITH_FLAG = (0, 8, 1)

FUSION_EMITTERS = "xla_cpu_use_fusion_emitters"
# The newest jaxlib whose XLA was checked to know it (the 0.8.0 to 0.10.2 wheels' libraries
# all do); XLA refuses a compile option it does not know, so a newer jaxlib keeps its default.
LAST_JAXLIB_CHECKED_FOR_OPTION = (0, 10, 2)

# XLA_FLAGS as the process had it before the package touched it (None: unset).
USER_XLA_FLAGS: str | None = os.environ.get("XLA_FLAGS")

_state: dict[str, str] = {}


def _version_tuple(text: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", text)[:3])


def jaxlib_version() -> str:
    try:
        return importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:  # a source build without metadata
        import jaxlib.version

        return jaxlib.version.__version__


def apply_ynn_workaround() -> dict[str, str]:
    """Turns YNN fusions off for this process where that is needed and still possible.

    Returns `status()`. Idempotent: the decision is made once per process.
    """
    if _state:
        return status()
    flags = USER_XLA_FLAGS or ""
    version = jaxlib_version()
    if YNN_FLAG in flags:
        _state.update(workaround="user", reason=f"XLA_FLAGS already sets {YNN_FLAG}; left "
                                                "as the user set it")
    elif os.environ.get(OPT_OUT_VARIABLE, "").lower() in ("off", "0", "false", "no"):
        _state.update(workaround="off", reason=f"{OPT_OUT_VARIABLE} turns it off; YNN "
                                               "fusions keep jaxlib's default")
    elif _version_tuple(version) < FIRST_JAXLIB_WITH_FLAG:
        _state.update(workaround="not needed", reason=f"jaxlib {version} has no YNN fusions")
    else:
        os.environ["XLA_FLAGS"] = f"{flags} {YNN_FLAG}=".strip()
        _state.update(workaround="flag set", reason=f"the package's programs compile with YNN "
                                                    f"fusions off; {YNN_FLAG}= appended to "
                                                    "XLA_FLAGS for the user's own jits")
    return status()


def status() -> dict[str, str]:
    """{'workaround': 'flag set' | 'user' | 'off' | 'not needed', 'reason': ...}."""
    return dict(_state)


def ynn_compiler_options() -> dict:
    """{"xla_cpu_experimental_ynn_fusion_type": ""} (no YNN fusion types) where the
    workaround is in effect (`status()` is "flag set"); {} where the user set the flag, opted
    out, or has a jaxlib without YNN fusions."""
    if apply_ynn_workaround()["workaround"] != "flag set":
        return {}
    return {YNN_FLAG.lstrip("-"): ""}


def fit_compiler_options() -> dict:
    """{"xla_cpu_use_fusion_emitters": False} for the alignment fits' jit (module
    docstring); {} on a jaxlib newer than the checked ones, or where the user's `XLA_FLAGS`
    sets that flag (theirs then applies)."""
    if FUSION_EMITTERS in (USER_XLA_FLAGS or ""):
        return {}
    if _version_tuple(jaxlib_version()) > LAST_JAXLIB_CHECKED_FOR_OPTION:
        return {}
    return {FUSION_EMITTERS: False}


def compiler_options(extra: dict | None = None) -> dict:
    """The compiler options of the package's own programs: `ynn_compiler_options()` and
    `extra` (`fit_compiler_options()` for the fits)."""
    return {**ynn_compiler_options(), **(extra or {})}


_tracing = threading.local()
# Whether a package program was called in this process, so JAX's backend is running (JAX
# has no public way to ask it).
_called: list[bool] = []


def backend_in_use() -> bool:
    """Whether this process has called one of the package's jitted programs (which starts
    JAX's backend)."""
    return bool(_called)


def _inside_package_trace() -> bool:
    return getattr(_tracing, "depth", 0) > 0


def _marks_its_trace(fn):
    """`fn`, noting while it runs (while JAX traces it) that a package program is traced."""
    @functools.wraps(fn)
    def traced(*args, **kwargs):
        _tracing.depth = getattr(_tracing, "depth", 0) + 1
        try:
            return fn(*args, **kwargs)
        finally:
            _tracing.depth -= 1

    return traced


def call_top_level(own, plain, *args, **kwargs):
    """Calls the jitted `own` (compiled with options) where it is a program of its own, and
    `plain` (the same function without options) where it is traced into a caller's program.

    JAX refuses compiler options on a jit staged into another one (a jit, scan or grad),
    and offers no public way to ask whether a call is staged. Inside the package's own
    programs a thread-local mark says so (their options already apply). Elsewhere `own` is
    tried: inside a user's `jit` JAX refuses it once it has traced it, and `plain` runs on
    the same trace (jax 0.10's trace cache does not key on compiler options). Under a
    plain `vmap` `own` is its own program and keeps its options.
    """
    if _inside_package_trace():
        return plain(*args, **kwargs)
    _called[:] = [True]
    try:
        return own(*args, **kwargs)
    except ValueError as err:
        if "compiler_options" not in str(err):
            raise
        return plain(*args, **kwargs)


def jit(fn=None, *, options: dict | None = None, **jit_kwargs):
    """`jax.jit(fn, **jit_kwargs)` for the package's own programs: compiled with
    `compiler_options(options)` where it is a program of its own (`call_top_level`), so the
    crash workaround holds whatever the user imported first. Also a decorator:
    `@_runtime.jit(static_argnames=...)`. Its `own` and `plain` are the two jits; `lower`
    lowers the program with its options.
    """
    if fn is None:
        return functools.partial(jit, options=options, **jit_kwargs)
    import jax

    body = _marks_its_trace(fn)
    plain = jax.jit(body, **jit_kwargs)
    opts = compiler_options(options)
    own = jax.jit(body, compiler_options=opts, **jit_kwargs) if opts else plain

    @functools.wraps(fn)
    def call(*args, **kwargs):
        return call_top_level(own, plain, *args, **kwargs)

    call.own, call.plain, call.lower = own, plain, own.lower
    return call


def default_cache_dir() -> str:
    """`$XDG_CACHE_HOME/rbmtransfer/jax` (`~/.cache` without it; the platform's own cache
    folder on macOS and Windows)."""
    if sys.platform == "darwin":
        base = os.path.expanduser("~/Library/Caches")
    elif sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or os.path.expanduser("~")
    else:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    return os.path.join(base, "rbmtransfer", "jax")


def trim_cache(folder: str, keep_bytes: int) -> int:
    """Removes the oldest files of a cache `folder` (by modification time) until at most
    `keep_bytes` remain; returns the bytes left (0 for a folder that does not exist yet).
    Subfolders and links are left alone."""
    if not os.path.isdir(folder):
        return 0
    stats = [(e.path, e.stat()) for e in os.scandir(folder) if e.is_file(follow_symlinks=False)]
    files = sorted((st.st_mtime, st.st_size, path) for path, st in stats)
    total = sum(size for _, size, _ in files)
    for _, size, path in files:
        if total <= keep_bytes:
            break
        total -= size
        os.remove(path)
    return total


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Turns on JAX's persistent compilation cache; returns its folder, or None when off.

    The folder is `path`, else `RBMTRANSFER_COMPILATION_CACHE` when it names one, else
    `default_cache_dir()`. `RBMTRANSFER_COMPILATION_CACHE=off` turns the cache off. A cache
    folder the user gave JAX already (`JAX_COMPILATION_CACHE_DIR` or
    `jax.config.update("jax_compilation_cache_dir", ...)`) is kept as it is. Call it before
    the first compile: JAX fixes its cache when it first compiles.
    """
    import jax

    setting = os.environ.get(CACHE_VARIABLE, "")
    if path is None and setting.lower() in ("off", "0", "false", "no"):
        return None
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    folder = path or setting or default_cache_dir()
    os.makedirs(folder, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          CACHE_MIN_COMPILE_SECONDS)
    return folder
