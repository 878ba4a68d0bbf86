"""Sparse (inducing-point) Gaussian process regression, one independent GP per output dimension.

The approximation is FITC, the "sparse pseudo-input Gaussian process" of Snelson & Ghahramani
(NIPS 2006), which the sparse-coded mapping's authors name; DTC/projected-process (no diagonal
correction) is an option. With `M` inducing inputs `Z`, `Kuu = L L^T`, `V = L^-1 Kuf` and
`Lambda = diag(Kff - V^T V) + noise` (DTC: `Lambda = noise`), the predictive mean is
`k(x*, Z) alpha` with `alpha = L^-T LB^-T beta`, `B = I + V Lambda^-1 V^T = LB LB^T` and
`beta = LB^-1 V Lambda^-1 y`; the cost is `O(n M^2)`.

Kernel: squared-exponential with one lengthscale per input dimension (ARD), a signal variance and
a noise variance, all per output dimension and stored as logs. Hyperparameters start at a median
heuristic (every lengthscale the median pairwise distance of the inputs, the signal variance the
output's variance, the noise a tenth of it) and are then refined by `n_steps` Adam steps on the
approximate negative log marginal likelihood (per point) of a random subset of `n_opt` training
points (all of them when `n` is smaller); `n_steps=0` keeps the heuristic. The inducing inputs
start at a random subset of the training inputs and, as in SPGP, are optimised with the
hyperparameters unless `optimise_inducing=False`. The final weights `alpha` use every training
point. Outputs are centred by their mean before fitting.

`fit_sparse_gp` is pure and wrapped in `jax.jit` with its sizes and flags static (one compile per
setting, inlined in a caller's `jit`); `predict` maps one input.
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax

from rbmtransfer import _linalg, _runtime
from rbmtransfer._checks import check_array, check_key

__all__ = ["GPState", "fit_sparse_gp", "predict", "negative_log_marginal_likelihood"]

_APPROXIMATIONS = ("fitc", "dtc")


class GPHyper(NamedTuple):
    """Hyperparameters and inducing inputs of ONE output dimension's GP."""
    inducing: chex.Array          # [M, din]
    log_lengthscale: chex.Array   # [din]
    log_signal: chex.Array        # []  log signal variance
    log_noise: chex.Array         # []  log noise variance


class GPState(NamedTuple):
    """A fitted sparse GP, one independent GP per output dimension (leading axis `dout`)."""
    inducing: chex.Array          # [dout, M, din]
    log_lengthscale: chex.Array   # [dout, din]
    log_signal: chex.Array        # [dout]
    log_noise: chex.Array         # [dout]
    alpha: chex.Array             # [dout, M]  predictive-mean weights on k(Z, x*)
    y_mean: chex.Array            # [dout]     the centring constant
    nlml: chex.Array              # [dout]     final negative log marginal likelihood per point


def _rbf(hyper: GPHyper, a: chex.Array, b: chex.Array) -> chex.Array:
    """Squared-exponential kernel matrix `[len(a), len(b)]`."""
    ell = jnp.exp(hyper.log_lengthscale)
    a, b = a / ell[None, :], b / ell[None, :]
    sq = (jnp.sum(a * a, 1)[:, None] + jnp.sum(b * b, 1)[None, :] - 2.0 * a @ b.T)
    return jnp.exp(hyper.log_signal) * jnp.exp(-0.5 * jnp.maximum(sq, 0.0))


