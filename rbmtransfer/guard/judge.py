"""The guard's judgement of a candidate set: LSPI on it, its greedy policy run in the model."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from rbmtransfer.align.dynamics import RidgeDynamics
from rbmtransfer.guard.episodes import index_step
from rbmtransfer.guard.state import GuardStatic
from rbmtransfer.rl.lspi import lspi
from rbmtransfer.rl.policy import greedy_policy

Array = jax.Array


def rollout(g: GuardStatic, weights: Array, mstate: RidgeDynamics, starts: Array):
    """(returns [k], mean steps [], share of steps in the box []) of the greedy policy of
    `weights` run in the model from each of `starts` [k, dt]."""
    policy = greedy_policy(g.learner.basis, g.num_actions)
    lo, hi = mstate.low, mstate.high

    def body(carry, _):
        s, alive, ret, steps, inside = carry
        a = jax.vmap(policy, (None, 0))(weights, s)
        s2 = jax.vmap(index_step, (None, None, 0, 0))(g.model, mstate, s, a)
        r = jax.vmap(g.target.reward, (0, 0, 0, None))(s, a, s2, g.target_params)
        done = jax.vmap(g.target.terminated, (0, None))(s2, g.target_params)
        live = alive.astype(jnp.float32)
        in_box = jnp.all((s >= lo[None]) & (s <= hi[None]), axis=1).astype(jnp.float32)
        carry = (jnp.where(alive[:, None], s2, s), alive & ~done,
                 ret + live * r.astype(jnp.float32), steps + live, inside + live * in_box)
        return carry, None

    n = starts.shape[0]
    zeros = jnp.zeros((n,), jnp.float32)
    init = (starts, jnp.ones((n,), bool), zeros, zeros, zeros)
    (_, _, ret, steps, inside), _ = jax.lax.scan(body, init, None, length=g.settings.horizon)
    return ret, jnp.mean(steps), jnp.sum(inside) / jnp.maximum(jnp.sum(steps), 1)


def judge(g: GuardStatic, sets, mstate: RidgeDynamics, starts: Array):
    """(returns [c, k], steps [c], in_box [c]) of the c labelled candidate sets (leaves
    [c, rows]): LSPI on each, its greedy policy rolled out in the model."""
    config = g.learner.config._replace(max_iterations=g.settings.lspi_iterations)

    # Seed by seed under an outer vmap: the decision is then the same computation as an
    # unbatched call, and a batched LSPI loop would run every seed as long as the slowest.
    @jax.custom_batching.sequential_vmap
    def per_seed(sets, mstate, starts):
        def one(tr):
            w = lspi(tr, g.learner.basis, g.num_actions, config).weights
            return rollout(g, w, mstate, starts)
        return jax.lax.map(one, sets)

    return per_seed(sets, mstate, starts)
