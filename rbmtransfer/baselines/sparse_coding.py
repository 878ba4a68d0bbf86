"""L1 sparse coding (FISTA) and dictionary learning, for the sparse-coded mapping baseline.

A dictionary is an array `[k, d]` holding `k` unit-norm atoms as rows; a code `c [k]`
reconstructs `x [d]` as `c @ dictionary`. Codes solve the lasso

    min_c  0.5 * ||x - c @ D||^2 + lam * ||c||_1

by FISTA (Beck & Teboulle, 2009) with the fixed step `1 / L`, `L` the largest eigenvalue of
`D D^T` (the Lipschitz constant of the smooth term's gradient). Dictionary learning alternates
FISTA codes for all rows (warm-started from the previous codes) with a least-squares dictionary
update (the method of optimal directions, Engan et al., 1999: `D = (C^T C + eps I)^-1 C^T X`)
followed by renormalising every atom to unit norm, which removes the scale ambiguity between
atoms and codes that the L1 penalty would otherwise exploit. An atom no code uses keeps its
previous value instead of collapsing to zero.

Core functions are unbatched (`sparse_codes` codes one vector); callers batch with `jax.vmap`.
Both public functions are wrapped in `jax.jit` with their sizes static, so repeated eager calls
reuse one compilation (inside a caller's `jit` they are simply inlined).
"""
from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _linalg, _runtime
from rbmtransfer._checks import check_array, check_key

__all__ = ["sparse_codes", "learn_dictionary", "lasso_objective"]

_TINY = 1e-8


def _lipschitz(dictionary: chex.Array) -> chex.Array:
    """Largest eigenvalue of `D D^T`, through the smaller of the two Gram matrices."""
    k, d = dictionary.shape
    gram = dictionary.T @ dictionary if d <= k else dictionary @ dictionary.T
    return jnp.maximum(_linalg.eigvalsh(gram)[-1], _TINY)


def _soft_threshold(z: chex.Array, t) -> chex.Array:
    return jnp.sign(z) * jnp.maximum(jnp.abs(z) - t, 0.0)


def lasso_objective(dictionary: chex.Array, x: chex.Array, code: chex.Array, lam) -> chex.Array:
    """The lasso objective `0.5 ||x - code @ D||^2 + lam ||code||_1` for one vector.

    Args:
        dictionary: `[k, d]` atoms as rows.
        x: `[d]` the signal.
        code: `[k]` its code.
        lam: L1 weight.

    Returns:
        A scalar.

    >>> float(lasso_objective(jnp.eye(2), jnp.array([1.0, 0.0]), jnp.array([1.0, 0.0]), 0.5))
    0.5
    """
    r = x - code @ dictionary
    return 0.5 * jnp.sum(r * r) + lam * jnp.sum(jnp.abs(code))


@functools.partial(_runtime.jit, static_argnames=("n_iter",))
def sparse_codes(dictionary: chex.Array, x: chex.Array, lam, n_iter: int = 100,
                 init: chex.Array | None = None) -> chex.Array:
    """The L1 sparse code of one vector by `n_iter` FISTA iterations.

    Args:
        dictionary: `[k, d]` atoms as rows (unit norm after `learn_dictionary`, but any
            dictionary works: the step is set from its spectrum).
        x: `[d]` the vector to code.
        lam: L1 weight (>= 0); larger gives sparser codes, shrunk towards zero by about `lam`.
        n_iter: number of FISTA iterations (static).
        init: optional `[k]` warm start (default zeros).

    Returns:
        `[k]` the code.

    >>> d = jnp.eye(3)
    >>> [round(float(v), 3) for v in sparse_codes(d, jnp.array([2.0, 0.05, -1.0]), 0.1, 50)]
    [1.9, 0.0, -0.9]
    """
    # Shape checks only (these functions are jitted: values are tracers here).
    check_array("dictionary", dictionary, ndim=2, finite=False)
    check_array("x", x, shape=(dictionary.shape[1],), finite=False)
    k = dictionary.shape[0]
    step = 1.0 / _lipschitz(dictionary)
    dx = dictionary @ x                       # [k], D x
    gram = dictionary @ dictionary.T          # [k, k]
    c0 = jnp.zeros((k,), x.dtype) if init is None else init
    check_array("init", c0, shape=(k,), finite=False)

    def body(carry, _):
        c_prev, y, t = carry
        # Gradient of 0.5 ||x - c D||^2 at y is (y D - x) D^T = gram y - D x.
        c = _soft_threshold(y - step * (gram @ y - dx), step * lam)
        t_next = 0.5 * (1.0 + jnp.sqrt(1.0 + 4.0 * t * t))
        y = c + ((t - 1.0) / t_next) * (c - c_prev)
        return (c, y, t_next), None

    (c, _, _), _ = jax.lax.scan(body, (c0, c0, jnp.asarray(1.0, x.dtype)), None, length=n_iter)
    return c


