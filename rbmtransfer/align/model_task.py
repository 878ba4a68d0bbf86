"""The fitted target model as a task: random episodes in the model, for a mapping's fallback.

Random target samples drawn as the paper draws them (`tasks.random_transitions`: the first
steps of episodes started near the reset state) may hold few failures or none. `model_task`
lets the samplers run long random episodes inside the target model instead: each starts at
a real target state (a random row of the data), steps with the model's predicted change and
ends on the target's own `terminated` (or its horizon), so the samples reach the failures
the real ones never saw. Nothing from the source enters them
(`rbmtransfer.align.fallback`).
"""
from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _prng, tasks
from rbmtransfer._checks import is_hashable
from rbmtransfer._types import Task, TaskState
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics
from rbmtransfer.align.statemap import rollout_change
from rbmtransfer.tasks._base import make_task

Array = jax.Array


class ModelTaskParams(NamedTuple):
    """The params of `model_task(...)` (a pytree).

    Attributes:
        action_values: [A] the target's action values.
        max_steps: the target's horizon.
        target_params: the target task's params (its `reward` and `terminated` read them).
        model: the fitted `RidgeDynamics`.
        starts: [n, dt] real target states episodes start from.
    """
    action_values: Array
    max_steps: Any
    target_params: Any
    model: RidgeDynamics
    starts: Array


def model_params(target_params, mstate: RidgeDynamics, target_data: Array) -> ModelTaskParams:
    """`ModelTaskParams` from a fitted model and the target triplets [n, 2dt+1] it was fitted
    on (episodes start at their states `s`)."""
    dt = (target_data.shape[1] - 1) // 2
    return ModelTaskParams(jnp.asarray(target_params.action_values, jnp.float32),
                           target_params.max_steps, target_params, mstate,
                           target_data[:, :dt])


def model_task(target: Task, model: DynamicsModel) -> Task:
    """The target `model` as a `Task` with the target's reward and termination (params:
    `ModelTaskParams`). Its dynamics is one model step from the clipped state, as the
    search's rollouts take it (`statemap.rollout_changes`).

    The same `(target, model)` gives the same `Task` object (when both are hashable, as the
    library's are): the samplers compile per task, so every fallback built on one model
    shares their traced programs."""
    if not is_hashable((target, model)):
        return _model_task(target, model)
    return _shared_model_task(target, model)


def _model_task(target: Task, model: DynamicsModel) -> Task:
    def dynamics(key, s, a, p: ModelTaskParams):
        del key
        onehot = jax.nn.one_hot(a, p.action_values.shape[0], dtype=jnp.float32)
        return s + rollout_change(model, p.model, s, onehot, 1)

    def reward(s, a, s2, p: ModelTaskParams):
        return target.reward(s, a, s2, p.target_params)

    def terminated(s2, p: ModelTaskParams):
        return target.terminated(s2, p.target_params)

    def reset(key, p: ModelTaskParams):
        key = _checks.check_key("key", key)
        n = p.starts.shape[0]
        i = jnp.minimum(jnp.floor(_prng.uniform(key, (), 0.0, 1.0) * n).astype(jnp.int32),
                        n - 1)
        # One scalar pick per variable: the sampler batches resets feature-first, and a row
        # gather there compiles about 3x more slowly (LLVM's loop passes) than d column picks.
        s = jnp.stack([p.starts[:, j][i] for j in range(p.starts.shape[1])])
        return TaskState(s=s, t=jnp.zeros((), jnp.int32)), s

    return make_task(f"{target.name}_model", target.state_dim, dynamics, reward, terminated,
                     reset)


_shared_model_task = functools.lru_cache(maxsize=None)(_model_task)


def episode_triplets(key: Array, task: Task, target_params, mstate: RidgeDynamics,
                     target_data: Array, n: int) -> Array:
    """[n, 2dt+1] triplets of uniform-random-action episodes in `task` (a `model_task`),
    started at the states of `target_data` [m, 2dt+1], in a random order (so that every
    prefix mixes early and late steps of the episodes)."""
    k_run, k_order = jax.random.split(_checks.check_key("key", key))
    p = model_params(target_params, mstate, target_data)
    tr = tasks.random_transitions(k_run, task, p, n)
    return tasks.to_triplets(tr, p)[jax.random.permutation(k_order, n)]
