"""FTrRBM: the factored three-way RBM (paper section 3.2), the paper's model.

The three-way tensor is factored as `W_ijk = sum_f Ws[f, i] Wh[f, j] Wt[f, k]`, so

    E(vs, h, vt) = sum_i (vs_i - a_i)^2 / (2 ss_i^2) + sum_k (vt_k - c_k)^2 / (2 st_k^2)
                   - sum_j b_j h_j - sum_f (Ws xs)_f (Wh h)_f (Wt xt)_f,   xs = vs/ss, xt = vt/st

(the standard Gaussian-Bernoulli signs: the paper writes the Gaussian terms with a minus sign,
which makes the energy unbounded below; biases are named by layer, as the paper swaps the
names b and c between sections). `to_full` gives the equivalent
`trrbm.Params`. All functions are written for ONE unbatched example; batch with `jax.vmap`.

Initial scale: each factor's gradient is a product of the other two projections, so the
factor matrices must not start too small (std 0.01: the reconstruction error barely moves) nor
too large (std 0.3: the mean-field Gaussian reconstruction diverges). The default
`factor_std=0.1` trains reliably at the paper's IP->CP size (measured; see the
`rbmtransfer.rbm.parallel_cd` docstring).
"""
import functools
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _runtime
from rbmtransfer._checks import check_key, check_positive
from rbmtransfer.rbm import _gaussian, trrbm


class Params(NamedTuple):
    """FTrRBM parameters (a pytree). Weight tensors are the leaves with ndim >= 2."""
    source_factors: chex.Array  # [n_factors, n_source]  Ws
    hidden_factors: chex.Array  # [n_factors, n_hidden]  Wh
    target_factors: chex.Array  # [n_factors, n_target]  Wt
    source_bias: chex.Array     # [n_source]  a
    target_bias: chex.Array     # [n_target]  c
    hidden_bias: chex.Array     # [n_hidden]  b
    source_log_var: chex.Array  # [n_source]  log sigma_s^2 (clamped)
    target_log_var: chex.Array  # [n_target]  log sigma_t^2 (clamped)


def init(key, n_source: int, n_target: int, n_hidden: int, n_factors: int = 25, *,
         factor_std: float = 0.1) -> Params:
    """Random FTrRBM parameters: factors ~ N(0, factor_std^2), biases and log-variances zero.

    The normals come from `_gaussian.standard_normals` (fast to compile), not `jax.random.normal`.

    Args:
        key: PRNG key.
        n_source, n_target, n_hidden, n_factors: layer sizes and number of factors.
        factor_std: standard deviation of the initial factor matrices (see module docstring).

    Returns:
        `Params`; `source_factors` has shape [n_factors, n_source].

    Raises:
        ValueError: a bad key, a size that is not a positive integer, or a non-positive
          `factor_std`.

    >>> p = init(jax.random.key(0), 5, 9, 80, 25)
    >>> p.source_factors.shape, p.hidden_factors.shape, p.target_factors.shape
    ((25, 5), (25, 80), (25, 9))
    """
    # The key is checked outside the jit, so a legacy key shares the typed key's compile.
    return _init(check_key("key", key), n_source, n_target, n_hidden, n_factors,
                 factor_std=factor_std)


# Jitted (sizes static): called eagerly, its PRNG ops would each be dispatched and compiled
# one by one (seconds on CPU); inside another jit this is inlined.
@functools.partial(_runtime.jit, static_argnames=("n_source", "n_target", "n_hidden", "n_factors",
                                             "factor_std"))
def _init(key, n_source: int, n_target: int, n_hidden: int, n_factors: int, *,
          factor_std: float) -> Params:
    for name, n in (("n_source", n_source), ("n_target", n_target), ("n_hidden", n_hidden),
                    ("n_factors", n_factors)):
        check_positive(name, n, integer=True)
    check_positive("factor_std", factor_std)
    ws, wh, wt = _gaussian.standard_normals(
        key, [(n_factors, n_source), (n_factors, n_hidden), (n_factors, n_target)])
    return Params(factor_std * ws, factor_std * wh, factor_std * wt,
                  jnp.zeros(n_source), jnp.zeros(n_target), jnp.zeros(n_hidden),
                  jnp.zeros(n_source), jnp.zeros(n_target))


def _check(params: Params, vs=None, h=None, vt=None):
    for x, w in ((vs, params.source_factors), (h, params.hidden_factors),
                 (vt, params.target_factors)):
        if x is not None:
            chex.assert_shape(x, (w.shape[1],))


def _source_proj(params, vs):
    return params.source_factors @ (vs / _gaussian.sigma(params.source_log_var))


def _target_proj(params, vt):
    return params.target_factors @ (vt / _gaussian.sigma(params.target_log_var))


def energy(params: Params, vs, h, vt):
    """Energy of one joint state (h may be 0/1 or probabilities): scalar.

    Args:
        params: `Params`. vs: [n_source]. h: [n_hidden]. vt: [n_target].

    >>> p = init(jax.random.key(0), 2, 3, 4, 5)
    >>> float(energy(p, jnp.zeros(2), jnp.zeros(4), jnp.zeros(3)))
    0.0
    """
    _check(params, vs, h, vt)
    fs, ft = _source_proj(params, vs), _target_proj(params, vt)
    fh = params.hidden_factors @ h
    return (_gaussian.quadratic(vs, params.source_bias, params.source_log_var)
            + _gaussian.quadratic(vt, params.target_bias, params.target_log_var)
            - jnp.dot(params.hidden_bias, h) - jnp.sum(fs * fh * ft))


