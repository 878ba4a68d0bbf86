"""gymnasium interop: the JAX tasks as `gymnasium.Env`s, and transitions from any gymnasium env.

`to_gymnasium(name, preset)` wraps a registered task in a `gymnasium.Env` (it passes
`gymnasium.utils.env_checker.check_env`); `collect_transitions(env, n, seed)` steps any
gymnasium environment with a `Discrete` action space and returns `Transitions`, so a user
can bring their own source or target task; `gymnasium_params(env, action_values)` gives the
small params (`action_values`, `max_steps`) that `to_triplets` and `from_triplets` read, so the
collected transitions become RBM triplets without glue:

>>> import gymnasium as gym
>>> from rbmtransfer.tasks import to_triplets
>>> env = gym.make("CartPole-v1")
>>> params = gymnasium_params(env, action_values=[-10.0, 10.0])   # the forces, in newtons
>>> to_triplets(collect_transitions(env, 8, seed=0), params).shape
(8, 9)
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _runtime
from rbmtransfer._checks import check_array, check_positive
from rbmtransfer._types import Task, TaskState, Transitions
from rbmtransfer.tasks.registry import make

Array = jax.Array


@functools.partial(_runtime.jit, static_argnums=0)
def _reset(task: Task, key, params):
    key, k = jax.random.split(key)
    state, obs = task.reset(k, params)
    return key, state, obs


@functools.partial(_runtime.jit, static_argnums=0)
def _step(task: Task, key, state, action, params):
    key, k = jax.random.split(key)
    return (key,) + tuple(task.step(k, state, action, params))


class JaxTaskEnv(gym.Env):
    """A `gymnasium.Env` driven by a task's pure JAX functions (one environment, no render).

    Observations are the task's physical state as float32; actions are indices into
    `action_values`; `truncated` comes from the task's own horizon `params.max_steps` (no
    TimeLimit wrapper needed). Each `reset(seed=...)` derives the JAX key from the
    environment's seeded `np_random`, so seeded runs repeat exactly.

    Attributes:
        task, params: the wrapped task and its params.
        action_values: [num_actions] float32 numpy array, the physical value of each action.
    """

    metadata = {"render_modes": []}

    def __init__(self, task: Task, params, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.task = task
        self.params = params
        self.render_mode = None
        self.action_values = np.asarray(params.action_values, np.float32)
        self.action_space = gym.spaces.Discrete(len(self.action_values))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (task.state_dim,), np.float32)
        self._key = None
        self._state: TaskState | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key = jax.random.key(int(self.np_random.integers(0, 2 ** 31 - 1)))
        self._key, self._state, obs = _reset(self.task, self._key, self.params)
        return np.asarray(obs, np.float32), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {self.action_space.n}), got {action!r}")
        self._key, self._state, obs, r, term, trunc = _step(
            self.task, self._key, self._state, jnp.int32(action), self.params)
        return np.asarray(obs, np.float32), float(r), bool(term), bool(trunc), {}


def to_gymnasium(name: str, preset: str = "paper") -> JaxTaskEnv:
    """A registered task (see `rbmtransfer.tasks.make`) as a `gymnasium.Env`.

    Args:
        name: task name, e.g. "cartpole".
        preset: "paper" or "gymnasium".

    Returns:
        `JaxTaskEnv`; its `unwrapped.action_values` is the task's action table.

    >>> env = to_gymnasium("cartpole")
    >>> obs, _ = env.reset(seed=0)
    >>> obs.shape, int(env.action_space.n), env.unwrapped.action_values.tolist()
    ((4,), 3, [-10.0, 0.0, 10.0])
    """
    task, params = make(name, preset)
    return JaxTaskEnv(task, params)


def _check_policy_action(action, space) -> None:
    # Any integer scalar (Python, NumPy or JAX) is accepted, as env.step may accept it.
    a = np.asarray(action)
    if a.shape != () or not np.issubdtype(a.dtype, np.integer) or not (
            space.start <= int(a) < space.start + space.n):
        raise ValueError(f"policy returned action {action!r}; expected an integer in "
                         f"[{int(space.start)}, {int(space.start + space.n)})")


def collect_transitions(env: gym.Env, n: int, seed: int,
                        policy: Callable[[np.ndarray], Any] | None = None) -> Transitions:
    """Steps a gymnasium environment for `n` transitions, resetting when an episode ends.

    Args:
        env: any `gymnasium.Env` whose action space is `Discrete` (observations are
          flattened to float32 vectors).
        n: number of transitions (positive int).
        seed: seeds the first `env.reset` and the action space (for random actions).
        policy: `policy(obs) -> action` (an action of the env's Discrete space); None draws
          uniform random actions with `env.action_space.sample()`.

    Returns:
        `Transitions` with leading axis n: `s_t` is the observation returned by `step` (the
        true next observation, before any reset); `a_tm1` the action index (the action
        minus the space's `start`). `to_triplets(transitions, gymnasium_params(env))` turns
        them into RBM triplets.

    Raises:
        ValueError: a non-Discrete action space, a bad `n`, `seed` or `policy`, or a policy
          action outside the action space (checked before that step is taken).

    >>> import gymnasium as gym
    >>> tr = collect_transitions(gym.make("CartPole-v1"), 50, seed=0)
    >>> tr.s_tm1.shape, tr.a_tm1.dtype
    ((50, 4), dtype('int32'))
    """
    check_positive("n", n, integer=True)
    if not isinstance(env, gym.Env):
        raise ValueError(f"env must be a gymnasium.Env, got {type(env).__name__}")
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if policy is not None and not callable(policy):
        raise ValueError(f"policy must be callable or None, got {type(policy).__name__}")
    space = env.action_space
    if not isinstance(space, gym.spaces.Discrete):
        raise ValueError(f"env must have a Discrete action space, got {space}")
    start = int(space.start)
    space.seed(seed)
    obs, _ = env.reset(seed=seed)
    s_tm1, a_tm1, r_t, s_t, term_t, trunc_t = [], [], [], [], [], []
    for _ in range(n):
        action = space.sample() if policy is None else policy(obs)
        if policy is not None:
            _check_policy_action(action, space)
        nxt, r, term, trunc, _ = env.step(action)
        s_tm1.append(np.asarray(obs, np.float32).ravel())
        a_tm1.append(int(action) - start)
        r_t.append(float(r))
        s_t.append(np.asarray(nxt, np.float32).ravel())
        term_t.append(bool(term))
        trunc_t.append(bool(trunc) and not bool(term))
        obs = env.reset()[0] if (term or trunc) else nxt
    return Transitions(s_tm1=jnp.asarray(np.stack(s_tm1)), a_tm1=jnp.asarray(a_tm1, jnp.int32),
                       r_t=jnp.asarray(r_t, jnp.float32), s_t=jnp.asarray(np.stack(s_t)),
                       terminated_t=jnp.asarray(term_t, bool),
                       truncated_t=jnp.asarray(trunc_t, bool))


class GymnasiumParams(NamedTuple):
    """The params of a gymnasium environment, as far as this library reads them.

    Attributes:
        action_values: [num_actions] float32, the value each action index stands for in the
          triplets `[s, action_value, s']` (e.g. the force).
        max_steps: the environment's time limit (`env.spec.max_episode_steps`), or None when
          it has none.
    """
    action_values: Array
    max_steps: int | None


def gymnasium_params(env: gym.Env, action_values=None) -> GymnasiumParams:
    """The params of a gymnasium environment, for `to_triplets` and `from_triplets`.

    Args:
        env: a `gymnasium.Env` with a `Discrete(n)` action space.
        action_values: [n] the physical value of each action index `0..n-1` (the action
          minus the space's `start`, as `collect_transitions` records it). None: the
          environment's own table if it has one (an adapter from `to_gymnasium`), else the
          index itself, `0., 1., ..., n - 1.`; give the physical values (forces, torques)
          when they are known, so that a mapping learns from the action's effect.

    Returns:
        `GymnasiumParams(action_values [n] float32, max_steps)`.

    Raises:
        ValueError: not a gymnasium env, a non-Discrete action space, or `action_values` that
          is not a finite 1-d array of length n.

    >>> import gymnasium as gym
    >>> gymnasium_params(gym.make("CartPole-v1"))
    GymnasiumParams(action_values=Array([0., 1.], dtype=float32), max_steps=500)
    >>> gymnasium_params(to_gymnasium("cartpole")).action_values.tolist()
    [-10.0, 0.0, 10.0]
    """
    if not isinstance(env, gym.Env):
        raise ValueError(f"env must be a gymnasium.Env, got {type(env).__name__}")
    space = env.action_space
    if not isinstance(space, gym.spaces.Discrete):
        raise ValueError(f"env must have a Discrete action space, got {space}")
    n = int(space.n)
    if action_values is None:
        action_values = getattr(env.unwrapped, "action_values", None)
        if action_values is None or np.shape(action_values) != (n,):
            action_values = np.arange(n)
    values = check_array("action_values", action_values, ndim=1)
    if values.shape[0] != n:
        raise ValueError(f"action_values must hold one value per action of the env's "
                         f"{space}: expected {n}, got {values.shape[0]}")
    spec = getattr(env, "spec", None)
    max_steps = getattr(spec, "max_episode_steps", None)
    if max_steps is None and isinstance(env.unwrapped, JaxTaskEnv):
        max_steps = int(env.unwrapped.params.max_steps)
    return GymnasiumParams(jnp.asarray(values, jnp.float32), max_steps)
