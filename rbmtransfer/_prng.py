"""Threefry-2x32 random bits written out in plain jnp ops, so XLA fuses them on CPU.

JAX lowers its threefry hash on CPU as a rolled 5-iteration loop whose every round writes
whole intermediate arrays to memory; on this project's CPU that costs tens of ns per random
word, more than a cart-pole step. The same hash written with its 20 rounds unrolled becomes
one fused elementwise loop (about 1 ns per word). `threefry2x32` below is bit-for-bit JAX's
`jax.extend.random.threefry_2x32` (a test checks it); `bits`, `split` and `uniform` use it
with their own counter layout, so their values differ from `jax.random.bits`/`split`/
`uniform` for the same key, but they are as random and equally reproducible per key.

Keys are JAX typed keys of the default threefry implementation (`jax.random.key`); other
key implementations fall back to the `jax.random` functions. Raw uint32 keys are refused:
`jax.random` would read them as threefry keys while this module's layout differs, so a
legacy `jax.random.PRNGKey` would silently give other streams than the typed key with the
same data. The public entry points wrap legacy keys first (`rbmtransfer._checks.check_key`).
"""
import os

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime

Array = jax.Array

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _rotl(x, r):
    return (x << np.uint32(r)) | (x >> np.uint32(32 - r))


def _hash(k1: Array, k2: Array, x1: Array, x2: Array) -> tuple[Array, Array]:
    """The Threefry-2x32 block function (20 rounds), elementwise over `x1`, `x2` (uint32)."""
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(0x1BD11BDA))
    x1 = x1 + ks[0]
    x2 = x2 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x1 = x1 + x2
            x2 = _rotl(x2, r) ^ x1
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


# Jitted: a program that draws at many places (the job's sample-set stage has about 160
# call sites) traces and lowers the 20 rounds once per shape instead of once per call; XLA
# inlines the call, so the compiled code and its bits are the same.
threefry2x32 = _runtime.jit(_hash)

ROLLED_VARIABLE = "RBMTRANSFER_ROLLED_THREEFRY"
_lowering: list[str] = []


def use_unrolled_threefry() -> str:
    """Lowers JAX's own threefry hash (`jax.extend.random.threefry2x32_p`, behind every
    `jax.random` draw, split and fold-in of a threefry key) on CPU with `threefry2x32`'s
    unrolled rounds, as JAX lowers it on every other platform; JAX's CPU rule rolls them
    into a 5-iteration loop.

    The same integer ops in the same order, so every random bit is the same (a test checks
    it against JAX's own lowering in a fresh process). XLA:CPU compiles the unrolled hash
    into one fused elementwise kernel and the rolled one into a while loop of several
    kernels per call site; the package's programs hash at hundreds of sites, and unrolled
    they compile in about a fifth less time. Process-wide, for the user's draws too, so the
    `rbmtransfer` command and the test suite call it and importing the package does not;
    call it yourself before your first jit for the same saving. Idempotent.
    `RBMTRANSFER_ROLLED_THREEFRY=1` in the environment leaves JAX's lowering as it is.

    Returns "unrolled", or "jax default" (opted out, or a jax without the public
    `jax.extend.random.threefry2x32_p` and `jax.interpreters.mlir.register_lowering`).
    """
    if _lowering:
        return _lowering[0]
    if os.environ.get(ROLLED_VARIABLE, "").lower() in ("1", "on", "true", "yes"):
        _lowering.append("jax default")
        return _lowering[0]
    try:
        from jax.extend.random import threefry2x32_p
        from jax.interpreters import mlir
    except ImportError:
        _lowering.append("jax default")
        return _lowering[0]
    mlir.register_lowering(threefry2x32_p, mlir.lower_fun(_hash, multiple_results=True),
                           platform="cpu")
    _lowering.append("unrolled")
    return _lowering[0]


def _is_threefry(key: Array) -> bool:
    if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        raise TypeError(f"rbmtransfer._prng takes typed keys, got {key.dtype}{list(key.shape)}: "
                        f"the public entry point should have passed it through "
                        f"_checks.check_key")
    return jnp.shape(jax.random.key_data(key))[-1:] == (2,) and "fry" in str(key.dtype)


def bits(key: Array, shape: tuple[int, ...]) -> Array:
    """Uniform random uint32 words of `shape` from one typed key (one block per 2 words)."""
    if not _is_threefry(key):
        return jax.random.bits(key, shape, jnp.uint32)
    size = int(np.prod(shape, dtype=np.int64))
    half = -(-size // 2)
    k = jax.random.key_data(key)
    counter = jnp.arange(half, dtype=jnp.uint32)
    y1, y2 = threefry2x32(k[0], k[1], counter, counter ^ np.uint32(0x9E3779B9))
    return jnp.concatenate([y1, y2])[:size].reshape(shape)


def split(key: Array, num: int = 2) -> Array:
    """`num` new typed keys [num] derived from `key` (one block each)."""
    if not _is_threefry(key):
        return jax.random.split(key, num)
    k = jax.random.key_data(key)
    counter = jnp.arange(num, dtype=jnp.uint32)
    # A distinct tweak from `bits` keeps the key stream apart from the word stream.
    y1, y2 = threefry2x32(k[0], k[1], counter, jnp.full((num,), 0x85EBCA6B, jnp.uint32))
    return jax.random.wrap_key_data(jnp.stack([y1, y2], axis=-1))


def uniform(key: Array, shape: tuple[int, ...], minval=0.0, maxval=1.0) -> Array:
    """Uniform float32 in [minval, maxval) from 23 random mantissa bits per number."""
    w = bits(key, shape)
    unit = jax.lax.bitcast_convert_type((w >> np.uint32(9)) | np.uint32(0x3F800000),
                                        jnp.float32) - 1.0
    minval = jnp.asarray(minval, jnp.float32)
    maxval = jnp.asarray(maxval, jnp.float32)
    return jnp.maximum(minval, unit * (maxval - minval) + minval)
