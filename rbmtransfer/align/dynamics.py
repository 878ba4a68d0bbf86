"""A one-step model of a task's dynamics, fitted on its own random triplets.

`ridge_dynamics(degree, ridge)` returns a `DynamicsModel` (optax style: a NamedTuple of pure
functions). Its state `RidgeDynamics` is a pytree: per action, a ridge regression of the
change `s' - s` on all monomials of the standardised state up to `degree`. It also keeps
what every score built on it needs: the spread of the real changes (the per-variable
normaliser, so that a score cannot be won by shrinking the changes) and the box the
training states lie in (outside it the polynomial extrapolates and is not trusted).

>>> import jax
>>> from rbmtransfer import tasks, transfer
>>> cp, cpp = tasks.make("cartpole")
>>> data = transfer.random_triplets(jax.random.key(0), cp, cpp, 500)
>>> model = ridge_dynamics()
>>> state = model.fit(data, cpp.action_values)
>>> model.predict(state, data[0, :4], jax.nn.one_hot(1, 3)).shape
(4,)
"""
from __future__ import annotations

import functools
import itertools
from typing import Any, Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _linalg, tasks

Array = jax.Array


class RidgeDynamics(NamedTuple):
    """A fitted per-action polynomial ridge model of `s' - s` (a pytree).

    Attributes:
        s_mean, s_scale: [d] standardiser of the states the features are built from.
        weights: [num_actions, n_features, d] ridge coefficients per action.
        delta_std: [d] standard deviation of the real changes `s' - s` in the data.
        residual_std: [d] in-sample root-mean-square residual per variable.
        low, high: [d] per-variable minimum and maximum of the training states.
        action_values: [num_actions] physical value of each action index.
    """
    s_mean: Array
    s_scale: Array
    weights: Array
    delta_std: Array
    residual_std: Array
    low: Array
    high: Array
    action_values: Array


class DynamicsModel(NamedTuple):
    """`fit(triplets [n, 2d+1], action_values [A]) -> state`;
    `predict(state, s [d], action_probs [A]) -> [d]` expected change `s' - s` (unbatched; a
    one-hot `action_probs` is a hard action). `spec`: a hashable description of what the
    two compute (None: unknown); models with one spec are interchangeable, so a fit
    compiled for one serves the other (`rbmtransfer.align.adapter`)."""
    fit: Callable
    predict: Callable
    spec: Any = None


def monomials(d: int, degree: int) -> np.ndarray:
    """Exponent rows [n_features, d] of every monomial of `d` variables up to `degree`.

    >>> monomials(2, 2).tolist()
    [[0, 0], [1, 0], [0, 1], [2, 0], [1, 1], [0, 2]]
    """
    rows = []
    for k in range(degree + 1):
        for combo in itertools.combinations_with_replacement(range(d), k):
            rows.append(np.bincount(np.asarray(combo, np.int64), minlength=d))
    return np.asarray(rows, np.int32).reshape(-1, d)


@functools.lru_cache(maxsize=None)
def _monomial_plan(d: int, degree: int) -> tuple:
    """Per degree k >= 2, (parents [n_k], variables [n_k]): each monomial of degree k in
    `monomials(d, degree)` order is monomial `parents[i]` (an index into that order) times
    variable `variables[i]` (itself with its last variable's power lowered by one)."""
    exps = monomials(d, degree)
    index = {tuple(e): f for f, e in enumerate(exps)}
    plan = []
    for k in range(2, degree + 1):
        parents, variables = [], []
        for e in exps[exps.sum(axis=1) == k]:
            v = int(np.flatnonzero(e)[-1])
            lower = e.copy()
            lower[v] -= 1
            parents.append(index[tuple(lower)])
            variables.append(v)
        plan.append((np.asarray(parents, np.int32), np.asarray(variables, np.int32)))
    return tuple(plan)


@functools.lru_cache(maxsize=None)
def _monomial_runs(d: int, degree: int) -> tuple:
    """`_monomial_plan` as runs: per degree k >= 2, ((parent, first variable), ...), each
    run the monomials `parent * z[v]` for v = first variable, ..., d - 1, in order."""
    plan = []
    for parents, variables in _monomial_plan(d, degree):
        runs, i = [], 0
        while i < len(parents):
            v0 = int(variables[i])
            assert np.all(parents[i:i + d - v0] == parents[i])
            assert np.array_equal(variables[i:i + d - v0], np.arange(v0, d))
            runs.append((int(parents[i]), v0))
            i += d - v0
        plan.append(tuple(runs))
    return tuple(plan)


