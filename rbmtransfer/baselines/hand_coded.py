"""A hand-coded Inverted Pendulum -> Cart-Pole inter-task mapping: the expert reference.

Taylor, Stone & Liu (JMLR 2007) style: each target variable is copied from the source variable
an expert says it corresponds to, and target variables without a counterpart are set to a
constant.

- pole angle and angular velocity <- pendulum angle and angular velocity, before and after the
  step (both tasks use theta = 0 upright, and in both gravity pushes a positive theta further
  positive, so no sign change is needed);
- cart position and velocity <- 0 before and after the step (the cart "at rest");
- force <- `action_sign * force * sign(torque)`. The mapping matches the *effect* of the
  action, not its number: a positive pendulum torque raises theta_dot
  (`theta_ddot = 3 g / (2 l) sin theta + 3 u / (m l^2)`), whereas a positive Cart-Pole force
  lowers the pole's theta_ddot (`theta_ddot ~ (g sin theta - cos theta F / M) / ...`, gymnasium
  CartPole-v1). So "torque sign -> force sign" means the force whose sign gives the same
  angular acceleration, i.e. `action_sign = -1` by default. Pass `action_sign=+1` for the
  literal sign copy.

There is no meaningful hand mapping from Mountain Car to Cart-Pole (the car must pump energy
into an oscillation, the pole must remove it; position/velocity of a car in a valley do not
correspond to an angle of an unstable pole), so the MC->CP experiment reports this control as
not applicable.

Triplet layouts (physical units, from `rbmtransfer.tasks.to_triplets`):
source `[theta, theta_dot, torque, theta', theta_dot']` (5), target
`[x, x_dot, theta, theta_dot, force, x', x_dot', theta', theta_dot']` (9).
"""
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer.mapping import Mapping

Array = jax.Array


class HandCodedState(NamedTuple):
    """The (fixed) constants of the hand-coded mapping; `fit` learns nothing.

    Attributes:
        action_sign: [] float, +1 copies the torque's sign, -1 (default) flips it.
        force: [] float, magnitude of the Cart-Pole force chosen for a non-zero torque.
    """
    action_sign: Array
    force: Array


def map_pendulum_triplet(state: HandCodedState, vs: Array) -> Array:
    """Maps one pendulum triplet [5] to one Cart-Pole triplet [9] (physical units).

    Args:
        state: the mapping's constants.
        vs: [5] `[theta, theta_dot, torque, theta', theta_dot']`.

    Returns:
        [9] `[0, 0, theta, theta_dot, force, 0, 0, theta', theta_dot']`.

    >>> st = HandCodedState(jnp.float32(-1.), jnp.float32(10.))
    >>> [round(v, 4) for v in map_pendulum_triplet(st, jnp.array([.1, .2, 10., .11, .3])).tolist()]
    [0.0, 0.0, 0.1, 0.2, -10.0, 0.0, 0.0, 0.11, 0.3]
    """
    chex.assert_shape(vs, (5,))
    zero = jnp.zeros((), vs.dtype)
    f = state.action_sign * state.force * jnp.sign(vs[2])
    return jnp.stack([zero, zero, vs[0], vs[1], f.astype(vs.dtype), zero, zero, vs[3], vs[4]])


def hand_coded_mapping(action_sign: float = -1.0, force: float = 10.0) -> Mapping:
    """The hand-coded IP -> CP mapping as a `Mapping` (fit ignores its data).

    Args:
        action_sign: -1 (default) maps a torque to the force with the same effect on the pole
          (see the module docstring); +1 copies the numeric sign.
        force: force magnitude in newtons (the paper's Cart-Pole uses 10).

    Returns:
        Mapping named "hand_coded" with `fit(key, source, target) -> HandCodedState` and
        `apply(key, state, source [p, 5]) -> [p, 9]`.

    >>> m = hand_coded_mapping()
    >>> st = m.fit(jax.random.key(0), jnp.zeros((3, 5)), jnp.zeros((2, 9)))
    >>> m.apply(jax.random.key(1), st, jnp.array([[0., 0., -10., 0., 0.]]))[0, 4].item()
    10.0
    """
    if action_sign not in (-1.0, 1.0):
        raise ValueError(f"action_sign must be -1 or +1, got {action_sign!r}")
    if not force > 0:
        raise ValueError(f"force must be positive, got {force!r}")

    def fit(key, source, target):
        del key
        chex.assert_rank([source, target], 2)
        chex.assert_axis_dimension(source, 1, 5)
        chex.assert_axis_dimension(target, 1, 9)
        return HandCodedState(jnp.float32(action_sign), jnp.float32(force))

    def apply(key, state, source):
        del key
        chex.assert_rank(source, 2)
        chex.assert_axis_dimension(source, 1, 5)
        return jax.vmap(map_pendulum_triplet, in_axes=(None, 0))(state, source)

    return Mapping(name="hand_coded", fit=fit, apply=apply)