def _terms(hyper: GPHyper, x: chex.Array, y: chex.Array, approximation: str, jitter: float):
    """Inverse Cholesky factors and `beta` shared by the likelihood and the predictive weights.

    The triangular factors are inverted once against the `[M, M]` identity and then applied by
    matrix products: on CPU this runs about twice as fast as triangular solves against the
    `[M, n]` right-hand side (measured), and `M` is small enough for explicit inverses. The
    Cholesky factors and inverses are plain-XLA loops (`rbmtransfer._linalg`): jaxlib's batched
    LAPACK kernels can deadlock XLA:CPU's thread pool, and these are differentiated.
    """
    m = hyper.inducing.shape[0]
    eye = jnp.eye(m, dtype=x.dtype)
    signal, noise = jnp.exp(hyper.log_signal), jnp.exp(hyper.log_noise)
    kuu = _rbf(hyper, hyper.inducing, hyper.inducing) + jitter * signal * eye
    chol_inv = _linalg.lower_inverse(_linalg.cholesky_xla(kuu))                # L^-1
    v = chol_inv @ _rbf(hyper, hyper.inducing, x)                              # [M, n]
    if approximation == "fitc":
        # Kff's diagonal is `signal` for the RBF kernel; clip rounding below zero.
        lam = jnp.maximum(signal - jnp.sum(v * v, 0), 0.0) + noise
    else:
        lam = jnp.full(x.shape[:1], noise, x.dtype)
    v_scaled = v / lam[None, :]
    chol_b = _linalg.cholesky_xla(eye + v_scaled @ v.T)
    chol_b_inv = _linalg.lower_inverse(chol_b)                                 # LB^-1
    beta = chol_b_inv @ (v_scaled @ y)                                         # [M]
    return chol_inv, chol_b, chol_b_inv, beta, lam


def negative_log_marginal_likelihood(hyper: GPHyper, x: chex.Array, y: chex.Array,
                                     approximation: str = "fitc", jitter: float = 1e-4):
    """Sparse-GP negative log marginal likelihood per point, for one output dimension.

    Args:
        hyper: the GP's hyperparameters and inducing inputs.
        x: `[n, din]` inputs.
        y: `[n]` centred outputs.
        approximation: "fitc" or "dtc" (static).
        jitter: diagonal added to `Kuu`, relative to the signal variance.

    Returns:
        A scalar, `-log p(y) / n` under the approximation.
    """
    chex.assert_rank([x, y], [2, 1])
    _, chol_b, _, beta, lam = _terms(hyper, x, y, approximation, jitter)
    n = x.shape[0]
    nlml = 0.5 * (jnp.sum(jnp.log(lam)) + 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol_b)))
                  + jnp.sum(y * y / lam) - jnp.sum(beta * beta) + n * math.log(2.0 * math.pi))
    return nlml / n


def _median_distance(key, x: chex.Array, n_max: int = 256) -> chex.Array:
    n = x.shape[0]
    sub = x[jax.random.choice(key, n, (min(n, n_max),), replace=False)]
    sq = jnp.sum((sub[:, None, :] - sub[None, :, :]) ** 2, -1)
    iu = jnp.triu_indices(sub.shape[0], 1)
    return jnp.maximum(jnp.sqrt(jnp.median(sq[iu])), 1e-3)


def fit_sparse_gp(key: chex.PRNGKey, x: chex.Array, y: chex.Array, n_inducing: int = 64,
                  n_steps: int = 50, learning_rate: float = 0.05, n_opt: int = 1000,
                  optimise_inducing: bool = True, approximation: str = "fitc",
                  jitter: float = 1e-4) -> GPState:
    """Fits one sparse GP per output dimension.

    Args:
        key: PRNG key (inducing subset, median-heuristic subset, optimisation subset).
        x: `[n, din]` inputs (standardised inputs suit the heuristic start).
        y: `[n, dout]` outputs.
        n_inducing: number of inducing inputs `M` (static; at most `n`).
        n_steps: Adam steps on the marginal likelihood (static; 0 keeps the median heuristic).
        learning_rate: Adam learning rate on the log-hyperparameters and inducing inputs.
        n_opt: size of the random subset the likelihood is optimised on (static).
        optimise_inducing: also optimise the inducing inputs (SPGP); else keep the subset.
        approximation: "fitc" (default, SPGP) or "dtc" (static).
        jitter: diagonal added to `Kuu`, relative to the signal variance.

    Returns:
        A `GPState`.

    >>> x = jnp.linspace(-2, 2, 40)[:, None]
    >>> state = fit_sparse_gp(jax.random.key(0), x, jnp.sin(x), n_inducing=8, n_steps=0)
    >>> bool(abs(predict(state, jnp.array([0.5]))[0] - jnp.sin(0.5)) < 0.1)
    True
    """
    # The key is checked outside the jit, so a legacy key shares the typed key's compile.
    return _fit_sparse_gp(check_key("key", key), x, y, n_inducing, n_steps, learning_rate,
                          n_opt, optimise_inducing, approximation, jitter)


