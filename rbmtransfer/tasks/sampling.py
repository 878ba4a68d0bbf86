"""Sampling many environments at once: random transitions, padded random episodes, rollouts.

All three run `lax.scan` over time around a `jax.vmap` of one environment's `step`, inside one
`jax.jit` whose static arguments are the task and the sizes (so one compile per size).
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _prng, _runtime
from rbmtransfer._checks import check_positive
from rbmtransfer._types import Task, TaskState, Transitions

Array = jax.Array


def _check_common(key, task, params) -> Array:
    # Host checks shared by the samplers (shapes/types only: no device work, trace-safe);
    # returns the key typed (a legacy uint32[2] key wrapped).
    key = _checks.check_key("key", key)
    _checks.check_task("task", task)
    _checks.check_params("params", params)
    return key


def _num_actions(params) -> int:
    return int(jnp.shape(params.action_values)[0])


def _action_bits(num_actions: int) -> int:
    """Random bits spent per uniform action: log2(n) when n is a power of two, else 16."""
    if num_actions <= 1:
        return 0
    k = (num_actions - 1).bit_length()
    return k if (1 << k) == num_actions else 16


def _action_words(key: Array, num_steps: int, num_envs: int, num_actions: int) -> Array:
    """All the random words the actions of `num_steps` x `num_envs` steps need, in one draw.

    Random words are not free (about 2 ns each with the fused threefry of `_prng`, 15 ns with
    `jax.random.bits` on this CPU), so each word is sliced into `32 // bits` actions (32
    actions per word for two actions).

    Returns:
        [num_steps, words_per_step] uint32.
    """
    b = _action_bits(num_actions)
    words = -(-num_envs * b // 32) if b else 1
    return _prng.bits(key, (num_steps, words))


def _actions_from_words(words: Array, num_envs: int, num_actions: int) -> Array:
    """Uniform action indices [num_envs] int32 from one step's words.

    With `b` bits per action a field `u` uniform in [0, 2^b) maps to `(u * n) >> b`: exact
    for a power-of-two `n`; otherwise (b = 16) each action's probability is off from 1/n by
    less than 2^-16.
    """
    b = _action_bits(num_actions)
    if b == 0:
        return jnp.zeros((num_envs,), jnp.int32)
    shifts = jnp.arange(32 // b, dtype=jnp.uint32) * jnp.uint32(b)
    field = (words[:, None] >> shifts[None, :]) & jnp.uint32((1 << b) - 1)
    a = (field * jnp.uint32(num_actions)) >> jnp.uint32(b)
    return a.reshape(-1)[:num_envs].astype(jnp.int32)


# Environments are batched with the state's feature axis first ([state_dim, num_envs]):
# each physical variable is then a contiguous row, which XLA's CPU loops vectorise (about 2x
# faster than [num_envs, state_dim] for cart-pole). Outputs are transposed back once.
_SAX = TaskState(s=1, t=0)


def _vstep(task: Task):
    return jax.vmap(task.step, in_axes=(0, _SAX, 0, None), out_axes=(_SAX, 1, 0, 0, 0))


def _vreset(task: Task):
    return jax.vmap(task.reset, in_axes=(0, None), out_axes=(_SAX, 1))


def _select(done: Array, fresh: TaskState, state: TaskState) -> TaskState:
    return TaskState(s=jnp.where(done[None, :], fresh.s, state.s),
                     t=jnp.where(done, fresh.t, state.t))


class _ResetPool(NamedTuple):
    """Fresh reset states drawn ahead: `SLOTS` private ones per environment, used in order."""
    states: TaskState  # s [SLOTS, state_dim, num_envs], t [SLOTS, num_envs]
    used: Array        # [num_envs] int32 slots each environment has used since the last draw
    key: Array         # key for the next draw


# Reset states held per environment. Measured on the 2-core CPU (cart-pole, 1024 envs): 1 or
# 2 slots run fastest (more slots cost a select each per step; 1 redraws every ~9 steps).
SLOTS = 2


def _pool_draw(key: Array, task: Task, params, num_envs: int) -> _ResetPool:
    k_draw, k_next = _prng.split(key)
    # Slot-major [SLOTS, state_dim, num_envs]: each slot is one contiguous block shaped like
    # the batched state (a reshape of a [state_dim, SLOTS * num_envs] draw instead compiles
    # twice as slowly and runs slower).
    keys = _prng.split(k_draw, SLOTS * num_envs).reshape(SLOTS, num_envs)
    states, _ = jax.vmap(_vreset(task), in_axes=(0, None))(keys, params)
    return _ResetPool(states, jnp.zeros((num_envs,), jnp.int32), k_next)


def _reset_done(task: Task, params, done: Array, state: TaskState,
                pool: _ResetPool) -> tuple[TaskState, _ResetPool]:
    """Replaces the states of the `done` environments by fresh reset states from `pool`.

    Drawing a reset for every environment at every step (as gymnax does) costs more than the
    cart-pole physics, and so does handing out one shared pool in order (a cumsum over the
    done flags and a gather: about 12 us a step for 1024 environments on CPU). Instead each
    environment owns `SLOTS` reset states and takes its next unused one when it ends: a
    select fused into the physics loop. When an environment that ends has used all of its
    slots, every slot of every environment is redrawn first (a `lax.cond`, taken about every
    20 steps for random cart-pole).
    Every reset state is an independent draw of `task.reset` used at most once, and the
    result is a deterministic function of the key.
    """
    num_envs = done.shape[0]
    need = jnp.any(done & (pool.used >= SLOTS))
    pool = jax.lax.cond(need, lambda p: _pool_draw(p.key, task, params, num_envs),
                        lambda p: p, pool)
    fresh = TaskState(s=pool.states.s[SLOTS - 1], t=pool.states.t[SLOTS - 1])
    for r in range(SLOTS - 2, -1, -1):
        take = pool.used == r
        fresh = TaskState(s=jnp.where(take[None, :], pool.states.s[r], fresh.s),
                          t=jnp.where(take, pool.states.t[r], fresh.t))
    used = pool.used + done.astype(jnp.int32)
    return _select(done, fresh, state), pool._replace(used=used)


def _record(state: TaskState, a, r_t, s_t, term, trunc) -> Transitions:
    # Transposed per step ([state_dim, num_envs] -> [num_envs, state_dim]) while the tile is
    # in cache, so the stacked output is already [num_steps, num_envs, state_dim].
    return Transitions(state.s.T, a, r_t, s_t.T, term, trunc)


@functools.partial(_runtime.jit, static_argnames=("task", "num_envs", "num_steps"))
def _random_scan(key: Array, task: Task, params, num_envs: int, num_steps: int) -> Transitions:
    """Transitions [num_steps, num_envs, ...] of uniform random actions with auto-reset."""
    num_actions = _num_actions(params)
    k0, k_pool, k_a, k_s = _prng.split(key, 4)
    state, _ = _vreset(task)(_prng.split(k0, num_envs), params)
    pool = _pool_draw(k_pool, task, params, num_envs)
    words = _action_words(k_a, num_steps, num_envs, num_actions)

    def body(carry, xs):
        state, pool = carry
        k, w = xs
        a = _actions_from_words(w, num_envs, num_actions)
        # Deterministic tasks ignore their keys; XLA then removes this split as dead code.
        state_t, s_t, r_t, term, trunc = _vstep(task)(
            _prng.split(k, num_envs), state, a, params)
        next_state, pool = _reset_done(task, params, term | trunc, state_t, pool)
        return (next_state, pool), _record(state, a, r_t, s_t, term, trunc)

    _, tr = jax.lax.scan(body, (state, pool), (_prng.split(k_s, num_steps), words))
    return tr


@functools.partial(_runtime.jit, static_argnames=("task", "n", "num_envs"))
def _random_transitions(key: Array, task: Task, params, n: int, num_envs: int) -> Transitions:
    num_steps = -(-n // num_envs)
    tr = _random_scan(key, task, params, num_envs, num_steps)
    return jax.tree.map(lambda x: x.reshape((num_steps * num_envs,) + x.shape[2:])[:n], tr)


def random_transitions(key: Array, task: Task, params, n: int, num_envs: int = 256) -> Transitions:
    """`n` transitions under uniform random actions, resetting on termination and horizon.

    `num_envs` environments run side by side for `ceil(n / num_envs)` steps; the rows are
    ordered time-major (row `k * num_envs + e` is step `k` of environment `e`) and cut to `n`.
    `s_t` is the true next state (before any reset); the next row of that environment starts
    from a fresh reset state. The same key (and `num_envs`) gives the same samples; a
    different `num_envs` gives a different, equally valid, sample. Actions use 1 random bit
    each for two actions (log2(n) bits for n a power of two, else 16 bits: each action's
    probability is then off from 1/n by under 2^-16); random numbers come from the fused
    threefry of `rbmtransfer._prng`.

    Args:
        key: PRNG key.
        task: a `Task` (from `make`).
        params: the task's params.
        n: number of transitions (positive int, static: one compile per value).
        num_envs: environments run in parallel (positive int; capped at `n`).

    Returns:
        `Transitions` with leading axis `n`.

    >>> import jax
    >>> from rbmtransfer.tasks import make
    >>> task, params = make("mountain_car")
    >>> random_transitions(jax.random.key(0), task, params, 10).s_t.shape
    (10, 2)
    """
    key = _check_common(key, task, params)
    check_positive("n", n, integer=True)
    check_positive("num_envs", num_envs, integer=True)
    return _random_transitions(key, task, params, n, min(num_envs, n))


@functools.partial(_runtime.jit, static_argnames=("task", "n_episodes", "max_len"))
def _episodes_scan(key, task: Task, params, n_episodes: int, max_len: int):
    num_actions = _num_actions(params)
    k0, k_a, key = _prng.split(key, 3)
    state, _ = _vreset(task)(_prng.split(k0, n_episodes), params)
    words = _action_words(k_a, max_len, n_episodes, num_actions)
    alive = jnp.ones((n_episodes,), bool)

    def body(carry, xs):
        state, alive = carry
        k, w = xs
        a = _actions_from_words(w, n_episodes, num_actions)
        state_t, s_t, r_t, term, trunc = _vstep(task)(
            _prng.split(k, n_episodes), state, a, params)
        tr = _record(state, a, r_t, s_t, term, trunc)
        return (state_t, alive & ~(term | trunc)), (tr, alive)

    _, (tr, mask) = jax.lax.scan(body, (state, alive), (_prng.split(key, max_len), words))
    # [max_len, n_episodes, ...] -> episode-major [n_episodes * max_len, ...]
    flat = lambda x: jnp.swapaxes(x, 0, 1).reshape((n_episodes * max_len,) + x.shape[2:])
    return jax.tree.map(flat, tr), flat(mask)


def random_episodes(key: Array, task: Task, params, n_episodes: int,
                    max_len: int) -> tuple[Transitions, Array]:
    """`n_episodes` uniform-random-action episodes from reset, padded to `max_len` steps.

    Episode `e` occupies rows `[e * max_len, (e + 1) * max_len)`; `mask` is True on its real
    steps (up to and including the step that terminates or truncates it) and False on the
    padding after it. An episode still running after `max_len` steps is cut there (its last
    real row has neither flag set). Sizes are static, so one compile serves any number of
    episodes used downstream via the mask (e.g. L&P's training sets of N random episodes:
    draw the largest N once and mask the rows of episodes beyond each smaller N).

    Args:
        key: PRNG key.
        task: a `Task`.
        params: the task's params.
        n_episodes: number of episodes (positive int, static).
        max_len: padded length of each episode (positive int, static).

    Returns:
        `(Transitions [n_episodes * max_len, ...], mask [n_episodes * max_len] bool)`.

    >>> import jax
    >>> from rbmtransfer.tasks import make
    >>> task, params = make("lp_pendulum")
    >>> tr, mask = random_episodes(jax.random.key(0), task, params, 4, 50)
    >>> tr.s_t.shape, mask.shape
    ((200, 2), (200,))
    """
    key = _check_common(key, task, params)
    check_positive("n_episodes", n_episodes, integer=True)
    check_positive("max_len", max_len, integer=True)
    return _episodes_scan(key, task, params, n_episodes, max_len)


class EpisodeStats(NamedTuple):
    """Per-environment episode statistics of a rollout (each [num_envs]).

    Attributes:
        first_length: int32 length of the first episode (num_steps if it never ended).
        first_return: float32 undiscounted return of the first episode (so far).
        num_episodes: int32 episodes that ended (terminated or truncated) in the rollout.
        num_terminated: int32 of those, the ones that ended by termination.
    """
    first_length: Array
    first_return: Array
    num_episodes: Array
    num_terminated: Array


@functools.partial(_runtime.jit, static_argnames=("task", "policy", "num_envs", "num_steps",
                                             "with_key"))
def _rollout_scan(key, task: Task, params, policy, policy_params, num_envs: int,
                  num_steps: int, with_key: bool):
    k0, k_pool, key = _prng.split(key, 3)
    state, _ = _vreset(task)(_prng.split(k0, num_envs), params)
    pool = _pool_draw(k_pool, task, params, num_envs)
    zeros_i = jnp.zeros((num_envs,), jnp.int32)
    stats = EpisodeStats(zeros_i, jnp.zeros((num_envs,), jnp.float32), zeros_i, zeros_i)
    if with_key:
        act = jax.vmap(lambda k, obs: policy(policy_params, k, obs), in_axes=(0, 1))
    else:
        act = jax.vmap(lambda k, obs: policy(policy_params, obs), in_axes=(0, 1))

    def body(carry, k):
        state, stats, pool = carry
        k_p, k_s = _prng.split(k)
        a = jnp.asarray(act(_prng.split(k_p, num_envs), state.s)).astype(jnp.int32)
        state_t, s_t, r_t, term, trunc = _vstep(task)(
            _prng.split(k_s, num_envs), state, a, params)
        done = term | trunc
        in_first = stats.num_episodes == 0
        stats = EpisodeStats(
            first_length=stats.first_length + in_first.astype(jnp.int32),
            first_return=stats.first_return + jnp.where(in_first, r_t, 0.0),
            num_episodes=stats.num_episodes + done.astype(jnp.int32),
            num_terminated=stats.num_terminated + term.astype(jnp.int32))
        next_state, pool = _reset_done(task, params, done, state_t, pool)
        return (next_state, stats, pool), _record(state, a, r_t, s_t, term, trunc)

    (_, stats, _), tr = jax.lax.scan(body, (state, stats, pool),
                                     _prng.split(key, num_steps))
    return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), tr), stats


def rollout(key: Array, task: Task, params, policy: Callable, policy_params: Any,
            num_envs: int, num_steps: int,
            with_key: bool = False) -> tuple[Transitions, EpisodeStats]:
    """Runs `policy` in `num_envs` environments for `num_steps` steps each, with auto-reset.

    Args:
        key: PRNG key.
        task: a `Task`.
        params: the task's params.
        policy: a pure function `policy(policy_params, obs [state_dim]) -> [] int` action
          index, or, with `with_key=True`, `policy(policy_params, key, obs)` for stochastic
          policies (e.g. epsilon-greedy). It is vmapped over environments and must be
          hashable: it is a static jit argument (a function, or a value-equal object such as
          `rbmtransfer.rl.greedy_policy(...)`), so pass the same one to avoid recompiling.
        policy_params: the policy's parameters (a pytree, traced: new weights reuse the
          compiled rollout), or None.
        num_envs: parallel environments (positive int, static).
        num_steps: steps per environment (positive int, static).
        with_key: whether `policy` takes a key first.

    Returns:
        `(Transitions [num_envs, num_steps, ...], EpisodeStats)`; `s_t` is the true next
        state, the following row starts from the reset state when an episode ended.

    >>> import jax, jax.numpy as jnp
    >>> from rbmtransfer.tasks import make
    >>> task, params = make("cartpole")
    >>> push_toward_upright = lambda _, obs: jnp.where(obs[2] + obs[3] > 0, 2, 0)
    >>> tr, stats = rollout(jax.random.key(0), task, params, push_toward_upright, None, 8, 100)
    >>> tr.r_t.shape, stats.first_length.shape
    ((8, 100), (8,))
    """
    key = _check_common(key, task, params)
    check_positive("num_envs", num_envs, integer=True)
    check_positive("num_steps", num_steps, integer=True)
    _checks.check_policy("policy", policy)
    return _rollout_scan(key, task, params, policy, policy_params, num_envs, num_steps,
                         bool(with_key))
