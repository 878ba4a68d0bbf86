"""Cart-Pole (the paper's target task), gymnasium `CartPole-v1` physics in JAX.

State and observation `s = (x, x_dot, theta, theta_dot)`, theta = 0 upright. Explicit Euler
with tau = 0.02 s (positions advance with the old velocities), exactly as gymnasium's
default `kinematics_integrator="euler"`. Failure (terminated) when |x| > 2.4 or
|theta| > 12 degrees; reset uniform in [-0.05, 0.05]^4.

Presets:
- "paper": forces {-10, 0, +10} N, reward cos(theta_t) on every step (the failure step
  included: failing is costly because it ends the stream of ~+1 rewards), horizon 3000 steps
  (a 3000-step balancing cap, as the LSPI literature's pendulum); the paper's solvers
  discount by 0.95, `LSPIConfig`'s default `gamma`.
- "gymnasium": forces {-10, +10} N (gymnasium actions 0 and 1), reward +1 on every step
  including the failure step, horizon 500.

The discount is a learner's setting (`LSPIConfig.gamma`, `SarsaConfig.gamma`), not the task's.
"""
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer.tasks._base import action_value, make_task

Array = jax.Array


class CartPoleParams(NamedTuple):
    """Cart-Pole constants (SI units). Leaves may be Python scalars or arrays (vmappable)."""
    action_values: Array        # [num_actions] float32 forces on the cart (N)
    max_steps: int = 3000       # horizon (truncation)
    reset_low: Array = None     # [4] lower corner of the uniform reset box
    reset_high: Array = None    # [4] upper corner
    gravity: float = 9.8
    masscart: float = 1.0
    masspole: float = 0.1
    length: float = 0.5         # half the pole's length (the paper's l = 0.5)
    tau: float = 0.02           # seconds per step
    x_threshold: float = 2.4
    theta_threshold: float = 12 * 2 * math.pi / 360
    cos_reward: bool = True     # True: r = cos(theta_t) (paper); False: r = +1 (gymnasium)


def dynamics(key: Array, s_tm1: Array, a_tm1: Array, params: CartPoleParams) -> Array:
    """One Euler step of the cart-pole physics (deterministic; `key` unused).

    Args:
        key: PRNG key (unused; kept so every task has the same signature).
        s_tm1: [4] state (x, x_dot, theta, theta_dot).
        a_tm1: [] int action index into `params.action_values`.
        params: `CartPoleParams`.

    Returns:
        s_t: [4] float32 next state.
    """
    del key
    chex.assert_shape(s_tm1, (4,))
    force = action_value(params, a_tm1)
    x, x_dot, theta, theta_dot = s_tm1[0], s_tm1[1], s_tm1[2], s_tm1[3]
    total_mass = params.masspole + params.masscart
    polemass_length = params.masspole * params.length
    costheta, sintheta = jnp.cos(theta), jnp.sin(theta)
    temp = (force + polemass_length * theta_dot ** 2 * sintheta) / total_mass
    thetaacc = (params.gravity * sintheta - costheta * temp) / (
        params.length * (4.0 / 3.0 - params.masspole * costheta ** 2 / total_mass))
    xacc = temp - polemass_length * thetaacc * costheta / total_mass
    s_t = jnp.stack([x + params.tau * x_dot, x_dot + params.tau * xacc,
                     theta + params.tau * theta_dot, theta_dot + params.tau * thetaacc])
    return s_t.astype(jnp.float32)


def terminated(s_t: Array, params: CartPoleParams) -> Array:
    """Failure: the cart leaves |x| <= 2.4 or the pole leaves |theta| <= 12 degrees.

    Args:
        s_t: [4] state.
        params: `CartPoleParams`.

    Returns:
        [] bool.
    """
    chex.assert_shape(s_t, (4,))
    return jnp.logical_or(jnp.abs(s_t[0]) > params.x_threshold,
                          jnp.abs(s_t[2]) > params.theta_threshold)


def reward(s_tm1: Array, a_tm1: Array, s_t: Array, params: CartPoleParams) -> Array:
    """cos(theta_t) (paper) or +1 (gymnasium), on every step including the failure step.

    Args:
        s_tm1: [4] state before the action (unused).
        a_tm1: [] int action index (unused).
        s_t: [4] state reached.
        params: `CartPoleParams`.

    Returns:
        r_t: [] float32.
    """
    del s_tm1, a_tm1
    chex.assert_shape(s_t, (4,))
    return jnp.where(params.cos_reward, jnp.cos(s_t[2]), 1.0).astype(jnp.float32)


def params(preset: str = "paper") -> CartPoleParams:
    """The preset's constants ("paper" or "gymnasium"; see the module docstring).

    >>> params("gymnasium").action_values
    Array([-10.,  10.], dtype=float32)
    """
    box = jnp.full((4,), 0.05, jnp.float32)
    if preset == "paper":
        return CartPoleParams(action_values=jnp.array([-10.0, 0.0, 10.0], jnp.float32),
                              max_steps=3000, reset_low=-box, reset_high=box,
                              cos_reward=True)
    if preset == "gymnasium":
        return CartPoleParams(action_values=jnp.array([-10.0, 10.0], jnp.float32),
                              max_steps=500, reset_low=-box, reset_high=box,
                              cos_reward=False)
    raise ValueError(f"unknown preset {preset!r}; expected one of 'paper', 'gymnasium'")


TASK = make_task("cartpole", 4, dynamics, reward, terminated)
