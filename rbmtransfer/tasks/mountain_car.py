"""Mountain Car (the paper's MC source task), gymnasium `MountainCar-v0` physics in JAX.

State and observation `s = (position, velocity)`. One step with action value `a` (a multiple
of the engine force): `velocity' = clip(velocity + a force - cos(3 position) gravity,
+-0.07)`, `position' = clip(position + velocity', [-1.2, 0.6])`, and the left wall is
inelastic (velocity' = 0 when position' hits -1.2 moving left). Terminated (the goal) when
position' >= 0.5 and velocity' >= goal_velocity (0). Reset: position uniform in
[-0.6, -0.4], velocity 0.

Presets:
- "paper": actions {-1, +1} (gymnasium's actions 0 and 2), reward -1 per step and +1 on the
  step that reaches the goal (which ends the episode), horizon 1000 steps.
- "gymnasium": actions {-1, 0, +1}, reward -1 on every step (the goal step too), horizon
  200.

The discount is a learner's setting (`SarsaConfig.gamma`, 0.99 for the paper's source).
"""
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from rbmtransfer.tasks._base import action_value, make_task

Array = jax.Array


class MountainCarParams(NamedTuple):
    """Mountain Car constants. Leaves may be Python scalars or arrays (vmappable)."""
    action_values: Array        # [num_actions] float32 engine multipliers
    max_steps: int = 1000
    reset_low: Array = None     # [2]
    reset_high: Array = None    # [2]
    force: float = 0.001
    gravity: float = 0.0025
    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.5
    goal_velocity: float = 0.0
    goal_reward: float = 1.0    # reward on the goal step (paper +1, gymnasium -1)
    step_reward: float = -1.0   # reward on every other step


def axis_step(position: Array, velocity: Array, push: Array, params,
              inelastic_max_wall=None) -> tuple[Array, Array]:
    """One step of the mountain-car physics along one axis (Mountain Car 3D runs two).

    Args:
        position: [] position on the axis.
        velocity: [] velocity on the axis.
        push: [] engine multiplier (-1, 0 or +1 for the built-in tasks).
        params: any params with `force`, `gravity`, `max_speed`, `min_position` and
          `max_position`.
        inelastic_max_wall: None (gymnasium's physics: only the left wall stops the car) or
          a [] bool: also zero a positive velocity at `max_position` where True (RL-Library's
          Mountain Car 3D).

    Returns:
        `(position', velocity')`, [] each.
    """
    velocity = velocity + push * params.force + jnp.cos(3 * position) * (-params.gravity)
    velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
    position = jnp.clip(position + velocity, params.min_position, params.max_position)
    velocity = jnp.where((position <= params.min_position) & (velocity < 0), 0.0, velocity)
    if inelastic_max_wall is not None:
        at_wall = (position >= params.max_position) & (velocity > 0)
        velocity = jnp.where(jnp.logical_and(inelastic_max_wall, at_wall), 0.0, velocity)
    return position, velocity


def dynamics(key: Array, s_tm1: Array, a_tm1: Array, params: MountainCarParams) -> Array:
    """One step of the mountain-car physics (deterministic; `key` unused).

    Args:
        key: PRNG key (unused).
        s_tm1: [2] state (position, velocity).
        a_tm1: [] int action index into `params.action_values`.
        params: `MountainCarParams`.

    Returns:
        s_t: [2] float32 next state.
    """
    del key
    chex.assert_shape(s_tm1, (2,))
    a = action_value(params, a_tm1)
    position, velocity = axis_step(s_tm1[0], s_tm1[1], a, params)
    return jnp.stack([position, velocity]).astype(jnp.float32)


def terminated(s_t: Array, params: MountainCarParams) -> Array:
    """The goal: position >= 0.5 and velocity >= goal_velocity.

    Args:
        s_t: [2] state.
        params: `MountainCarParams`.

    Returns:
        [] bool.
    """
    chex.assert_shape(s_t, (2,))
    return jnp.logical_and(s_t[0] >= params.goal_position, s_t[1] >= params.goal_velocity)


def reward(s_tm1: Array, a_tm1: Array, s_t: Array, params: MountainCarParams) -> Array:
    """`goal_reward` on the step reaching the goal, `step_reward` (-1) otherwise.

    Args:
        s_tm1: [2] state before the action (unused).
        a_tm1: [] int action index (unused).
        s_t: [2] state reached.
        params: `MountainCarParams`.

    Returns:
        r_t: [] float32.
    """
    del s_tm1, a_tm1
    return jnp.where(terminated(s_t, params), params.goal_reward,
                     params.step_reward).astype(jnp.float32)


def params(preset: str = "paper") -> MountainCarParams:
    """The preset's constants ("paper" or "gymnasium"; see the module docstring).

    >>> params("paper").action_values
    Array([-1.,  1.], dtype=float32)
    """
    low = jnp.array([-0.6, 0.0], jnp.float32)
    high = jnp.array([-0.4, 0.0], jnp.float32)
    if preset == "paper":
        return MountainCarParams(action_values=jnp.array([-1.0, 1.0], jnp.float32),
                                 max_steps=1000, reset_low=low, reset_high=high,
                                 goal_reward=1.0)
    if preset == "gymnasium":
        return MountainCarParams(action_values=jnp.array([-1.0, 0.0, 1.0], jnp.float32),
                                 max_steps=200, reset_low=low, reset_high=high,
                                 goal_reward=-1.0)
    raise ValueError(f"unknown preset {preset!r}; expected one of 'paper', 'gymnasium'")


def state_box(p: MountainCarParams) -> tuple[Array, Array]:
    """The whole state space, `(low [2], high [2])`: positions [min, max], velocities
    +-max_speed (random samples that cover it: `validate_goal.uniform_transitions`)."""
    return (jnp.array([p.min_position, -p.max_speed], jnp.float32),
            jnp.array([p.max_position, p.max_speed], jnp.float32))


TASK = make_task("mountain_car", 2, dynamics, reward, terminated)
