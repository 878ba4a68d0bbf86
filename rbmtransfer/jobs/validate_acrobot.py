"""`rbmtransfer validate acrobot`: LSPI on gymnax's Acrobot-v1 from random samples, steps to
the goal against the sample budget (`validate_goal`); needs gymnax.

The learner is the one a transfer to Acrobot would feed: LSPI (gamma 0.99, ridge 3e-3, the
Cholesky solver, at most 20 iterations) on `acrobot_basis()` (a constant and a 5^4
Gaussian RBF grid per action over the angles on their circles and the velocities within
0.4 of gymnax's limits), from random-action transitions of 256 environments started where
gymnax starts them (`random_transitions`, auto-reset: the matrix's target samples), each
greedy policy run from gymnax's starts up to 500 steps (its horizon); a policy that never
reaches the goal scores 500. The same learner from samples uniform over the whole state box
(`ACROBOT_BOX`) is run beside it on the same seeds (`res["also"]["acrobot_box"]`).

Every choice was made on development seeds `jax.random.key(101)`, `key(102)`, `key(103)`
(the seed's key as `run_goal` uses each of its keys: data and evaluation keys split from
it; 30 starts, cap 500), never on the reported seeds `jax.random.split(jax.random.key(0),
seeds)`. Measured there ("k of 3": the seeds whose greedy policy reached the goal from all
30 starts within the cap):

- Samples uniform over the whole box: no basis tried reached the goal from every start on
  more than 1 of the 3 seeds at any budget. The chosen learner (`ACROBOT_BOX`): 0 of 3 at
  every budget (mean 215-500 steps at 2000, 469-500 at 5000-20,000, 394-500 at 50,000). A
  5^4 grid over the full velocity range (ridge 1e-3): 0 of 3 at 5000-50,000 samples; over
  0.5 of the range 1 of 3 at 20,000 and 50,000; 4x4x8x8 and 8x8x4x4 grids 0 of 3, a 6^4
  grid 1 of 3 at 50,000; ridges 1e-5 and 1e-2 and gamma 0.995: 0 of 3.
- Uniform over a box with the velocities cut to 0.4 of their limits (the chosen grid):
  3 of 3 at 50,000 samples (88-101 steps), 2 of 3 at 10,000 and 20,000, 0 of 3 below.
- Random-action transitions from the starts (`ACROBOT`, as committed): 78-101 steps, every
  start reaching the goal, on 3 of 3 at every budget of 2000, 5000, 10,000, 20,000 and
  50,000 (81-99 in the search, from another draw of the same kind of samples). Ridge 1e-2
  was level with 3e-3 at 5000 and 20,000; 1e-5 failed on every seed at 5000 and reached the
  goal from only some starts at 20,000. A grid over 0.5 of the velocity range did as well
  at 5000 and 20,000; one over the full range failed 3 of 3 at 5000. Mixes with 20-50%
  uniform-box samples solved 3 of 3 at 50,000 but left a seed short at some budget of
  2000-10,000; a 10% mix solved 3 of 3 at 10,000 and 50,000 (all it was run at).

The random transitions hold no goal sample (0 on every development run: a random policy
stays near the bottom), so what LSPI learns from them is not where the goal is. Our reading:
with every reward -1 the ridge pulls Q towards 0 where samples are few, so the greedy policy
heads for states the random policy never reached, which here means more energy; a ridge of
1e-5 loses it (above). A target that random samples solve this way leaves little for
transferred samples to add.

The hand-written policy (`pump_policy`: torque against the first joint's velocity) took
82.6 steps (at most 164) from the development seeds' 90 starts; torque along the second
joint's velocity took 88.8, along the sum of both 123 (a start short of the goal), along
the first joint's velocity it never reached the goal. It is Acrobot's source policy.
Results: `experiments/results/validate_acrobot.json`, `docs/results/validation.md`.
"""
from __future__ import annotations

import jax.numpy as jnp

from rbmtransfer.jobs.validate_goal import GoalLearner, goal_job
from rbmtransfer.rl.basis import acrobot_basis
from rbmtransfer.rl.lspi import LSPIConfig
from rbmtransfer.tasks import acrobot, random_transitions

__all__ = ["ACROBOT", "ACROBOT_BOX", "ACROBOT_CONFIG", "NUM_ENVS", "acrobot_job",
           "pump_policy", "start_transitions"]

ACROBOT_CONFIG = LSPIConfig(gamma=0.99, ridge=3e-3, max_iterations=20)
NUM_ENVS = 256   # environments of the random transitions (the matrix's default for a target)


def pump_policy(_, s):
    """The hand-written reference: torque against the first joint's velocity (-1 while it
    is >= 0, +1 otherwise), which pumps energy into the swing."""
    return jnp.where(s[2] >= 0, 0, 2).astype(jnp.int32)


def start_transitions(key, task, params, n: int, box):
    """`n` random-action transitions of `NUM_ENVS` environments from the task's starts
    (`random_transitions`, reset on the goal and at the horizon); `box` is not used."""
    del box
    return random_transitions(key, task, params, n, NUM_ENVS)


_COMMON = dict(make=acrobot.gymnax_acrobot, basis=acrobot_basis, per_dim=5,
               basis_label="constant + {}^4 RBF (angles on their circles, velocities "
                           "within 0.4 of their limits)",
               config=ACROBOT_CONFIG, state_box=acrobot.state_box, pump=pump_policy, cap=500,
               development_seeds=(101, 102, 103))

ACROBOT = GoalLearner(name="acrobot", title="Acrobot (gymnax)", sample=start_transitions,
                      samples=f"of random actions from the starts ({NUM_ENVS} environments)",
                      **_COMMON)
ACROBOT_BOX = GoalLearner(name="acrobot_box", title="Acrobot (gymnax)", **_COMMON)

acrobot_job = goal_job(ACROBOT, also=(ACROBOT_BOX,))
