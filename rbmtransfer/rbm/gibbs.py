"""Gibbs chains for three-way RBMs, many chains at once (shared by training and transfer).

One step of a free chain (training's negative phase):

    h ~ p(h | vs, vt);  vs <- E[vs | vt, h];  vt <- E[vt | vs_new, h]

i.e. block Gibbs with mean-field (noise-free) Gaussian reconstructions, as Hinton's practical
guide and the Taylor/Hinton and Memisevic factored-model code do. Given h the two visible layers
still interact through the three-way term, so they are updated one after the other (source
first), which keeps each update an exact conditional. With the source clamped (transfer) a step
is `h ~ p(h | vs, vt); vt <- E[vt | vs, h]`.

Sampling the hidden layer is a large part of an epoch on CPU and JAX's threefry PRNG costs about
9 ns per 32-bit number there, so each hidden unit's Bernoulli draw uses a 16-bit uniform (two per
32-bit word; resolution 2^-16, far below any effect on CD): this halves the PRNG cost (measured:
2.0 -> 1.2 ms per IP->CP epoch), and the words come from `rbmtransfer._prng.bits`, the
same Threefry-2x32 hash unrolled so XLA fuses it (measured 0.9 -> 0.3 ms per IP->CP epoch's
120k words; its values differ from `jax.random.bits` for the same key). JAX's 'rbg'/
'unsafe_rbg' PRNGs were measured slower on this CPU (3.9 and 5.6 ms), so the default threefry
key is used.
"""
from typing import Any, NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _prng


class Chain(NamedTuple):
    """State of a batch of chains."""
    vs: chex.Array       # [n, n_source]
    vt: chex.Array       # [n, n_target]
    h_probs: chex.Array  # [n, n_hidden]  p(h | vs, vt) at the final state


def uniform16(key, shape):
    """Uniforms in (0, 1) with 16-bit resolution, two per 32-bit word of `_prng.bits(key, .)`.

    >>> u = uniform16(jax.random.key(0), (3, 5))
    >>> u.shape, bool((u > 0).all() & (u < 1).all())
    ((3, 5), True)
    """
    key = _checks.check_key("key", key)
    return words_to_uniform16(_prng.bits(key, (n_words16(shape),)), shape)


def _size(shape) -> int:
    n = 1
    for s in shape:
        n *= s
    return n


def n_words16(shape) -> int:
    """Number of 32-bit words `words_to_uniform16` needs for `shape`."""
    return (_size(shape) + 1) // 2


def words_to_uniform16(words, shape):
    """Uniforms of `shape` from words [n_words16(shape)]: high halves first, then low halves.

    The trainer draws one epoch's words at once and converts each batch's row of them inside
    its loop: under vmap over seeds the scan's inputs are transposed to batch-major (a copy),
    and uint32 words are half the bytes of the float32 uniforms.
    """
    chex.assert_shape(words, (n_words16(shape),))
    halves = jnp.concatenate([words >> 16, words & 0xFFFF])[:_size(shape)]
    return ((halves.astype(jnp.float32) + 0.5) * (1.0 / 65536.0)).reshape(shape)


def n_hidden(model: Any, params, n_source: int, n_target: int) -> int:
    """Hidden layer size of `params` (static, from shapes only)."""
    return jax.eval_shape(model.hidden_probs, params, jnp.zeros(n_source),
                          jnp.zeros(n_target)).shape[0]


def run_chains(key, model: Any, params, vs, vt, k: int, *, clamp_source: bool = False,
               clip: Optional[float] = None) -> Chain:
    """Runs `k` Gibbs steps of `n` chains in parallel from `(vs, vt)`.

    Args:
        key: PRNG key (one draw of `uniform16(key, (k, n, n_hidden))` feeds all hidden samples).
        model: an object with `hidden_probs`, `source_mean`, `target_mean` (e.g. the
            `rbmtransfer.rbm.ftrrbm` module).
        params: the model's parameters.
        vs: [n, n_source] initial source states (standardised units).
        vt: [n, n_target] initial target states.
        k: number of Gibbs steps (static, >= 1).
        clamp_source: keep `vs` fixed (transfer inference) instead of resampling it.
        clip: if set, clip the mean-field reconstructions to [-clip, clip] (a stabiliser).

    Returns:
        `Chain` after k steps; `vs`, `vt` are the final mean-field states.

    >>> from rbmtransfer.rbm import ftrrbm
    >>> p = ftrrbm.init(jax.random.key(0), 5, 9, 8, 4)
    >>> c = run_chains(jax.random.key(1), ftrrbm, p, jnp.zeros((3, 5)), jnp.zeros((3, 9)), 2)
    >>> c.vt.shape, c.h_probs.shape
    ((3, 9), (3, 8))
    """
    chex.assert_rank([vs, vt], 2)
    nh = n_hidden(model, params, vs.shape[1], vt.shape[1])
    noise = uniform16(key, (k, vs.shape[0], nh))
    return run_chains_with_noise(noise, model, params, vs, vt, clamp_source=clamp_source,
                                 clip=clip)


def run_chains_with_noise(noise, model: Any, params, vs, vt, *, clamp_source: bool = False,
                          clip: Optional[float] = None) -> Chain:
    """`run_chains` with the hidden layer's uniforms given: noise [k, n, n_hidden] in (0, 1).

    Step t samples `h = (noise[t] < p(h | vs, vt))`. The trainer draws one epoch's noise in a
    single PRNG call (fewer threefry kernels: faster to run and to compile).
    """
    chex.assert_rank([noise, vs, vt], [3, 2, 2])
    chex.assert_equal_shape_prefix([vs, vt], 1)
    hp = jax.vmap(model.hidden_probs, (None, 0, 0))
    smean = jax.vmap(model.source_mean, (None, 0, 0))
    tmean = jax.vmap(model.target_mean, (None, 0, 0))
    lim = (lambda x: jnp.clip(x, -clip, clip)) if clip is not None else (lambda x: x)
    p0 = hp(params, vs, vt)
    chex.assert_shape(noise, (None,) + p0.shape)

    def step(carry, u):
        vs, vt, p = carry
        h = (u < p).astype(p.dtype)
        if not clamp_source:
            vs = lim(smean(params, vt, h))
        vt = lim(tmean(params, vs, h))
        return (vs, vt, hp(params, vs, vt)), None

    (vs, vt, p), _ = jax.lax.scan(step, (vs, vt, p0), noise)
    return Chain(vs, vt, p)
