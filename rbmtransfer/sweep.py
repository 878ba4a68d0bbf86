"""Seed sweeps: one per-seed function, vmapped over seeds and sharded over all devices.

`run(fn, seeds)` evaluates `fn(jax.random.key(seed))` for every seed in one jitted call;
`run(fn, seeds, *per_seed_args)` evaluates `fn(key, *args_i)`, where each argument is a
pytree of arrays with a leading seed axis (one row per seed: hyperparameters, data), and
`grid` builds such rows for a cartesian product of hyperparameter values by seeds, so a
whole hyperparameter grid is one sweep and one compilation (`unflatten` reshapes the
results back to the grid). The seed axis is split over the devices with `jax.shard_map` on
a one-axis `Mesh`, so the same code uses one CPU, a GPU, or a multi-device host (e.g.
`XLA_FLAGS=--xla_force_host_platform_device_count=4`) without change. Each device runs
`jax.vmap(fn)` on its own block of seeds, and the key of a seed depends on the integer seed
alone, so a seed draws the same random numbers whatever the device count and whatever other
seeds share the sweep. Its floating-point results can still differ in the last bits: XLA
compiles a different program for a different per-device batch, and long RL loops amplify
rounding (measured at the full IP->CP experiment, 20 seeds on 2 devices vs 1: the means of
the control steps moved by up to 0.6 steps of ~1000 for random samples, 8 of ~95 for FTrRBM
and 227 for the random-source control, whose seeds spread over +-500; same conclusions). At
the small sizes the tests check, the results are bit-identical.

On several hosts, after `jax.distributed.initialize()` in every process, the same
`run` call (made by every process, with the same arguments) shards the seeds over all
global devices (`jax.devices()`): each process puts its own devices' share of the seeds on
them, and every process gets the full results back as host arrays.

`run(fn, seeds, chunk=c)` runs the seeds `c` at a time (one compiled call, reused for every
chunk), so a sweep's memory is bounded by one chunk; `chunk_for_memory` picks `c` from a
per-seed footprint and the host's memory, and a per-chunk callback can report progress and
save partial results (`rbmtransfer.jobs.checkpoint`).

On a multi-core CPU, XLA runs one sweep's small batched products on about one core, so
several host devices (one per core) speed a sweep up: the 32-seed RBM training sweep of
`rbmtransfer bench rbm` ran about 2x faster per seed on 2 devices than on 1. Code inside a
sweep calls LAPACK through `rbmtransfer._linalg`, one matrix at a time: jaxlib's batched
LAPACK kernels block XLA:CPU's pool workers and can deadlock the pool (see there).
"""
from __future__ import annotations

import math
import os
import weakref
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rbmtransfer import _runtime
from rbmtransfer._checks import check_seeds

__all__ = ["check_chunk", "chunk_for_memory", "grid", "physical_memory_bytes", "run",
           "summarise", "t_quantile_975", "unflatten"]

_AXIS = "seed"

# fn -> {devices: (jitted sweep, sharding)}. Weak keys: an entry lives as long as the
# caller's function object, so a sweep never keeps a user's closure (and the arrays it
# holds) alive, while a second `run` with the same object reuses the compiled code. A
# module-level `jax.jit` with `fn` as a static argument would key its cache on `fn` too,
# but that cache holds its keys strongly.
_SWEEPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _build(fn_ref: Callable[[], Callable | None], devices: tuple
           ) -> tuple[Callable, NamedSharding]:
    """The jitted, sharded, vmapped sweep of `fn_ref()` over `devices`, and its sharding.

    The sweep takes `(seeds [n], *per_seed_args)` (every leaf `[n, ...]`, `n` a multiple of
    the device count) and returns `fn`'s pytree with leaves `[n, ...]`. It holds `fn` only
    through `fn_ref`, which is called while tracing.
    """
    mesh = Mesh(np.asarray(devices, dtype=object), (_AXIS,))
    spec = PartitionSpec(_AXIS)

    def per_device(seeds_block, *args_block):  # leaves [n / n_devices, ...] on one device
        fn = fn_ref()
        if fn is None:  # only if the sweep outlives the caller's function (it should not)
            raise RuntimeError("the swept function was garbage-collected")
        return jax.vmap(lambda seed, *args: fn(jax.random.key(seed), *args))(seeds_block,
                                                                              *args_block)

    # check_vma=False: fn is arbitrary user code; every output is per-seed (varying over
    # the seed axis), which is all out_specs=P("seed") claims.
    sharded = jax.shard_map(per_device, mesh=mesh, in_specs=spec, out_specs=spec,
                            check_vma=False)
    return _runtime.jit(sharded), NamedSharding(mesh, spec)


