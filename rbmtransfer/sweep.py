"""Seed sweeps: one per-seed function, vmapped over seeds and sharded over all devices.

`run(fn, seeds, *per_seed_args)` evaluates `fn(key, *args_i)` for every seed in one jitted
call, the seed axis split over the devices (one CPU, a GPU, several host devices, or several
hosts after `jax.distributed.initialize()`); `grid` builds per-seed rows for a
hyperparameter grid and `unflatten` reshapes the results back to it. `run`'s docstring says
what stays the same across device counts and what may round differently.
"""
from __future__ import annotations

import math
import weakref
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rbmtransfer import _exported, _runtime
from rbmtransfer._checks import check_seeds
from rbmtransfer.memory import chunk_for_memory, physical_memory_bytes
from rbmtransfer.stats import summarise, t_quantile_975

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
        callback: Callable[[np.ndarray, Any], Any] | None = None,
        program_key: str | None = None) -> Any:
    """Runs `fn(key, *args_i)` for every seed, vmapped and sharded over devices, in jitted calls.

    Without `chunk`, all seeds go in one call. The seed axis is padded (by repeating the
    last seed, and the last row of every per-seed argument) to a multiple of the device
    count, split evenly over the devices with `jax.shard_map`, and the padding is dropped
    from the result. The key of seed `s` is `jax.random.key(s)`, so a seed's random numbers
    are the same whatever the device count, chunking and other seeds; its floating-point
    results can still differ in the last bits, since XLA compiles another program for
    another per-device batch and long RL loops amplify rounding (the full IP->CP experiment,
    20 seeds on 2 devices against 1, moved the random-sample control's mean by 0.6 of ~1000
    steps, same conclusions). Per-seed arguments (e.g. from `grid`) are
    traced, so a sweep over hyperparameter values compiles once for all of them.

    With `chunk`, the seeds (and the rows of the per-seed arguments) go in calls of `chunk`
    seeds each (in order; the last chunk is padded by repeating its last row), so the memory
    a sweep holds at once is one chunk's and not all seeds'. Every call has the same shape,
    `chunk` rounded up to a multiple of the device count, so it is compiled once and reused,
    also by a later sweep of other seeds (a resumed one); fewer seeds than `chunk` are
    padded up to it too, so pass `min(chunk, n_seeds)` for a single short sweep.

    A seed's result is the unchunked one, bit for bit where the per-device batch
    (`ceil(chunk / n_devices)`) gives the same program (always at the tests' sizes; at
    large sizes XLA may round differently for another batch size). After each chunk,
    `callback(block_seeds, block_out)` gets that chunk's seeds `[k]` and results (leaves
    `[k, ...]`, padding dropped): a place to report progress and save partial results; an
    exception there stops the sweep.

    The sweep is jitted once per `fn` object, device set and padded call shape, and cached
    only while the caller holds `fn` (a weak reference: the cache never keeps `fn` or what
    it closes over alive). Pass the same function object (not a fresh lambda or bound
    method per call) to reuse the compiled code; a callable that cannot be weakly
    referenced (or hashed) is compiled again on every call.

    On a multi-core CPU, XLA runs one sweep's small batched products on about one core, so
    several host devices (`XLA_FLAGS=--xla_force_host_platform_device_count=N`, one per
    core) speed a sweep up. Code inside a sweep calls LAPACK through `rbmtransfer._linalg`,
    one matrix at a time: jaxlib's batched LAPACK kernels block XLA:CPU's pool workers and
    can deadlock the pool.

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
        program_key: a name that, with the package's source and the call's shapes,
            determines `fn`'s program (everything `fn` closes over). Where the export cache
            is on (`rbmtransfer._exported`; the `rbmtransfer` command turns it on), the
            traced sweep is saved under it and a later process loads it instead of tracing
            `fn` again. None (default): `fn` is traced in every process.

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
            `devices` empty; `program_key` not a non-empty string. Raised before any
            compilation.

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
    if program_key is not None and not (isinstance(program_key, str) and program_key):
        raise ValueError(f"program_key must be a non-empty string or None, got "
                         f"{program_key!r}")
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
        out = _exported.call(sweep, program_key if local else None,
                             put(_pad_rows(seeds[start:start + k], size)), *rows)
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
