"""`rbmtransfer validate mc3d`: LSPI on Mountain Car 3D from uniformly random samples, steps to
the goal against the sample budget (`validate_goal`).

The learner is the one a transfer to Mountain Car 3D would feed: LSPI (gamma 0.99, ridge
1e-3, the Cholesky solver, at most 20 iterations) on `mountain_car_3d_basis()` (a constant
and a 5^4 Gaussian RBF grid per action), evaluated from the task's own starts (at rest at
the valley bottom) up to the 4000-step horizon.

The basis, gamma and ridge were chosen on development seeds `jax.random.key(101..103)` at
10,000 to 50,000 samples (measured there, 50,000 samples: the 5^4 grid reached the goal in
221-285 steps on all 3; a 4^4 grid on 2 of 3; a sum of two per-axis 8x8 grids over
(x, x_dot) and (y, y_dot) on none). The hand-written policy pumps the axis still short of
the goal along its velocity, x first. Results: `experiments/results/validate_mc3d.json`,
`docs/results/validation.md`.
"""
from __future__ import annotations

import jax.numpy as jnp

from rbmtransfer.jobs.validate_goal import GoalLearner, goal_job
from rbmtransfer.rl.basis import mountain_car_3d_basis
from rbmtransfer.rl.lspi import LSPIConfig
from rbmtransfer.tasks import make, mountain_car_3d

__all__ = ["MC3D", "MC3D_CONFIG", "mc3d_job", "pump_policy"]

MC3D_CONFIG = LSPIConfig(gamma=0.99, ridge=1e-3, max_iterations=20)


def pump_policy(_, s):
    """The hand-written reference: push the axis short of the goal along its velocity (x
    first; past the hill top each axis rolls against its wall and stays)."""
    x_short = s[0] < 0.5
    push_x = jnp.where(s[2] >= 0, 2, 1)           # east, west
    push_y = jnp.where(s[3] >= 0, 4, 3)           # north, south
    return jnp.where(x_short, push_x, push_y).astype(jnp.int32)


MC3D = GoalLearner(
    name="mc3d", title="Mountain Car 3D", make=lambda: make("mountain_car_3d"),
    basis=mountain_car_3d_basis, per_dim=5, basis_label="constant + {}^4 RBF",
    config=MC3D_CONFIG, state_box=mountain_car_3d.state_box, pump=pump_policy, cap=4000,
    development_seeds=(101, 102, 103))

mc3d_job = goal_job(MC3D)