def hidden_input(params: Params, vs, vt):
    """Total input to each hidden unit, `b + Wh^T ((Ws xs) * (Wt xt))`: [n_hidden]."""
    _check(params, vs, None, vt)
    return params.hidden_bias + params.hidden_factors.T @ (
        _source_proj(params, vs) * _target_proj(params, vt))


def hidden_probs(params: Params, vs, vt):
    """`p(h_j = 1 | vs, vt)`: [n_hidden].

    >>> p = init(jax.random.key(0), 2, 3, 4, 5)
    >>> hidden_probs(p, jnp.zeros(2), jnp.zeros(3)).tolist()
    [0.5, 0.5, 0.5, 0.5]
    """
    return jax.nn.sigmoid(hidden_input(params, vs, vt))


def free_energy(params: Params, vs, vt):
    """`F(vs, vt) = -log sum_h exp(-E(vs, h, vt))`, hidden units summed out: scalar.

    >>> p = init(jax.random.key(0), 2, 3, 4, 5)
    >>> round(float(free_energy(p, jnp.zeros(2), jnp.zeros(3))), 4)  # -4 log 2
    -2.7726
    """
    return _gaussian.free_energy(params, vs, vt, hidden_input(params, vs, vt))


def source_mean(params: Params, vt, h):
    """`E[vs | vt, h] = a + ss * Ws^T ((Wh h) * (Wt xt))`: [n_source]."""
    _check(params, None, h, vt)
    return params.source_bias + _gaussian.sigma(params.source_log_var) * (
        params.source_factors.T @ ((params.hidden_factors @ h) * _target_proj(params, vt)))


def target_mean(params: Params, vs, h):
    """`E[vt | vs, h] = c + st * Wt^T ((Ws xs) * (Wh h))`: [n_target]."""
    _check(params, vs, h, None)
    return params.target_bias + _gaussian.sigma(params.target_log_var) * (
        params.target_factors.T @ (_source_proj(params, vs) * (params.hidden_factors @ h)))


def cd_gradient(params: Params, vs0, h0, vt0, vs1, h1, vt1) -> Params:
    """Closed-form gradient of `mean_n E(data_n) - mean_n E(chain_n)` w.r.t. the parameters.

    Equal to `jax.grad` of `rbmtransfer.rbm.cd_loss` (a test checks it), but a handful of
    matrix products instead of autodiff through a vmapped energy: the trainer uses it when a
    model provides it (about half the ops of an epoch, and a faster compile).

    Args:
        params: `Params`. vs0, h0, vt0: [n, .] data states and p(h | data).
        vs1, h1, vt1: [n, .] chain states and p(h | chain).

    Returns:
        `Params` of gradients (the CD update is its negative).
    """
    chex.assert_rank([vs0, h0, vt0, vs1, h1, vt1], 2)
    # The projections are computed phase by phase exactly as `hidden_probs` computes them,
    # so inside the trainer XLA shares them with the chain's instead of recomputing them on
    # the stacked phases (measured, 32-seed sweep on 2 devices: about 1.9 -> 1.7 ms per seed
    # and epoch).
    proj_s = jax.vmap(_source_proj, (None, 0))
    proj_t = jax.vmap(_target_proj, (None, 0))
    fs = jnp.concatenate([proj_s(params, vs0), proj_s(params, vs1)])
    ft = jnp.concatenate([proj_t(params, vt0), proj_t(params, vt1)])
    v_s, h, v_t, w, xs, xt = _gaussian.scaled_phases(params, vs0, h0, vt0, vs1, h1, vt1)
    wfh = w[:, None] * (h @ params.hidden_factors.T)
    d_ws = -(wfh * ft).T @ xs
    d_wh = -(w[:, None] * fs * ft).T @ h
    d_wt = -(wfh * fs).T @ xt
    d_a, d_ls = _gaussian.bias_and_log_var_grads(
        v_s, w, params.source_bias, params.source_log_var,
        -jnp.sum(params.source_factors * d_ws, 0))
    d_c, d_lt = _gaussian.bias_and_log_var_grads(
        v_t, w, params.target_bias, params.target_log_var,
        -jnp.sum(params.target_factors * d_wt, 0))
    return Params(d_ws, d_wh, d_wt, d_a, d_c, -_gaussian.weighted_sum(w, h), d_ls, d_lt)


def to_full(params: Params) -> trrbm.Params:
    """The equivalent full-tensor `trrbm.Params`, `W_ijk = sum_f Ws[f,i] Wh[f,j] Wt[f,k]`.

    >>> p = init(jax.random.key(0), 2, 3, 4, 5)
    >>> to_full(p).weights.shape
    (2, 4, 3)
    """
    w = jnp.einsum("fi,fj,fk->ijk", params.source_factors, params.hidden_factors,
                   params.target_factors)
    return trrbm.Params(w, params.source_bias, params.target_bias, params.hidden_bias,
                        params.source_log_var, params.target_log_var)
