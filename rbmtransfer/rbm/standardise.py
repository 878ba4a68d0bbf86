"""Per-dimension standardisation of triplets, fitted on the training data and kept with the model.

The RBMs' Gaussian visible units have sigma = 1 by default, which is only sensible on data of
unit scale, so every visible dimension is shifted by its training mean and divided by its
training standard deviation; the mapping's output is mapped back with `inverse`. A dimension
that is constant in the training data (std below `1e-8`) gets scale 1, so it maps to 0 and back
without dividing by zero.
"""
from typing import NamedTuple

import chex
import jax.numpy as jnp


class Standardiser(NamedTuple):
    """Affine per-dimension scaler (a pytree)."""
    mean: chex.Array   # [d]
    scale: chex.Array  # [d], > 0


def fit(x, min_std: float = 1e-8) -> Standardiser:
    """Fits a `Standardiser` to the rows of `x` [n, d].

    A dimension whose standard deviation is at most `min_std` (constant in the data) gets
    scale 1 instead of dividing by (nearly) zero.

    >>> s = fit(jnp.array([[0.0, 5.0], [2.0, 5.0]]))
    >>> s.mean.tolist(), s.scale.tolist()
    ([1.0, 5.0], [1.0, 1.0])
    """
    chex.assert_rank(x, 2)
    std = jnp.std(x, axis=0)
    return Standardiser(jnp.mean(x, axis=0), jnp.where(std > min_std, std, 1.0))


def identity(d: int) -> Standardiser:
    """The scaler that changes nothing, for data already standardised."""
    return Standardiser(jnp.zeros(d), jnp.ones(d))


def _lift(v, x):
    # Explicit rank match: the project runs with jax_numpy_rank_promotion="raise".
    return v.reshape((1,) * (x.ndim - 1) + v.shape)


def transform(scaler: Standardiser, x):
    """Standardises `x` [..., d]."""
    return (x - _lift(scaler.mean, x)) / _lift(scaler.scale, x)


def inverse(scaler: Standardiser, z):
    """Maps standardised `z` [..., d] back to the original units.

    >>> s = fit(jnp.array([[0.0], [2.0]]))
    >>> inverse(s, transform(s, jnp.array([[3.0]]))).tolist()
    [[3.0]]
    """
    return z * _lift(scaler.scale, z) + _lift(scaler.mean, z)