def _sweep_fn(fn: Callable, devices: tuple) -> tuple[Callable, NamedSharding]:
    """The sweep of `fn` over `devices` (see `_build`), built once per function object.

    jit then compiles once per padded number of seeds (and per-seed argument shapes).
    A function that cannot be weakly referenced (or hashed) gets a fresh, uncached sweep.
    """
    try:
        per_fn = _SWEEPS.setdefault(fn, {})
    except TypeError:
        return _build(lambda: fn, devices)
    if devices not in per_fn:
        per_fn[devices] = _build(weakref.ref(fn), devices)
    return per_fn[devices]


def check_chunk(chunk) -> int | None:
    """Checks a chunk size (seeds per sweep call): None or a positive int; returns it.

    >>> check_chunk(8), check_chunk(None)
    (8, None)
    """
    if chunk is None:
        return None
    if isinstance(chunk, (bool, np.bool_)) or not isinstance(chunk, (int, np.integer)):
        raise ValueError(f"chunk must be a positive integer (seeds per call) or None, "
                         f"got {chunk!r}")
    if chunk < 1:
        raise ValueError(f"chunk must be a positive integer (seeds per call), got {chunk}")
    return int(chunk)


def _to_host(x):
    # PRNG key arrays have no NumPy form; they stay JAX arrays.
    return x if jnp.issubdtype(x.dtype, jax.dtypes.extended) else np.asarray(x)


def _concat(*xs):
    if isinstance(xs[0], np.ndarray):
        return np.concatenate(xs)
    return jnp.concatenate(xs)


def _pad_rows(x: np.ndarray, size: int) -> np.ndarray:
    """`x` [k, ...] padded to [size, ...] by repeating its last row."""
    return np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])


def _check_per_seed_args(args: tuple, n: int) -> tuple:
    """Each argument's leaves as host arrays `[n, ...]` of canonical JAX dtypes."""
    out = []
    for i, arg in enumerate(args):
        leaves, treedef = jax.tree_util.tree_flatten_with_path(arg)
        host = []
        for path, leaf in leaves:
            name = f"per_seed_args[{i}]" + (
                f" leaf {jax.tree_util.keystr(path)}" if path else "")
            if hasattr(leaf, "dtype") and jnp.issubdtype(leaf.dtype, jax.dtypes.extended):
                raise ValueError(f"{name} is a PRNG key array; pass jax.random.key_data(...) "
                                 f"and wrap it in fn (each seed already gets its own key)")
            if isinstance(leaf, jax.core.Tracer):
                raise ValueError(f"{name} must be a concrete array, got a tracer: call "
                                 f"run outside jax.jit")
            try:
                x = np.asarray(leaf)
            except Exception as err:  # noqa: BLE001 - reported as a clear ValueError
                raise ValueError(f"{name} must be an array, got {type(leaf).__name__}"
                                 ) from err
            if x.dtype.kind in "OUSV" and not type(x.dtype).__module__.startswith("ml_dtypes"):
                raise ValueError(f"{name} must be a numeric array, got dtype {x.dtype}")
            if x.ndim == 0:
                raise ValueError(f"{name} is a scalar, expected a leading axis of {n} "
                                 f"(one per seed)")
            if x.shape[0] != n:
                raise ValueError(f"{name} has leading axis {x.shape[0]}, expected {n} "
                                 f"(one per seed)")
            host.append(x.astype(jax.dtypes.canonicalize_dtype(x.dtype), copy=False))
        out.append(jax.tree_util.tree_unflatten(treedef, host))
    return tuple(out)