def _features(z: Array, degree: int) -> Array:
    """[n_features] monomials of one standardised state `z` [d], in `monomials` order, built
    a degree at a time from the degree below (one multiply per feature: gathering every
    variable's power for every feature made the model's rollouts several times slower)."""
    feats = jnp.concatenate([jnp.ones((1,), z.dtype), z])
    for parents, variables in _monomial_plan(z.shape[0], degree):
        feats = jnp.concatenate([feats, feats[parents] * z[variables]])
    return feats


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def _rollout_features(z: Array, degree: int) -> Array:
    """`_features(z, degree)`, the same multiplies on the same operands (bit for bit the
    same where XLA keeps their order; fast math may reassociate the chained products by an
    ulp), moved by static slices instead of gathers: batched over a search's candidates
    and rows, the gathers were most of a model step's time. Its derivative is
    `_features`' own, so gradients through the model are unchanged too. The fit keeps
    `_features`: XLA lays out its Gram product by its producer, and the weights would move
    at rounding level. A wide state's many slices compile slower."""
    d = z.shape[0]
    feats = jnp.concatenate([jnp.ones((1,), z.dtype), z])
    for runs in _monomial_runs(d, degree):
        feats = jnp.concatenate([feats] + [feats[p] * z[v0:] for p, v0 in runs])
    return feats


@_rollout_features.defjvp
def _rollout_features_jvp(degree, primals, tangents):
    return jax.jvp(lambda z: _features(z, degree), primals, tangents)


class _ActionValues(NamedTuple):
    action_values: Array   # [A] what `tasks.from_triplets` snaps the action column to


def _fit(triplets: Array, action_values: Array, degree: int, ridge: float) -> RidgeDynamics:
    """Per-action ridge fit of `s' - s` on the monomials of the standardised `s`."""
    chex.assert_rank(triplets, 2)
    values = jnp.asarray(action_values, jnp.float32)
    num_actions = values.shape[0]
    s, a, s_next = tasks.from_triplets(triplets, _ActionValues(values))
    delta = s_next - s
    s_mean = jnp.mean(s, axis=0)
    s_std = jnp.std(s, axis=0)
    s_scale = jnp.where(s_std > 1e-8, s_std, 1.0)
    phi = jax.vmap(lambda x: _features((x - s_mean) / s_scale, degree))(s)
    onehot = jax.nn.one_hot(a, num_actions, dtype=phi.dtype)          # [n, A]
    count = jnp.sum(onehot, axis=0)                                    # [A]
    gram = jnp.einsum("na,nf,ng->afg", onehot, phi, phi)
    rhs = jnp.einsum("na,nf,nd->afd", onehot, phi, delta)
    eye = jnp.eye(phi.shape[1], dtype=phi.dtype)[None]
    lam = ridge * jnp.maximum(count, 1.0)[:, None, None]
    # One small system per action (LAPACK one matrix per call, see rbmtransfer._linalg).
    weights = jax.lax.map(lambda ab: _linalg.solve(*ab), (gram + lam * eye, rhs))
    pred = jnp.einsum("nf,afd,na->nd", phi, weights, onehot)
    return RidgeDynamics(
        s_mean=s_mean, s_scale=s_scale, weights=weights,
        delta_std=jnp.maximum(jnp.std(delta, axis=0), 1e-8),
        residual_std=jnp.sqrt(jnp.mean((pred - delta) ** 2, axis=0)),
        low=jnp.min(s, axis=0), high=jnp.max(s, axis=0), action_values=values)


def ridge_dynamics(degree: int = 3, ridge: float = 1e-3) -> DynamicsModel:
    """Per-action ridge regression of `s' - s` on monomials of the standardised `s`.

    Args:
        degree: highest total degree of the monomials (3: cubic, enough for one Euler step
          of Cart-Pole's trigonometric dynamics near the data).
        ridge: penalty on the coefficients, relative to the per-action sample count.

    Returns:
        `DynamicsModel` with `spec` `("ridge_dynamics", degree, ridge)`.
    """
    if isinstance(degree, bool) or not isinstance(degree, int) or degree < 1:
        raise ValueError(f"degree must be a positive integer, got {degree!r}")
    if not (isinstance(ridge, (int, float)) and ridge > 0):
        raise ValueError(f"ridge must be a positive number, got {ridge!r}")

    def fit(triplets: Array, action_values: Array) -> RidgeDynamics:
        return _fit(triplets, action_values, degree, ridge)

    def predict(state: RidgeDynamics, s: Array, action_probs: Array) -> Array:
        d = state.s_mean.shape[0]
        chex.assert_shape(s, (d,))
        chex.assert_shape(action_probs, (state.weights.shape[0],))
        phi = _rollout_features((s - state.s_mean) / state.s_scale, degree)
        # Every action's prediction, then their mix: under vmap the first is one matrix
        # product, where mixing the weights first builds [n, F, d] per batch.
        return action_probs @ jnp.einsum("f,afd->ad", phi, state.weights)

    return DynamicsModel(fit=fit, predict=predict,
                         spec=("ridge_dynamics", degree, float(ridge)))
