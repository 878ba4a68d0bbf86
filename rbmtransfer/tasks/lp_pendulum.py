"""The Lagoudakis & Parr LSPI inverted pendulum on a cart (JMLR 2003, section 9.2) in JAX.

State and observation `s = (theta, theta_dot)`, theta = 0 upright. With alpha = 1/(m + M):
`theta_acc = (g sin(theta) - alpha m l theta_dot^2 sin(2 theta)/2 - alpha cos(theta) u)
/ (4 l/3 - alpha m l cos(theta)^2)`, g 9.8, m 2.0, M 8.0, l 0.5. The force `u` is the
action's value ({-50, 0, +50} N) plus uniform noise in [-10, 10] N, held for dt = 0.1 s.

The paper does not say how the equation is integrated; we use one classical Runge-Kutta
(RK4) step of dt with `u` held constant (a close stand-in for the ODE solution that the
published MATLAB/odeint re-implementations compute). Failure (terminated, reward -1) when
|theta_t| > pi/2, otherwise reward 0. Reset ("random episodes started near (0, 0)"):
uniform in [-0.1, 0.1]^2 (our choice; random-action episodes from there last about 6 steps,
as L&P report). Horizon 3000 steps (L&P's balancing cap); L&P discount by 0.95 (a
learner's setting, `LSPIConfig.gamma`). Only the "paper" preset exists.
"""
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _prng
from rbmtransfer.tasks._base import action_value, make_task

Array = jax.Array


class LPPendulumParams(NamedTuple):
    """L&P pendulum constants (SI units). Leaves may be Python scalars or arrays."""
    action_values: Array        # [num_actions] float32 nominal forces (N)
    max_steps: int = 3000
    reset_low: Array = None     # [2]
    reset_high: Array = None    # [2]
    g: float = 9.8
    m: float = 2.0              # pendulum mass (kg)
    M: float = 8.0              # cart mass (kg)
    l: float = 0.5              # pendulum length (m)
    dt: float = 0.1
    noise: float = 10.0         # force noise is uniform in [-noise, noise] N
    fail_angle: float = math.pi / 2


def _theta_acc(theta, theta_dot, u, p: LPPendulumParams):
    alpha = 1.0 / (p.m + p.M)
    num = (p.g * jnp.sin(theta) - alpha * p.m * p.l * theta_dot ** 2 * jnp.sin(2 * theta) / 2
           - alpha * jnp.cos(theta) * u)
    return num / (4 * p.l / 3 - alpha * p.m * p.l * jnp.cos(theta) ** 2)


def dynamics(key: Array, s_tm1: Array, a_tm1: Array, params: LPPendulumParams) -> Array:
    """One RK4 step of dt with the noisy force held constant.

    Args:
        key: PRNG key for the force noise (typed, or a legacy uint32[2] one).
        s_tm1: [2] state (theta, theta_dot).
        a_tm1: [] int action index into `params.action_values`.
        params: `LPPendulumParams`.

    Returns:
        s_t: [2] float32 next state.
    """
    key = _checks.check_key("key", key)
    chex.assert_shape(s_tm1, (2,))
    u = action_value(params, a_tm1) + _prng.uniform(key, (), -1.0, 1.0) * params.noise

    def f(s):
        return jnp.stack([s[1], _theta_acc(s[0], s[1], u, params)])

    dt = params.dt
    k1 = f(s_tm1)
    k2 = f(s_tm1 + 0.5 * dt * k1)
    k3 = f(s_tm1 + 0.5 * dt * k2)
    k4 = f(s_tm1 + dt * k3)
    return (s_tm1 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)).astype(jnp.float32)


def terminated(s_t: Array, params: LPPendulumParams) -> Array:
    """Failure: |theta_t| > pi/2 (the pendulum is below the horizontal).

    Args:
        s_t: [2] state.
        params: `LPPendulumParams`.

    Returns:
        [] bool.
    """
    chex.assert_shape(s_t, (2,))
    return jnp.abs(s_t[0]) > params.fail_angle


def reward(s_tm1: Array, a_tm1: Array, s_t: Array, params: LPPendulumParams) -> Array:
    """-1 on failure, 0 otherwise.

    Args:
        s_tm1: [2] state before the action (unused).
        a_tm1: [] int action index (unused).
        s_t: [2] state reached.
        params: `LPPendulumParams`.

    Returns:
        r_t: [] float32.
    """
    del s_tm1, a_tm1
    return jnp.where(terminated(s_t, params), -1.0, 0.0).astype(jnp.float32)


def params(preset: str = "paper") -> LPPendulumParams:
    """The L&P constants (only the "paper" preset exists).

    >>> params().action_values
    Array([-50.,   0.,  50.], dtype=float32)
    """
    if preset == "paper":
        box = jnp.array([0.1, 0.1], jnp.float32)
        return LPPendulumParams(action_values=jnp.array([-50.0, 0.0, 50.0], jnp.float32),
                                max_steps=3000, reset_low=-box, reset_high=box)
    raise ValueError(f"unknown preset {preset!r}; expected one of 'paper'")


TASK = make_task("lp_pendulum", 2, dynamics, reward, terminated)
