"""gymnax's Acrobot-v1 as a task: `gymnax_acrobot()`, its own reward, its goal and its box.

`gymnax_acrobot()` wraps `gymnax.make("Acrobot-v1")` with `from_gymnax` (torques
`[-1, 0, +1]` as the action values; state `[joint_angle1, joint_angle2, velocity_1,
velocity_2]`, angles wrapped to [-pi, pi), velocities clipped to +-4 pi and +-9 pi; 500-step
episodes from angles and velocities uniform in [-0.1, 0.1]) and replaces the wrapper's
reward, which replays gymnax's step from `s_tm1`, by `reward(s_tm1, a, s_t, params)`: 0 when
`s_t` is at the goal (the free end above one link's length over the pivot,
`-cos(theta1) - cos(theta1 + theta2) > 1`), -1 otherwise. On a real transition that is
gymnax's reward; on a triplet whose `s_t` is not the step's own (a transferred one, in
`label`) it is the reward of that `s_t`. gymnax is optional: it is imported when
`gymnax_acrobot()` is called.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from rbmtransfer.tasks.gymnax_interop import GymnaxParams, from_gymnax

Array = jax.Array

__all__ = ["ACTION_VALUES", "MAX_VEL_1", "MAX_VEL_2", "at_goal", "gymnax_acrobot", "reward",
           "state_box"]

ACTION_VALUES = (-1.0, 0.0, 1.0)      # gymnax's available_torque, per action index
# gymnax's default velocity limits (EnvParams.max_vel_1, max_vel_2), also the basis' scale.
MAX_VEL_1 = 4 * math.pi
MAX_VEL_2 = 9 * math.pi


def at_goal(s: Array) -> Array:
    """[] bool: the free end of state `s` [4] is above the goal line (gymnax's termination)."""
    return -jnp.cos(s[0]) - jnp.cos(s[1] + s[0]) > 1.0


def reward(s_tm1: Array, a_tm1: Array, s_t: Array, params: GymnaxParams) -> Array:
    """[] float32: 0 on reaching the goal at `s_t`, -1 otherwise (gymnax's reward, read from
    `s_t` rather than replayed from `s_tm1`)."""
    del s_tm1, a_tm1, params
    return jnp.where(at_goal(s_t), 0.0, -1.0).astype(jnp.float32)


def gymnax_acrobot():
    """`(task, params)` of gymnax's Acrobot-v1 with torques `[-1, 0, 1]` and `reward`.

    Raises:
        ValueError: gymnax is not installed.
    """
    try:
        import gymnax
    except ImportError as err:
        raise ValueError("Acrobot needs gymnax: pip install 'rbmtransfer[gymnax]'") from err
    env, env_params = gymnax.make("Acrobot-v1")
    task, params = from_gymnax(env, env_params, action_values=ACTION_VALUES)
    return task._replace(reward=reward), params


def state_box(params: GymnaxParams) -> tuple[Array, Array]:
    """The whole state space, `(low [4], high [4])`: angles [-pi, pi], velocities within
    gymnax's limits `+-max_vel_1`, `+-max_vel_2`."""
    p = params.env_params
    high = jnp.stack([jnp.float32(math.pi), jnp.float32(math.pi),
                      jnp.asarray(p.max_vel_1, jnp.float32),
                      jnp.asarray(p.max_vel_2, jnp.float32)])
    return -high, high
