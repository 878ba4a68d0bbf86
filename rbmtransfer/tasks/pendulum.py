"""Inverted Pendulum (the paper's IP source task), gymnasium `Pendulum-v1` equations in JAX.

State and observation `s = (theta, theta_dot)`, theta = 0 upright (the physical state the
paper uses, not gymnasium's (cos, sin, theta_dot) observation). One step, with torque `u`
clipped to `max_torque`:
`theta_dot' = clip(theta_dot + (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt, +-max_speed)`,
then `theta' = theta + theta_dot' dt` (dt 0.05, m = l = 1). No terminal states.

The paper gives only the torques {-10, +10} N m and the reward; the equations above are our
choice: gymnasium's, so the physics can be checked against `Pendulum-v1` for torques inside
its own bound. With u = 10 the torque term (3/(m l^2) u = 30 rad/s^2) beats
the largest gravity term (3 g / (2 l) = 14.7 rad/s^2), so the pendulum is controllable from
any angle.

Presets:
- "paper": torques {-10, +10}, g 9.8, speed bound 8 rad/s, theta wrapped into [-pi, pi)
  after each step (so triplets stay in a bounded box); reward +1 when |theta_t| < pi/12 else
  -1; reset uniform in theta in [-pi/12, pi/12], theta_dot in [-0.1, 0.1] (the source task
  is balancing from near upright; random actions still make it fall and spin, so random
  samples cover the whole circle); horizon 1000 steps (50 s).
- "gymnasium": `Pendulum-v1` exactly (g 10, torque bound 2, no wrapping, reward
  -(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2) of the state *before* the
  step, reset uniform in [-pi, pi] x [-1, 1], horizon 200) with the discrete torques
  {-2, -1, 0, 1, 2}.

The discount is a learner's setting (`SarsaConfig.gamma`, 0.95 for the paper's source).
"""
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer.tasks._base import action_value, angle_normalize, make_task

Array = jax.Array


class PendulumParams(NamedTuple):
    """Pendulum constants (SI units). Leaves may be Python scalars or arrays (vmappable)."""
    action_values: Array        # [num_actions] float32 torques (N m)
    max_steps: int = 1000
    reset_low: Array = None     # [2]
    reset_high: Array = None    # [2]
    g: float = 9.8
    m: float = 1.0
    l: float = 1.0
    dt: float = 0.05
    max_speed: float = 8.0
    max_torque: float = 10.0
    wrap_angle: bool = True     # wrap theta into [-pi, pi) after each step
    balance_reward: bool = True  # True: +1/-1 at |theta_t| < balance_angle; False: gymnasium
    balance_angle: float = math.pi / 12


def dynamics(key: Array, s_tm1: Array, a_tm1: Array, params: PendulumParams) -> Array:
    """One step of the pendulum physics (deterministic; `key` unused).

    Args:
        key: PRNG key (unused).
        s_tm1: [2] state (theta, theta_dot).
        a_tm1: [] int action index into `params.action_values`.
        params: `PendulumParams`.

    Returns:
        s_t: [2] float32 next state.
    """
    del key
    chex.assert_shape(s_tm1, (2,))
    u = jnp.clip(action_value(params, a_tm1), -params.max_torque, params.max_torque)
    th, thdot = s_tm1[0], s_tm1[1]
    newthdot = thdot + (3 * params.g / (2 * params.l) * jnp.sin(th)
                        + 3.0 / (params.m * params.l ** 2) * u) * params.dt
    newthdot = jnp.clip(newthdot, -params.max_speed, params.max_speed)
    newth = th + newthdot * params.dt
    newth = jnp.where(params.wrap_angle, angle_normalize(newth), newth)
    return jnp.stack([newth, newthdot]).astype(jnp.float32)


def terminated(s_t: Array, params: PendulumParams) -> Array:
    """Never: the pendulum has no terminal states (episodes end at the horizon).

    Args:
        s_t: [2] state.
        params: `PendulumParams` (unused).

    Returns:
        [] bool, always False.
    """
    del params
    chex.assert_shape(s_t, (2,))
    return jnp.zeros((), bool)


def reward(s_tm1: Array, a_tm1: Array, s_t: Array, params: PendulumParams) -> Array:
    """Paper: +1 when |theta_t| < pi/12 else -1; gymnasium: minus its cost of `s_tm1`, `u`.

    Args:
        s_tm1: [2] state before the action.
        a_tm1: [] int action index.
        s_t: [2] state reached.
        params: `PendulumParams`.

    Returns:
        r_t: [] float32.
    """
    chex.assert_shape([s_tm1, s_t], (2,))
    u = jnp.clip(action_value(params, a_tm1), -params.max_torque, params.max_torque)
    balanced = jnp.abs(angle_normalize(s_t[0])) < params.balance_angle
    paper = jnp.where(balanced, 1.0, -1.0)
    cost = angle_normalize(s_tm1[0]) ** 2 + 0.1 * s_tm1[1] ** 2 + 0.001 * u ** 2
    return jnp.where(params.balance_reward, paper, -cost).astype(jnp.float32)


def params(preset: str = "paper") -> PendulumParams:
    """The preset's constants ("paper" or "gymnasium"; see the module docstring).

    >>> params("paper").action_values
    Array([-10.,  10.], dtype=float32)
    """
    if preset == "paper":
        box = jnp.array([math.pi / 12, 0.1], jnp.float32)
        return PendulumParams(action_values=jnp.array([-10.0, 10.0], jnp.float32),
                              max_steps=1000, reset_low=-box, reset_high=box,
                              g=9.8, max_torque=10.0, wrap_angle=True, balance_reward=True)
    if preset == "gymnasium":
        box = jnp.array([math.pi, 1.0], jnp.float32)
        return PendulumParams(action_values=jnp.array([-2.0, -1.0, 0.0, 1.0, 2.0], jnp.float32),
                              max_steps=200, reset_low=-box, reset_high=box,
                              g=10.0, max_torque=2.0, wrap_angle=False, balance_reward=False)
    raise ValueError(f"unknown preset {preset!r}; expected one of 'paper', 'gymnasium'")


TASK = make_task("pendulum", 2, dynamics, reward, terminated)
