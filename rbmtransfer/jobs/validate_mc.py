"""`rbmtransfer validate mc`: LSPI on Mountain Car (gymnasium's `MountainCar-v0`: actions
push left, none, push right; -1 per step) from uniformly random samples, steps to the goal
against the sample budget (`validate_goal`).

The learner is the one a transfer to Mountain Car would feed (the matrix's target "mc"):
LSPI (gamma 0.99, ridge 1e-3, the Cholesky solver, at most 20 iterations) on
`mountain_car_basis()` (a constant and an 8^2 Gaussian RBF grid per action), evaluated from
the task's starts up to a cap of 1000 steps (the paper preset's horizon). The grid was
chosen on development seeds 101-103 (`run_goal(seed=s, seeds=1)`) at 1000 to 10,000
samples, gamma and ridge kept from Mountain Car 3D's learner: an 8^2 grid reached the goal
in 124-147 steps on all 3 at every budget, a 10^2 grid in 123-190, a 5^2 grid in 358-593.
The hand-written policy pushes along the velocity (120 steps there). Results:
`experiments/results/validate_mc.json`, `docs/results/validation.md`.
"""
from __future__ import annotations

import jax.numpy as jnp

from rbmtransfer.jobs.validate_goal import GoalLearner, goal_job
from rbmtransfer.rl.basis import mountain_car_basis
from rbmtransfer.rl.lspi import LSPIConfig
from rbmtransfer.tasks import make, mountain_car

__all__ = ["MC", "MC_CONFIG", "mc_job", "pump_policy"]

MC_CONFIG = LSPIConfig(gamma=0.99, ridge=1e-3, max_iterations=20)


def pump_policy(_, s):
    """The hand-written reference: push along the velocity (right when at rest)."""
    return jnp.where(s[1] >= 0, 2, 0).astype(jnp.int32)


MC = GoalLearner(
    name="mc", title="Mountain Car", make=lambda: make("mountain_car", "gymnasium"),
    basis=mountain_car_basis, per_dim=8, basis_label="constant + {}^2 RBF",
    config=MC_CONFIG, state_box=mountain_car.state_box, pump=pump_policy, cap=1000,
    development_seeds=(101, 102, 103), budgets=(250, 500, 1000, 2000, 5000))

mc_job = goal_job(MC)
