"""TrRBM: the full three-way RBM (paper section 3.1), with the standard Gaussian-Bernoulli energy.

    E(vs, h, vt) = sum_i (vs_i - a_i)^2 / (2 ss_i^2) + sum_k (vt_k - c_k)^2 / (2 st_k^2)
                   - sum_j b_j h_j - sum_ijk W_ijk (vs_i / ss_i) h_j (vt_k / st_k)

with `a = source_bias`, `c = target_bias`, `b = hidden_bias` (named by layer: the paper swaps
b and c between sections) and `log ss^2 = source_log_var`, `log st^2 = target_log_var`
(zero, i.e. sigma = 1 on standardised data, unless the trainer is told to learn them).
All functions are written for ONE unbatched example; batch them with `jax.vmap`.
"""
import functools
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _runtime
from rbmtransfer._checks import check_key, check_positive
from rbmtransfer.rbm import _gaussian


class Params(NamedTuple):
    """TrRBM parameters (a pytree). Weight tensors are the leaves with ndim >= 2."""
    weights: chex.Array         # [n_source, n_hidden, n_target]  W_ijk
    source_bias: chex.Array     # [n_source]  a
    target_bias: chex.Array     # [n_target]  c
    hidden_bias: chex.Array     # [n_hidden]  b
    source_log_var: chex.Array  # [n_source]  log sigma_s^2 (clamped)
    target_log_var: chex.Array  # [n_target]  log sigma_t^2 (clamped)


def init(key, n_source: int, n_target: int, n_hidden: int, *, weight_std: float = 0.01) -> Params:
    """Random TrRBM parameters: weights ~ N(0, weight_std^2), biases and log-variances zero.

    Args:
        key: PRNG key.
        n_source, n_target, n_hidden: layer sizes.
        weight_std: standard deviation of the initial three-way weights.

    Returns:
        `Params` with `weights` of shape [n_source, n_hidden, n_target].

    Raises:
        ValueError: a bad key, a size that is not a positive integer, or a non-positive
          `weight_std`.

    >>> p = init(jax.random.key(0), 5, 9, 8)
    >>> p.weights.shape
    (5, 8, 9)
    """
    # The key is checked outside the jit, so a legacy key shares the typed key's compile.
    return _init(check_key("key", key), n_source, n_target, n_hidden, weight_std=weight_std)


# Jitted (sizes static): called eagerly, its PRNG ops would each be dispatched and compiled
# one by one (seconds on CPU); inside another jit this is inlined.
@functools.partial(_runtime.jit,
                   static_argnames=("n_source", "n_target", "n_hidden", "weight_std"))
def _init(key, n_source: int, n_target: int, n_hidden: int, *, weight_std: float) -> Params:
    for name, n in (("n_source", n_source), ("n_target", n_target), ("n_hidden", n_hidden)):
        check_positive(name, n, integer=True)
    check_positive("weight_std", weight_std)
    w = weight_std * _gaussian.standard_normals(key, [(n_source, n_hidden, n_target)])[0]
    return Params(w, jnp.zeros(n_source), jnp.zeros(n_target), jnp.zeros(n_hidden),
                  jnp.zeros(n_source), jnp.zeros(n_target))


def _check(params: Params, vs=None, h=None, vt=None):
    ns, nh, nt = params.weights.shape
    for x, n in ((vs, ns), (h, nh), (vt, nt)):
        if x is not None:
            chex.assert_shape(x, (n,))


def _scaled(params: Params, vs, vt):
    return vs / _gaussian.sigma(params.source_log_var), vt / _gaussian.sigma(params.target_log_var)


