"""Process-wide XLA and JAX settings: the crash workaround (on import) and the compile cache.

jaxlib 0.10 and 0.11 on x86-64 can crash (SIGSEGV inside YNNPACK's transpose, in an XLA:CPU
pool thread) or hang in YNN fusions of rank-7 and rank-8 multiply-reduce ops, which the
correspondence search's vmapped fit compiles to. It happens on some CPUs (AVX2-only AMD
EPYC) and not on others (AVX-512 Intel Xeon), so the package cannot wait to see it: on
import it appends `--xla_cpu_experimental_ynn_fusion_type=` (no YNN fusion types) to
`XLA_FLAGS`, which XLA reads once, when JAX starts its CPU backend.

- Only jaxlib releases that know the flag get it (0.8.1 and later); XLA aborts the process
  on a flag it does not know, and jaxlib 0.8.0 has no YNN fusions to turn off.
- A setting of the flag already in `XLA_FLAGS` is the user's and is left as it is.
- `RBMTRANSFER_XLA_WORKAROUND=off` in the environment leaves `XLA_FLAGS` untouched.
- The change is to `os.environ`, so child processes inherit it.
- If JAX's backend is already running when the package is imported, the flag can no longer
  take effect: the package then changes nothing and warns once.

`status()` says which of these happened in this process (for `rbmtransfer info` and the
`environment` block of every result).

`fit_compiler_options()` are the compiler options of the alignment fits' own jit
(`rbmtransfer.align.adapter`): XLA:CPU's classic loop emitters
(`xla_cpu_use_fusion_emitters=False`). The search's program is many small fusions, which
they compile in about 30% less time than the newer fusion emitters and run as fast or
faster. They are not the process's setting: the RBM's training loops run about 40% slower
with them. `jit_with_own_options` gives the fit's jit those options where it compiles as a
program of its own (called or vmapped directly); traced into a caller's `jit` (or scan),
where JAX refuses them, it compiles as part of the caller's program, with its options.

`enable_compilation_cache()` turns on JAX's persistent compilation cache, so that a second
run of the same job loads its compiled programs instead of compiling them again. The
`rbmtransfer` command calls it (`--no-compile-cache` or `RBMTRANSFER_COMPILATION_CACHE=off`
turn it off); importing the package does not.
"""
from __future__ import annotations

import importlib.metadata
import os
import re
import sys
import warnings

YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type"
OPT_OUT_VARIABLE = "RBMTRANSFER_XLA_WORKAROUND"
CACHE_VARIABLE = "RBMTRANSFER_COMPILATION_CACHE"
# Many of the jobs' programs compile in 0.1-1 s; JAX's default threshold (1 s) would leave
# most of a job's compile time uncached.
CACHE_MIN_COMPILE_SECONDS = 0.1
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


def _backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - private module moved
        return False
    started = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(started()) if started else bool(getattr(xla_bridge, "_backends", {}))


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
    elif _backend_started():
        _state.update(workaround="too late", reason="JAX's backend started before rbmtransfer "
                                                    "was imported, so YNN fusions stay on")
        warnings.warn(
            f"rbmtransfer was imported after JAX started its backend, so it could not turn "
            f"off XLA:CPU's YNN fusions, which crash jaxlib {version} on some CPUs. Import "
            f"rbmtransfer first, or set XLA_FLAGS={YNN_FLAG}= yourself.",
            RuntimeWarning, stacklevel=3)
    else:
        os.environ["XLA_FLAGS"] = f"{flags} {YNN_FLAG}=".strip()
        _state.update(workaround="flag set", reason=f"{YNN_FLAG}= appended to XLA_FLAGS "
                                                    "(YNN fusions off)")
    return status()


def status() -> dict[str, str]:
    """{'workaround': 'flag set' | 'user' | 'off' | 'not needed' | 'too late', 'reason': ...}."""
    return dict(_state)


def fit_compiler_options() -> dict:
    """{"xla_cpu_use_fusion_emitters": False} for the alignment fits' jit (module
    docstring); {} on a jaxlib newer than the checked ones, or where the user's `XLA_FLAGS`
    sets that flag (theirs then applies)."""
    if FUSION_EMITTERS in (USER_XLA_FLAGS or ""):
        return {}
    if _version_tuple(jaxlib_version()) > LAST_JAXLIB_CHECKED_FOR_OPTION:
        return {}
    return {FUSION_EMITTERS: False}


def compiled_on_its_own() -> bool:
    """Whether a jit called now compiles as a program of its own: not traced into a
    caller's jit, scan or other staged function (JAX refuses compiler options there)."""
    try:
        from jax._src.core import unsafe_am_i_under_a_jit
    except ImportError:  # pragma: no cover - the private function moved: play safe
        return False
    return not unsafe_am_i_under_a_jit()


def jit_with_own_options(fn, options: dict):
    """`jax.jit(fn)`, compiled with the compiler `options` where it is its own program
    (`compiled_on_its_own`) and without them where a caller's jit traces it in."""
    import jax

    plain = jax.jit(fn)
    if not options:
        return plain
    own = jax.jit(fn, compiler_options=options)
    return lambda *args: (own if compiled_on_its_own() else plain)(*args)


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
    `keep_bytes` remain; returns the bytes left. Subfolders and links are left alone."""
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
