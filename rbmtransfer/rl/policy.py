"""Linear greedy policies as `(apply_fn, params)`: one weight layout for LSPI and SARSA.

Weights are `[num_actions * k]`, one block of `k` per action (`w[a * k:(a + 1) * k]`), the
layout of `state_action_features`, so `Q(s, a) = w . phi(s, a)`. Both learners return it.

A policy is a pure function `policy(policy_params, s [d]) -> [] int32` and its parameters, a
pytree, passed separately: the function is static (it keys the compile caches), the
parameters are traced, so the samplers and `evaluate` compile once for every set of weights
(20 seeds' weights, or a weight vector that changes every iteration). `greedy_policy(basis,
num_actions)` is such a function; it compares equal to another built from the same basis
object and count, so rebuilding it does not recompile.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer._checks import check_array, check_positive
from rbmtransfer.rl.basis import Basis

Array = jax.Array


def q_values(weights: Array, basis: Basis, num_actions: int, s: Array) -> Array:
    """[num_actions] Q(s, .) of block-per-action weights [num_actions * k] for one state [d]."""
    check_array("weights", weights, shape=(num_actions * basis.num_features,), finite=False)
    return weights.reshape(num_actions, basis.num_features) @ basis.features(s).astype(
        weights.dtype)


def greedy_action(weights: Array, basis: Basis, num_actions: int, s: Array) -> Array:
    """The greedy action `argmax_a Q(s, a)` ([] int32; ties go to the lowest index).

    >>> from rbmtransfer.rl.basis import rbf_basis
    >>> b = rbf_basis(jnp.zeros((1, 1)), 1.0, constant=False)
    >>> int(greedy_action(jnp.array([0.0, 1.0]), b, 2, jnp.zeros(1)))
    1
    """
    return jnp.argmax(q_values(weights, basis, num_actions, s)).astype(jnp.int32)


class GreedyPolicy(NamedTuple):
    """`policy(weights [num_actions * k], s [d]) -> [] int32`, the greedy action of `weights`.

    Hashable and equal by value (the same basis object and action count), so it can be a
    static argument of `jax.jit`.
    """
    basis: Basis
    num_actions: int

    def __call__(self, weights: Array, s: Array) -> Array:
        return greedy_action(weights, self.basis, self.num_actions, s)


def greedy_policy(basis: Basis, num_actions: int) -> GreedyPolicy:
    """The greedy-policy function of linear weights on `basis` (pass the weights beside it).

    >>> from rbmtransfer.rl.basis import rbf_basis
    >>> pi = greedy_policy(rbf_basis(jnp.zeros((1, 1)), 1.0, False), 2)
    >>> int(pi(jnp.array([0.0, 1.0]), jnp.zeros(1)))
    1
    """
    if not isinstance(basis, Basis):
        raise ValueError(f"basis must be a Basis (e.g. rbf_basis(...)), got {type(basis).__name__}")
    check_positive("num_actions", num_actions, integer=True)
    return GreedyPolicy(basis, int(num_actions))