def energy(params: Params, vs, h, vt):
    """Energy of one joint state.

    Args:
        params: `Params`.
        vs: [n_source] source visible state. h: [n_hidden] hidden state (0/1 or
            probabilities: the energy is linear in h). vt: [n_target] target visible state.

    Returns:
        Scalar energy.

    >>> p = init(jax.random.key(0), 2, 3, 4)
    >>> float(energy(p, jnp.zeros(2), jnp.zeros(4), jnp.zeros(3)))
    0.0
    """
    _check(params, vs, h, vt)
    xs, xt = _scaled(params, vs, vt)
    return (_gaussian.quadratic(vs, params.source_bias, params.source_log_var)
            + _gaussian.quadratic(vt, params.target_bias, params.target_log_var)
            - jnp.dot(params.hidden_bias, h)
            - jnp.einsum("ijk,i,j,k->", params.weights, xs, h, xt))


def hidden_input(params: Params, vs, vt):
    """Total input to each hidden unit, `b_j + sum_ik W_ijk xs_i xt_k`: [n_hidden]."""
    _check(params, vs, None, vt)
    xs, xt = _scaled(params, vs, vt)
    return params.hidden_bias + jnp.einsum("ijk,i,k->j", params.weights, xs, xt)


def hidden_probs(params: Params, vs, vt):
    """`p(h_j = 1 | vs, vt)`: [n_hidden].

    >>> p = init(jax.random.key(0), 2, 3, 4)
    >>> hidden_probs(p, jnp.zeros(2), jnp.zeros(3)).tolist()
    [0.5, 0.5, 0.5, 0.5]
    """
    return jax.nn.sigmoid(hidden_input(params, vs, vt))


def free_energy(params: Params, vs, vt):
    """`F(vs, vt) = -log sum_h exp(-E(vs, h, vt))`, hidden units summed out analytically.

    >>> p = init(jax.random.key(0), 2, 3, 4)
    >>> round(float(free_energy(p, jnp.zeros(2), jnp.zeros(3))), 4)  # -4 log 2
    -2.7726
    """
    return _gaussian.free_energy(params, vs, vt, hidden_input(params, vs, vt))


def source_mean(params: Params, vt, h):
    """`E[vs | vt, h] = a + ss * sum_jk W_ijk h_j vt_k / st_k`: [n_source]."""
    _check(params, None, h, vt)
    xt = vt / _gaussian.sigma(params.target_log_var)
    return params.source_bias + _gaussian.sigma(params.source_log_var) * jnp.einsum(
        "ijk,j,k->i", params.weights, h, xt)


def target_mean(params: Params, vs, h):
    """`E[vt | vs, h] = c + st * sum_ij W_ijk vs_i / ss_i h_j`: [n_target]."""
    _check(params, vs, h, None)
    xs = vs / _gaussian.sigma(params.source_log_var)
    return params.target_bias + _gaussian.sigma(params.target_log_var) * jnp.einsum(
        "ijk,i,j->k", params.weights, xs, h)


def cd_gradient(params: Params, vs0, h0, vt0, vs1, h1, vt1) -> Params:
    """Closed-form gradient of `mean_n E(data_n) - mean_n E(chain_n)` w.r.t. the parameters.

    Equal to `jax.grad` of `rbmtransfer.rbm.cd_loss` (a test checks it); the trainer uses it
    instead of autodiff (fewer ops, faster compile).

    Args:
        params: `Params`. vs0, h0, vt0: [n, .] data states and p(h | data).
        vs1, h1, vt1: [n, .] chain states and p(h | chain).

    Returns:
        `Params` of gradients (the CD update is its negative).
    """
    chex.assert_rank([vs0, h0, vt0, vs1, h1, vt1], 2)
    v_s, h, v_t, w, xs, xt = _gaussian.scaled_phases(params, vs0, h0, vt0, vs1, h1, vt1)
    d_w = -jnp.einsum("ni,nj,nk->ijk", w[:, None] * xs, h, xt)
    d_a, d_ls = _gaussian.bias_and_log_var_grads(
        v_s, w, params.source_bias, params.source_log_var,
        -jnp.sum(params.weights * d_w, (1, 2)))
    d_c, d_lt = _gaussian.bias_and_log_var_grads(
        v_t, w, params.target_bias, params.target_log_var,
        -jnp.sum(params.weights * d_w, (0, 1)))
    return Params(d_w, d_a, d_c, -_gaussian.weighted_sum(w, h), d_ls, d_lt)