def _normalise_rows(new: chex.Array, old: chex.Array) -> chex.Array:
    norm = jnp.linalg.norm(new, axis=1, keepdims=True)
    ok = norm > 1e-6
    return jnp.where(ok, new / jnp.where(ok, norm, 1.0), old)


def learn_dictionary(key: chex.PRNGKey, x: chex.Array, n_atoms: int, lam, n_iter: int = 30,
                     n_code_iter: int = 50, ridge: float = 1e-4) -> chex.Array:
    """Learns a dictionary of `n_atoms` unit-norm atoms for the rows of `x`.

    Alternates `n_iter` times: FISTA codes for every row (`n_code_iter` iterations, warm-started
    from the previous codes), then the least-squares (MOD) dictionary update with a small ridge,
    then renormalisation of each atom to unit norm. Atoms start at randomly chosen data rows
    (with replacement, plus a little noise so that repeated rows differ), normalised.

    Args:
        key: PRNG key for the initial atoms.
        x: `[n, d]` training vectors (standardise them first).
        n_atoms: number of atoms `k` (static); `k > d` gives an overcomplete dictionary.
        lam: L1 weight of the codes.
        n_iter: alternations of coding and dictionary update (static).
        n_code_iter: FISTA iterations per coding step (static).
        ridge: ridge added to `C^T C` in the update (keeps it invertible when atoms are unused).

    Returns:
        `[n_atoms, d]` dictionary with unit-norm rows.

    >>> x = jax.random.normal(jax.random.key(0), (5, 3))
    >>> learn_dictionary(jax.random.key(1), x, 9, 0.1, n_iter=5).shape
    (9, 3)
    """
    # The key is checked outside the jit, so a legacy key shares the typed key's compile.
    return _learn_dictionary(check_key("key", key), x, n_atoms, lam, n_iter, n_code_iter, ridge)


@functools.partial(_runtime.jit, static_argnames=("n_atoms", "n_iter", "n_code_iter"))
def _learn_dictionary(key, x, n_atoms: int, lam, n_iter: int, n_code_iter: int, ridge):
    check_array("x", x, ndim=2, min_len=1, finite=False)
    n, d = x.shape
    k_init, k_noise = jax.random.split(key)
    rows = jax.random.choice(k_init, n, (n_atoms,), replace=n < n_atoms)
    d0 = x[rows] + 0.01 * jax.random.normal(k_noise, (n_atoms, d), x.dtype)
    d0 = _normalise_rows(d0, jax.random.normal(k_noise, (n_atoms, d), x.dtype) / jnp.sqrt(d))
    code_all = jax.vmap(sparse_codes, in_axes=(None, 0, None, None, 0))

    def body(carry, _):
        dictionary, codes = carry
        codes = code_all(dictionary, x, lam, n_code_iter, codes)           # [n, k]
        ctc = codes.T @ codes + ridge * jnp.eye(n_atoms, dtype=x.dtype)
        new = _linalg.solve(ctc, codes.T @ x)                              # [k, d]
        return (_normalise_rows(new, dictionary), codes), None

    codes0 = jnp.zeros((n, n_atoms), x.dtype)
    (dictionary, _), _ = jax.lax.scan(body, (d0, codes0), None, length=n_iter)
    return dictionary
