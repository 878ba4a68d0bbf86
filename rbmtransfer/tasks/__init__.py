"""The control tasks as pure JAX functions, their registry and the triplet encoding.

`make(name, preset)` returns `(task, params)`: `task` is a `Task` of pure functions (reset,
step, reward, terminated, dynamics), `params` the task's NamedTuple of constants. Every
task's params has `action_values` (the physical value of each action index) and `max_steps`
(the horizon); the built-in tasks' also have `reset_low`/`reset_high` (their start box).

Tasks are an open protocol: anything with the `Task` fields is a task (`check_task` looks at
the fields, not the type). `make_task` builds one from the user's own dynamics, reward and
termination; `from_gymnax` adapts a gymnax environment (`acrobot.gymnax_acrobot()`:
gymnax's Acrobot-v1, its reward read from `s_t`); `collect_transitions` and
`gymnasium_params` bring transitions of any gymnasium environment (see `gym_interop`).

>>> import jax
>>> task, params = make("cartpole")
>>> state, obs = task.reset(jax.random.key(0), params)
>>> state, obs, r, term, trunc = task.step(jax.random.key(1), state, 2, params)
>>> obs.shape, bool(term)
((4,), False)
"""
from rbmtransfer._types import Task, TaskState, Transitions
from rbmtransfer.tasks import (
    acrobot,
    cartpole,
    lp_pendulum,
    mountain_car,
    mountain_car_3d,
    pendulum,
)
from rbmtransfer.tasks._base import angle_normalize, make_task, uniform_reset
from rbmtransfer.tasks.gym_interop import (
    GymnasiumParams,
    JaxTaskEnv,
    collect_transitions,
    gymnasium_params,
    to_gymnasium,
)
from rbmtransfer.tasks.gymnax_interop import GymnaxParams, from_gymnax
from rbmtransfer.tasks.pair import TaskPair, check_pair, pair_of
from rbmtransfer.tasks.registry import NAMES, PRESETS, make
from rbmtransfer.tasks.sampling import EpisodeStats, random_episodes, random_transitions, rollout
from rbmtransfer.tasks.triplets import from_triplets, label, to_triplets

__all__ = [
    "NAMES", "PRESETS", "EpisodeStats", "GymnasiumParams", "GymnaxParams", "JaxTaskEnv", "Task",
    "TaskPair", "TaskState", "Transitions", "acrobot", "angle_normalize", "cartpole", "check_pair",
    "collect_transitions", "from_gymnax", "from_triplets", "gymnasium_params", "label",
    "lp_pendulum", "make", "make_task", "mountain_car", "mountain_car_3d", "pair_of", "pendulum",
    "random_episodes", "random_transitions", "rollout", "to_gymnasium", "to_triplets",
    "uniform_reset",
]
