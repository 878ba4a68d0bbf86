"""Checks of arrays and PRNG keys, and what `jax.jit` sees of a value (traced? hashable?).

`check_array` checks rank, shape, leading length and (concrete arrays only) finiteness;
`check_key` returns one typed PRNG key, a legacy uint32[2] one wrapped; `check_seeds` turns a
count or a list of seeds into uint32 seeds.
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np


def is_traced(*xs) -> bool:
    """Whether any leaf of `xs` is a tracer (the call runs under `jax.jit`/`jax.vmap`)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(xs))


def _is_concrete(x) -> bool:
    return not is_traced(x)


def check_array(name: str, x, *, ndim: int | None = None, shape: Sequence[int | None] | None = None,
                min_len: int | None = None, finite: bool = True):
    """Checks rank, shape (None = any size), leading length and finiteness of `x`; returns it.

    >>> check_array("source", np.zeros((3, 5)), ndim=2, shape=(None, 5)).shape
    (3, 5)
    """
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        try:
            x = np.asarray(x)
        except Exception as err:  # noqa: BLE001 - reported as a clear ValueError
            raise ValueError(f"{name} must be an array, got {type(x).__name__}") from err
    # Strings, objects (ragged lists, None) are never valid numeric inputs. PRNG key arrays
    # (extended dtypes) and ml_dtypes such as bfloat16 (NumPy kind "V") are fine.
    if not jnp.issubdtype(x.dtype, jax.dtypes.extended):
        kind = np.dtype(x.dtype).kind
        if kind in "OUS" or (kind == "V" and not type(x.dtype).__module__.startswith("ml_dtypes")
                             and not np.dtype(x.dtype).type.__module__.startswith("ml_dtypes")):
            raise ValueError(f"{name} must be a numeric array, got dtype {x.dtype}")
    if ndim is not None and x.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-d array, got shape {tuple(x.shape)}")
    if shape is not None:
        if x.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if min_len is not None and (x.ndim == 0 or x.shape[0] < min_len):
        raise ValueError(f"{name} must hold at least {min_len} rows, got shape {tuple(x.shape)}")
    # jnp.issubdtype also knows bfloat16 (np.issubdtype does not); x.dtype avoids a copy.
    if finite and _is_concrete(x) and (jnp.issubdtype(x.dtype, jnp.floating)
                                       or jnp.issubdtype(x.dtype, jnp.complexfloating)):
        values = np.asarray(x)
        bad = ~np.isfinite(values)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name} must be finite, found {values[where]} at index {where} "
                             f"({int(bad.sum())} non-finite values in all)")
    return x


def check_key(name: str, key) -> jax.Array:
    """Checks that `key` is one PRNG key; returns it as a typed key (dtype `key<...>`, shape []).

    Takes a typed key (`jax.random.key(seed)`) as it is, and a legacy raw key
    (`jax.random.PRNGKey(seed)`: uint32[2], concrete or traced, e.g. one row of a vmapped
    uint32[n, 2] batch) wrapped by `jax.random.wrap_key_data`, so both give the same random
    streams: `PRNGKey(s)` and `key(s)` hold the same key data. The package's own threefry
    (`rbmtransfer._prng`) reads typed keys only, so every public function that takes a key
    passes it through here first.

    >>> check_key("key", jax.random.PRNGKey(3)).dtype
    key<fry>
    """
    shape = getattr(key, "shape", None)
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        if shape != ():
            raise ValueError(f"{name} must be a single PRNG key, got a key array of shape "
                             f"{tuple(shape)}")
        return key
    is_uint32 = dtype is not None and not jnp.issubdtype(dtype, jax.dtypes.extended) and (
        np.dtype(dtype) == np.uint32)
    if is_uint32 and tuple(shape) == (2,):
        return jax.random.wrap_key_data(key)
    if is_uint32 and len(shape) >= 2 and tuple(shape[-1:]) == (2,):
        raise ValueError(f"{name} must be a single PRNG key, got legacy keys of shape "
                         f"{tuple(shape)} (vmap over them, or pass one row)")
    what = type(key).__name__ + (f" {np.dtype(dtype)}" if dtype is not None else "") + (
        f" of shape {tuple(shape)}" if shape is not None else "")
    raise ValueError(f"{name} must be a PRNG key (jax.random.key(seed), or a legacy "
                     f"jax.random.PRNGKey(seed): uint32[2]), got {what}")


def check_seeds(name: str, seeds) -> np.ndarray:
    """Turns a seed count `n` (seeds 0..n-1) or a 1-d list/array of integer seeds into uint32.

    Seeds must be integers in [0, 2**32) (the range `jax.random.key` takes without loss);
    integral floats such as 3.0 are refused so that a typo is not silently rounded.

    >>> check_seeds("seeds", 3)
    array([0, 1, 2], dtype=uint32)
    >>> check_seeds("seeds", [7, 11])
    array([ 7, 11], dtype=uint32)
    """
    if isinstance(seeds, (bool, np.bool_)):
        raise ValueError(f"{name} must be a positive count or a list of integer seeds, "
                         f"got {seeds!r}")
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ValueError(f"{name} as a count must be at least 1, got {seeds}")
        if seeds > 2**32:
            raise ValueError(f"{name} as a count must be at most 2**32, got {seeds}")
        return np.arange(int(seeds), dtype=np.uint32)
    if isinstance(seeds, (str, bytes)) or isinstance(seeds, jax.core.Tracer):
        raise ValueError(f"{name} must be a count or a list of integer seeds, got {seeds!r}")
    try:
        arr = np.asarray(seeds)
    except Exception as err:  # noqa: BLE001 - reported as a clear ValueError
        raise ValueError(f"{name} must be a count or a list of integer seeds, "
                         f"got {seeds!r}") from err
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-d list of seeds, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must hold at least one seed, got none")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}: {seeds!r}")
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi >= 2**32:
        raise ValueError(f"{name} must lie in [0, 2**32), got values in [{lo}, {hi}]")
    return arr.astype(np.uint32)


def is_hashable(x) -> bool:
    """Whether `x` can key a cache (a jit's static argument, an `lru_cache`)."""
    try:
        hash(x)
    except TypeError:
        return False
    return True