@functools.partial(_runtime.jit, static_argnames=(
    "n_inducing", "n_steps", "n_opt", "optimise_inducing", "approximation"))
def _fit_sparse_gp(key, x, y, n_inducing: int, n_steps: int, learning_rate, n_opt: int,
                   optimise_inducing: bool, approximation: str, jitter) -> GPState:
    # Shape checks only (jitted: values are tracers here).
    check_array("x", x, ndim=2, min_len=1, finite=False)
    check_array("y", y, ndim=2, shape=(x.shape[0], None), finite=False)
    if approximation not in _APPROXIMATIONS:
        raise ValueError(f"unknown approximation {approximation!r}; expected one of "
                         f"{_APPROXIMATIONS}")
    n, din = x.shape
    if n_inducing > n:
        raise ValueError(f"n_inducing ({n_inducing}) must not exceed the number of points ({n})")
    k_ind, k_med, k_opt = jax.random.split(key, 3)
    y_mean = jnp.mean(y, 0, keepdims=True)
    yc = y - y_mean                                                        # [n, dout]
    var = jnp.maximum(jnp.var(yc, 0), 1e-6)                                # [dout]
    z0 = x[jax.random.choice(k_ind, n, (n_inducing,), replace=False)]
    log_ell0 = jnp.full((din,), jnp.log(_median_distance(k_med, x)), x.dtype)
    opt_idx = jax.random.choice(k_opt, n, (min(n, n_opt),), replace=False)
    x_opt, y_opt = x[opt_idx], yc[opt_idx]
    optimiser = optax.adam(learning_rate)

    def fit_one(y_col, y_opt_col, v):
        hyper = GPHyper(z0, log_ell0, jnp.log(v), jnp.log(0.1 * v))

        def loss(h):
            if not optimise_inducing:
                h = h._replace(inducing=jax.lax.stop_gradient(h.inducing))
            return negative_log_marginal_likelihood(h, x_opt, y_opt_col, approximation, jitter)

        def step(carry, _):
            h, opt_state = carry
            value, grads = jax.value_and_grad(loss)(h)
            updates, opt_state = optimiser.update(grads, opt_state, h)
            h = optax.apply_updates(h, updates)
            # A noise floor keeps Lambda (hence B's conditioning) away from zero in float32.
            h = h._replace(log_noise=jnp.maximum(h.log_noise, jnp.log(1e-4 * v)))
            return (h, opt_state), value

        (hyper, _), _ = jax.lax.scan(step, (hyper, optimiser.init(hyper)), None, length=n_steps)
        chol_inv, _, chol_b_inv, beta, _ = _terms(hyper, x, y_col, approximation, jitter)
        alpha = chol_inv.T @ (chol_b_inv.T @ beta)                         # L^-T LB^-T beta
        nlml = negative_log_marginal_likelihood(hyper, x, y_col, approximation, jitter)
        return hyper, alpha, nlml

    hyper, alpha, nlml = jax.vmap(fit_one, in_axes=(1, 1, 0))(yc, y_opt, var)
    return GPState(hyper.inducing, hyper.log_lengthscale, hyper.log_signal, hyper.log_noise,
                   alpha, y_mean[0], nlml)


def predict(state: GPState, x: chex.Array) -> chex.Array:
    """Predictive mean of every output dimension at one input.

    Args:
        state: a fitted `GPState`.
        x: `[din]` one input.

    Returns:
        `[dout]` the predictive means.

    >>> x = jnp.linspace(-2, 2, 40)[:, None]
    >>> state = fit_sparse_gp(jax.random.key(0), x, jnp.sin(x), n_inducing=8, n_steps=0)
    >>> predict(state, jnp.array([0.3])).shape
    (1,)
    """
    check_array("x", x, shape=(state.inducing.shape[-1],), finite=False)

    def one(z, log_ell, log_signal, alpha):
        hyper = GPHyper(z, log_ell, log_signal, log_signal)
        return _rbf(hyper, x[None, :], z)[0] @ alpha

    return jax.vmap(one)(state.inducing, state.log_lengthscale, state.log_signal,
                         state.alpha) + state.y_mean