def _gather(x):
    """A leaf of a multi-process sweep's result, gathered into a full host array."""
    if jnp.issubdtype(x.dtype, jax.dtypes.extended):  # keys: gather their data, rewrap
        data = multihost_utils.process_allgather(jax.random.key_data(x), tiled=True)
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    return multihost_utils.process_allgather(x, tiled=True)


def run(fn: Callable[..., Any], seeds: int | Sequence[int] | np.ndarray, *per_seed_args: Any,
        devices: Sequence[jax.Device] | None = None, chunk: int | None = None,
        callback: Callable[[np.ndarray, Any], Any] | None = None) -> Any:
    """Runs `fn(key, *args_i)` for every seed, vmapped and sharded over devices, in jitted calls.

    Without `chunk`, all seeds go in one call. The seed axis is padded (by repeating the
    last seed, and the last row of every per-seed argument) to a multiple of the device
    count, split evenly over the devices with `jax.shard_map`, and the padding is dropped
    from the result. The key of seed `s` is `jax.random.key(s)`, so a seed's random numbers
    are the same whatever the device count, chunking and other seeds (its results, up to
    float rounding: see the module docstring). Per-seed arguments (e.g. from `grid`) are
    traced, so a sweep over hyperparameter values compiles once for all of them.

    With `chunk`, the seeds (and the rows of the per-seed arguments) go in calls of `chunk`
    seeds each (in order; the last chunk is padded by repeating its last row), so the memory
    a sweep holds at once is one chunk's and not all seeds'. Every call has the same shape,
    `chunk` rounded up to a multiple of the device count, so it is compiled once and reused,
    also by a later sweep of other seeds (a resumed one); fewer seeds than `chunk` are
    padded up to it too, so pass `min(chunk, n_seeds)` for a single short sweep.

    A seed's result is the unchunked one, bit for bit where the per-device batch
    (`ceil(chunk / n_devices)`) gives the same program (always at the tests' sizes; at
    large sizes XLA may round differently for another batch size, see the module
    docstring). After each chunk, `callback(block_seeds, block_out)` gets that chunk's
    seeds `[k]` and results (leaves `[k, ...]`, padding dropped): a place to report
    progress and save partial results; an exception there stops the sweep.

    The sweep is jitted once per `fn` object, device set and padded call shape, and cached
    only while the caller holds `fn` (a weak reference: the cache never keeps `fn` or what
    it closes over alive). Pass the same function object (not a fresh lambda or bound
    method per call) to reuse the compiled code; a callable that cannot be weakly
    referenced (or hashed) is compiled again on every call.

    Several processes: after `jax.distributed.initialize()`, every process must make the
    same call (same `fn`, seeds and per-seed arguments). The default devices are then all
    global devices; each process places only its own devices' rows, and every process gets
    the full results as NumPy arrays (gathered with `multihost_utils.process_allgather`).

    Args:
        fn: per-seed function `fn(key, *args_i) -> pytree of arrays`, written for one
            unbatched seed (it is vmapped here). It must be traceable by `jax.jit`.
        seeds: an int `n` (seeds 0..n-1) or a 1-d list/array of integer seeds in
            [0, 2**32) (repeats allowed).
        *per_seed_args: pytrees of numeric arrays, every leaf `[n_seeds, ...]`; seed `i`'s
            call gets row `i` of every leaf (`args_i`). PRNG key leaves are refused (pass
            their `jax.random.key_data`).
        devices: devices to shard over; default all of `jax.devices()` (with one process:
            `jax.local_devices()`).
        chunk: seeds per call (a positive int); None (default): all seeds in one call.
        callback: optional `callback(block_seeds [k] uint32, block_out)`, called after each
            call (once without chunking).

    Returns:
        The pytree `fn` returns, each leaf with a new leading axis `[n_seeds, ...]` in the
        order of `seeds`. In one process, without `chunk` or with one chunk, the leaves
        stay JAX arrays (sharded over the devices when there is no padding); from several
        chunks, or over several processes, they are NumPy arrays on the host (PRNG key
        leaves stay JAX arrays).

    Raises:
        ValueError: `seeds` empty, negative, non-integer, too large, or not 1-d; a
            per-seed argument's leaf not a numeric array with a leading axis of
            `n_seeds`; `chunk` not a positive integer; `fn` or `callback` not callable;
            `devices` empty. Raised before any compilation.

    >>> out = run(lambda key: jax.random.uniform(key, (2,)), 3)
    >>> out.shape
    (3, 2)
    >>> bool((out[1] == jax.random.uniform(jax.random.key(1), (2,))).all())
    True
    >>> scaled = run(lambda key, s: s * jax.random.uniform(key), 3, np.array([1., 2., 4.]))
    >>> bool(scaled[2] == 4 * jax.random.uniform(jax.random.key(2)))
    True
    >>> done = []
    >>> chunked = run(lambda key: jax.random.uniform(key, (2,)), 5, chunk=2,
    ...               callback=lambda block, out: done.append(block.tolist()))
    >>> chunked.shape, done
    ((5, 2), [[0, 1], [2, 3], [4]])
    """
    seeds = check_seeds("seeds", seeds)
    chunk = check_chunk(chunk)
    if not callable(fn):
        raise ValueError(f"fn must be a callable fn(key, *args) -> pytree, "
                         f"got {type(fn).__name__}")
    if callback is not None and not callable(callback):
        raise ValueError(f"callback must be callable or None, got {type(callback).__name__}")
    args = _check_per_seed_args(per_seed_args, len(seeds))
    if devices is None:
        devices = jax.devices() if jax.process_count() > 1 else jax.local_devices()
    devices = tuple(devices)
    if not devices:
        raise ValueError("devices must name at least one device")
    n, n_dev = len(seeds), len(devices)
    sweep, sharding = _sweep_fn(fn, devices)
    local = sharding.is_fully_addressable  # False: the devices span several processes

    def put(x):  # x: [size, ...] on the host, the same in every process
        if local:
            return jax.device_put(x, sharding)
        # Each process transfers only the rows of its own devices.
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    def call(start, k):  # the k seeds from `start` on, in one call padded to `size`
        rows = jax.tree_util.tree_map(lambda x: put(_pad_rows(x[start:start + k], size)), args)
        out = sweep(put(_pad_rows(seeds[start:start + k], size)), *rows)
        if not local:
            out = jax.tree_util.tree_map(_gather, out)
        if size == k:
            return out
        return jax.tree_util.tree_map(lambda x: x[:k], out)

    # One call holds all seeds, or a chunk (a short last or only chunk padded to its size).
    size = -(-(n if chunk is None else chunk) // n_dev) * n_dev
    if chunk is None or n <= chunk:
        out = call(0, n)
        if callback is not None:
            callback(seeds, out)
        return out
    parts = []
    for start in range(0, n, chunk):
        block = seeds[start:start + chunk]
        out = jax.tree_util.tree_map(_to_host, call(start, len(block)))
        parts.append(out)
        if callback is not None:
            callback(block, out)
    return jax.tree_util.tree_map(_concat, *parts)


def grid(seeds: int | Sequence[int] | np.ndarray, **axes: Any
         ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Flat rows for `run`: every combination of hyperparameter values, by every seed.

    The points are the cartesian product of the axes' values, in the order the axes are
    given (the first varies slowest), and the seeds vary fastest, so a sweep's results
    reshape to `[len(axis_1), ..., len(axis_k), n_seeds, ...]` with `unflatten`. Every
    point uses the same seeds (a paired comparison of the values).

    Args:
        seeds: an int `n` (seeds 0..n-1) or a 1-d list/array of integer seeds (as `run`).
        **axes: name -> values, a non-empty list or array `[n_values, ...]` (numbers or
            arrays of one shape).

    Returns:
        `(flat_seeds, flat_axes)`: `flat_seeds` `[n_points * n_seeds]` uint32 and
        `flat_axes` name -> `[n_points * n_seeds, ...]`, `n_points` the product of the
        axes' lengths; pass them as `run(fn, flat_seeds, flat_axes)`.

    >>> seeds, hp = grid(2, lr=[0.1, 0.2, 0.3], decay=[0.0, 0.5])
    >>> seeds.tolist()
    [0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1]
    >>> hp["lr"].tolist()[:6], hp["decay"].tolist()[:6]
    ([0.1, 0.1, 0.1, 0.1, 0.2, 0.2], [0.0, 0.0, 0.5, 0.5, 0.0, 0.0])
    >>> out = run(lambda key, hp: hp["lr"] * jax.random.uniform(key), seeds, hp)
    >>> unflatten(out, (3, 2, 2)).shape  # [lr, decay, seed]
    (3, 2, 2)
    """
    seeds = check_seeds("seeds", seeds)
    values = []
    for name, vals in axes.items():
        try:
            v = np.asarray(vals)
        except Exception as err:  # noqa: BLE001 - reported as a clear ValueError
            raise ValueError(f"{name} must be a list or array of values, got {vals!r}") from err
        if v.ndim == 0 or len(v) == 0:
            raise ValueError(f"{name} must be a non-empty list or array of values, "
                             f"got {vals!r}")
        if v.dtype.kind in "OUS":
            raise ValueError(f"{name} must hold numbers (or numeric arrays of one shape), "
                             f"got dtype {v.dtype}")
        values.append(v)
    index = np.indices(tuple(len(v) for v in values) + (len(seeds),)).reshape(
        len(values) + 1, -1)  # [k + 1, n_points * n_seeds], the last axis varying fastest
    return seeds[index[-1]], {name: v[i] for name, v, i in zip(axes, values, index)}


def unflatten(tree: Any, shape: Sequence[int]) -> Any:
    """Reshapes every leaf's leading axis `[prod(shape), ...]` to `[*shape, ...]`.

    For a `grid` sweep, `shape` is `(len(axis_1), ..., len(axis_k), n_seeds)`. The leaves
    come back as NumPy arrays (PRNG keys stay JAX arrays): reshaping on the host compiles
    nothing.

    >>> unflatten({"x": np.arange(12).reshape(6, 2)}, (3, 2))["x"].shape
    (3, 2, 2)
    """
    shape = tuple(shape)
    if any(isinstance(s, (bool, np.bool_)) or not isinstance(s, (int, np.integer)) or s < 1
           for s in shape):
        raise ValueError(f"shape must be a tuple of positive integers, got {shape!r}")
    size = math.prod(shape)

    def one(path, x):
        if np.ndim(x) == 0 or x.shape[0] != size:
            raise ValueError(f"tree leaf {jax.tree_util.keystr(path)} of shape "
                             f"{np.shape(x)} has no leading axis of {size} = prod({shape})")
        return _to_host(x).reshape(shape + tuple(x.shape[1:]))

    return jax.tree_util.tree_map_with_path(one, tree)


def physical_memory_bytes() -> int:
    """This host's physical memory in bytes, or the cgroup (v2) limit where that is lower.

    >>> physical_memory_bytes() > 0
    True
    """
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    try:  # a container's limit; "max" (no limit) or no cgroup v2: keep the host's
        with open("/sys/fs/cgroup/memory.max") as f:
            total = min(total, int(f.read().strip()))
    except (OSError, ValueError):
        pass
    return int(total)


def chunk_for_memory(seed_bytes: float, *, fixed_bytes: float = 0.0, fraction: float = 0.5,
                     total_bytes: int | None = None, n_seeds: int | None = None) -> int:
    """The most seeds per chunk whose estimated peak memory fits in a share of the memory.

    The peak of a chunk of `c` seeds is estimated as `fixed_bytes + c * seed_bytes` (a
    process's memory before its first seed, plus a per-seed footprint: both measured per
    job, see the jobs' `SEED_BYTES`), and `c` is the largest count with that estimate at
    most `fraction * total_bytes`; at least 1. With `n_seeds`, the chunks are then evened
    out without raising the peak (20 seeds at a limit of 18 run as 2 x 10, not as 18 and 2
    padded to 18).

    Args:
        seed_bytes: estimated peak bytes per seed of one call (> 0).
        fixed_bytes: estimated bytes that do not grow with the seeds (>= 0).
        fraction: share of the memory a sweep may use, in (0, 1].
        total_bytes: the memory; default `physical_memory_bytes()`.
        n_seeds: the sweep's seed count, to even out its chunks (optional).

    Returns:
        A positive int chunk size.

    >>> chunk_for_memory(0.25e9, fixed_bytes=1e9, total_bytes=24e9)
    44
    >>> chunk_for_memory(1e9, fixed_bytes=5e9, total_bytes=8e9)
    1
    >>> chunk_for_memory(0.5e9, fixed_bytes=3e9, total_bytes=24e9, n_seeds=20)
    10
    """
    if not (isinstance(seed_bytes, (int, float)) and seed_bytes > 0):
        raise ValueError(f"seed_bytes must be a positive number, got {seed_bytes!r}")
    if not (isinstance(fixed_bytes, (int, float)) and fixed_bytes >= 0):
        raise ValueError(f"fixed_bytes must be a number >= 0, got {fixed_bytes!r}")
    if not (isinstance(fraction, (int, float)) and 0 < fraction <= 1):
        raise ValueError(f"fraction must lie in (0, 1], got {fraction!r}")
    total = physical_memory_bytes() if total_bytes is None else total_bytes
    limit = max(1, int((fraction * total - fixed_bytes) // seed_bytes))
    if n_seeds is None:
        return limit
    return -(-n_seeds // -(-n_seeds // limit))  # ceil(n / number of chunks)


# Two-sided 95% Student-t quantiles t_{0.975, df} for df = 1..30 (standard table values,
# checked against scipy.stats.t.ppf in tests/test_sweep.py).
_T975 = (12.706204736, 4.302652730, 3.182446305, 2.776445105, 2.570581836, 2.446911851,
         2.364624252, 2.306004135, 2.262157163, 2.228138852, 2.200985160, 2.178812830,
         2.160368656, 2.144786688, 2.131449546, 2.119905299, 2.109815578, 2.100922040,
         2.093024054, 2.085963447, 2.079613845, 2.073873068, 2.068657610, 2.063898562,
         2.059538553, 2.055529439, 2.051830516, 2.048407142, 2.045229642, 2.042272456)
_Z975 = 1.959963984540054


def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with `df` degrees of freedom (no scipy needed).

    A table for df <= 30; beyond, the Cornish-Fisher expansion of t in powers of 1/df around
    the normal quantile (four terms; absolute error below 1e-7 for df > 30).

    >>> round(t_quantile_975(9), 4)
    2.2622
    """
    if isinstance(df, bool) or not isinstance(df, (int, np.integer)) or df < 1:
        raise ValueError(f"df must be a positive integer, got {df!r}")
    if df <= len(_T975):
        return _T975[df - 1]
    z, d = _Z975, float(df)
    return (z + (z**3 + z) / (4 * d) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * d**2)
            + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * d**3)
            + (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / (92160 * d**4))


def summarise(x, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds and the half-width of its two-sided 95% Student-t interval.

    `ci95 = t_{0.975, n-1} * std(x, ddof=1) / sqrt(n)` with `n = x.shape[axis]`: the interval
    `mean +- ci95` covers the true mean 95% of the time when the per-seed values are i.i.d.
    normal (a fair approximation for means over seeds). With a single seed the interval is
    undefined and `ci95` is NaN. Computed in float64 on the host (it is for reporting).

    Args:
        x: per-seed values, e.g. `[n_seeds, ...]` from `run`.
        axis: the seed axis.

    Returns:
        `(mean, ci95)`, NumPy arrays of `x`'s shape without `axis` (0-d for a 1-d `x`).

    >>> mean, ci = summarise(np.array([1.0, 2.0, 3.0]))
    >>> float(mean), round(float(ci), 4)
    (2.0, 2.4841)
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        raise ValueError("x must have a seed axis, got a scalar")
    if not -x.ndim <= axis < x.ndim:
        raise ValueError(f"axis must be in [{-x.ndim}, {x.ndim}) for x of shape {x.shape}, "
                         f"got {axis}")
    n = x.shape[axis]
    if n == 0:
        raise ValueError(f"x must hold at least one value along axis {axis}, got shape {x.shape}")
    mean = x.mean(axis=axis)
    if n == 1:
        return mean, np.full_like(mean, np.nan)
    sem = x.std(axis=axis, ddof=1) / math.sqrt(n)
    return mean, t_quantile_975(n - 1) * sem
