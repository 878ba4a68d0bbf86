"""Uniform-random-action episodes in the fitted target model (the guard's own fallback set)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from rbmtransfer.align import statemap as sm
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics

Array = jax.Array


def index_step(model: DynamicsModel, mstate: RidgeDynamics, s: Array, a: Array) -> Array:
    """[d] the model's next state from `s` [d] under action index `a` []."""
    onehot = jax.nn.one_hot(a, mstate.weights.shape[0], dtype=jnp.float32)
    return sm.model_step(model, mstate, s, onehot)


def model_episodes(key: Array, model: DynamicsModel, mstate: RidgeDynamics, target,
                   target_params, target_data: Array, n: int, num_envs: int) -> Array:
    """[n, 2dt+1] triplets of uniform-random-action episodes in the model, `num_envs` side by
    side, each started (and restarted on the target's `terminated` or horizon) at a random
    state of `target_data` [m, 2dt+1]; rows shuffled. `model_task.episode_triplets` in one
    small scan (a tenth of its compile time here)."""
    m, w = target_data.shape
    dt = (w - 1) // 2
    num_envs = min(num_envs, n)
    steps = -(-n // num_envs)
    values = jnp.asarray(target_params.action_values, jnp.float32)
    k0, k_a, k_r, k_order = jax.random.split(key, 4)
    starts = target_data[:, :dt]
    acts = jax.random.randint(k_a, (steps, num_envs), 0, values.shape[0])
    resets = jax.random.randint(k_r, (steps, num_envs), 0, m)
    step = jax.vmap(index_step, (None, None, 0, 0))
    term = jax.vmap(target.terminated, (0, None))

    def body(carry, xs):
        s, t = carry
        a, r = xs
        s2 = step(model, mstate, s, a)
        done = term(s2, target_params) | (t + 1 >= target_params.max_steps)
        row = jnp.concatenate([s, values[a][:, None], s2], axis=1)
        return (jnp.where(done[:, None], starts[r], s2), jnp.where(done, 0, t + 1)), row

    s0 = starts[jax.random.randint(k0, (num_envs,), 0, m)]
    _, rows = jax.lax.scan(body, (s0, jnp.zeros((num_envs,), jnp.int32)), (acts, resets))
    return rows.reshape(steps * num_envs, w)[:n][jax.random.permutation(k_order, n)]
