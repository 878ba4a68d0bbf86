"""SARSA(lambda) with linear function approximation (tile coding), jitted and vmappable.

The learner of the paper's source policies (sections 5.1 and 5.2). One episode is a
`lax.while_loop` (until `terminated` or `config.max_episode_steps`), the episodes a
`lax.scan`, so `train_sarsa` is one jittable function of the key that `jax.vmap` batches over
seeds. Per step (Sutton & Barto 2018, section 12.7, with replacing traces):

    delta = r + gamma (1 - terminated) Q(s', a') - Q(s, a)
    z     = max(gamma lambda z, phi(s, a))        (replacing traces, block per action)
    w     = w + alpha / ||phi(s)||^2 delta z

The step size is normalised by the squared feature norm, i.e. `alpha / num_tilings` for a
binary tile coding. Actions are epsilon-greedy; ties break towards the lowest action index.
Weights start at 0, which is optimistic for tasks whose rewards are mostly -1 (Mountain Car),
so epsilon may be 0 there. The source-task defaults validated by `rbmtransfer validate sarsa`
are in `SOURCE_SETUPS`; `train_source` and `source_policy` use them.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from rbmtransfer import _checks, _runtime
from rbmtransfer._checks import check_choice, check_positive
from rbmtransfer._config import check, field, in_range, positive, positive_int, record
from rbmtransfer._types import Task
from rbmtransfer.rl.basis import Basis, tile_coding
from rbmtransfer.rl.policy import GreedyPolicy, greedy_policy
from rbmtransfer.tasks import make

Array = jax.Array


@record
class SarsaConfig:
    """SARSA(lambda) settings: a pytree whose numbers (`alpha`, `lam`, `epsilon`, `gamma`)
    may be traced; the two loop counts are its static structure.

    Attributes:
        num_episodes: training episodes.
        max_episode_steps: an episode is cut after this many steps (no terminal update).
        alpha: step size before normalisation by `||phi(s)||^2`.
        lam: trace decay lambda.
        epsilon: exploration probability of the epsilon-greedy behaviour policy.
        gamma: discount (0.95, the paper's value for its pendulum source; its Mountain Car
          source uses 0.99, see `SOURCE_SETUPS`).
    """
    num_episodes: int = field(200, positive_int, static=True)
    max_episode_steps: int = field(1000, positive_int, static=True)
    alpha: float = field(0.5, positive)
    lam: float = field(0.9, in_range(0.0, 1.0))
    epsilon: float = field(0.0, in_range(0.0, 1.0))
    gamma: float = field(0.95, in_range(0.0, 1.0))


class SarsaHistory(NamedTuple):
    """Per-episode training record (each [num_episodes]).

    Attributes:
        steps: int32 episode lengths.
        returns: float32 undiscounted episode returns.
        terminated: bool, whether the episode ended by termination (not the step cap).
    """
    steps: Array
    returns: Array
    terminated: Array


def _q(weights: Array, phi: Array) -> Array:
    return weights @ phi                                             # [A]


def _egreedy(key: Array, q: Array, epsilon) -> Array:
    k_explore, k_action = jax.random.split(key)
    random_a = jax.random.randint(k_action, (), 0, q.shape[0])
    explore = jax.random.uniform(k_explore) < epsilon
    return jnp.where(explore, random_a, jnp.argmax(q)).astype(jnp.int32)


def train_sarsa(key: Array, task: Task, params, features: Basis,
                config: SarsaConfig) -> tuple[Array, SarsaHistory]:
    """Trains SARSA(lambda) for `config.num_episodes` episodes from `task.reset` starts.

    Jittable with `task` and `features` static (the config's loop counts are static, its
    numbers may be traced); vmap it over keys for seeds, or over a config's numbers.

    Args:
        key: PRNG key.
        task: a `Task`.
        params: the task's params (`params.action_values` fixes the number of actions).
        features: state basis (typically `tile_coding`), k features.
        config: `SarsaConfig`.

    Returns:
        `(weights [num_actions * k], SarsaHistory)`: block-per-action weights, the layout
        of `rbmtransfer.rl.greedy_policy` (shared with LSPI).

    Raises:
        ValueError: (while tracing, before any step runs) a bad key or task, a basis that
          does not fit the task's states, or a bad `config` field (named `config.<field>`).

    >>> from rbmtransfer.tasks import make
    >>> task, params = make("mountain_car")
    >>> basis = tile_coding([-1.2, -0.07], [0.6, 0.07], 4, 4)
    >>> w, hist = train_sarsa(jax.random.key(0), task, params, basis,
    ...                       SarsaConfig(num_episodes=2, max_episode_steps=50))
    >>> w.shape, hist.steps.tolist()
    ((200,), [50, 50])
    """
    key = _checks.check_key("key", key)
    _checks.check_task("task", task)
    num_actions = _checks.num_actions_of("params", params)
    if not isinstance(features, Basis):
        raise ValueError(f"features must be a Basis (e.g. tile_coding(...)), got "
                         f"{type(features).__name__}")
    _checks.check_features("features.features", features.features, task.state_dim)
    check(config, SarsaConfig, "config")
    k = features.num_features
    gamma = jnp.asarray(config.gamma, jnp.float32)
    lam = jnp.asarray(config.lam, jnp.float32)

    def episode(w, key):
        k_reset, k_a, k_run = jax.random.split(key, 3)
        state, s = task.reset(k_reset, params)
        phi = features.features(s)
        a = _egreedy(k_a, _q(w, phi), config.epsilon)
        z = jnp.zeros((num_actions, k), jnp.float32)

        def cond(c):
            t, done = c[0], c[1]
            return jnp.logical_and(~done, t < config.max_episode_steps)

        def body(c):
            t, _, s, phi, a, w, z, ret, key = c
            key, k_step, k_next = jax.random.split(key, 3)
            s_t = task.dynamics(k_step, s, a, params)
            r_t = task.reward(s, a, s_t, params).astype(jnp.float32)
            term = task.terminated(s_t, params)
            phi_t = features.features(s_t)
            q_t = _q(w, phi_t)
            a_t = _egreedy(k_next, q_t, config.epsilon)
            delta = r_t + gamma * jnp.where(term, 0.0, q_t[a_t]) - _q(w, phi)[a]
            onehot = jax.nn.one_hot(a, num_actions, dtype=jnp.float32)
            z = jnp.maximum(gamma * lam * z, onehot[:, None] * phi[None, :])
            step = config.alpha / jnp.maximum(phi @ phi, 1e-8)
            w = w + step * delta * z
            return (t + 1, term, s_t, phi_t, a_t, w, z, ret + r_t, key)

        init = (jnp.zeros((), jnp.int32), jnp.zeros((), bool), s, phi, a, w, z,
                jnp.zeros((), jnp.float32), k_run)
        t, done, _, _, _, w, _, ret, _ = jax.lax.while_loop(cond, body, init)
        return w, SarsaHistory(steps=t, returns=ret, terminated=done)

    w0 = jnp.zeros((num_actions, k), jnp.float32)
    w, history = jax.lax.scan(episode, w0, jax.random.split(key, config.num_episodes))
    return w.reshape(num_actions * k), history


class SourceSetup(NamedTuple):
    """What `train_source` needs for one source task: the task preset, basis and config."""
    task_name: str
    preset: str
    features: Basis
    config: SarsaConfig


def _pendulum_setup() -> SourceSetup:
    # theta wraps on [-pi, pi); theta_dot is bounded by the task's max_speed 8 rad/s.
    # Greedy (epsilon 0) with alpha 0.25 learnt a >= 0.99 upright policy on every one of 32
    # seeds tried; alpha 0.5 with epsilon 0.05 left about one seed in 16 below 0.95.
    basis = tile_coding([-math.pi, -8.0], [math.pi, 8.0], num_tilings=8, tiles_per_dim=10,
                        wrap=[True, False])
    return SourceSetup("pendulum", "paper", basis,
                       SarsaConfig(num_episodes=100, max_episode_steps=200, alpha=0.25,
                                   lam=0.9, epsilon=0.0, gamma=0.95))


def _mountain_car_setup() -> SourceSetup:
    # Sutton & Barto's setting (8 tilings of 8 x 8, lambda 0.9, optimistic zero weights,
    # epsilon 0); 150-200 episodes bring every seed tried to 100-120 steps to the goal.
    basis = tile_coding([-1.2, -0.07], [0.6, 0.07], num_tilings=8, tiles_per_dim=8)
    return SourceSetup("mountain_car", "paper", basis,
                       SarsaConfig(num_episodes=200, max_episode_steps=1000, alpha=0.5,
                                   lam=0.9, epsilon=0.0, gamma=0.99))


SOURCE_SETUPS: dict[str, Callable[[], SourceSetup]] = {
    "pendulum": _pendulum_setup,
    "mountain_car": _mountain_car_setup,
}


def source_setup(name: str) -> SourceSetup:
    """The validated SARSA setup of a source task ("pendulum" or "mountain_car").

    >>> source_setup("mountain_car").features.num_features
    648
    """
    check_choice("source task", name, tuple(SOURCE_SETUPS))
    return SOURCE_SETUPS[name]()


def _source_config(setup: SourceSetup, num_episodes, max_episode_steps) -> SarsaConfig:
    config = setup.config
    if num_episodes is not None:
        config = config._replace(num_episodes=num_episodes)
    if max_episode_steps is not None:
        config = config._replace(max_episode_steps=max_episode_steps)
    return config


def train_source(key: Array, name: str, *, num_episodes: int | None = None,
                 max_episode_steps: int | None = None) -> tuple[Array, SarsaHistory]:
    """Trains the near-optimal source policy of `name` with the validated defaults.

    The one source-policy trainer of the experiments. Jittable for one key with `name` and
    the overrides static (`jax.jit(train_source, static_argnames=...)`) and vmappable over
    keys (seeds). The greedy policy is `greedy_policy(source_setup(name).features, n)` with
    `n` the task's action count (`source_policy` returns it).

    Args:
        key: PRNG key.
        name: "pendulum" or "mountain_car".
        num_episodes: overrides the validated episode count (smoke runs use a few).
        max_episode_steps: overrides the validated episode step cap.

    Returns:
        `(weights [num_actions * k], SarsaHistory)`.
    """
    setup = source_setup(name)
    task, params = make(setup.task_name, setup.preset)
    return train_sarsa(key, task, params, setup.features,
                       _source_config(setup, num_episodes, max_episode_steps))


_train_source_jit = _runtime.jit(train_source,
                            static_argnames=("name", "num_episodes", "max_episode_steps"))


def source_policy(key: Array, name: str, *, num_episodes: int | None = None,
                  max_episode_steps: int | None = None
                  ) -> tuple[GreedyPolicy, Array, dict]:
    """Trains the source policy for one key (`train_source`): `(policy, weights, info)`.

    Usable eagerly or inside a caller's jit/vmap (the key may be traced).

    Args:
        key: PRNG key.
        name: "pendulum" or "mountain_car".
        num_episodes, max_episode_steps: as in `train_source`.

    Returns:
        `(policy, weights, info)`: the greedy-policy function `policy(weights, s [d]) -> []
        int32` (static, hashable), its weights [num_actions * k] (traced), and `info` with
        `features`, `history` and `episodes_trained`.
    """
    key = _checks.check_key("key", key)  # before the jit: one compile for both key kinds
    setup = source_setup(name)
    config = _source_config(setup, num_episodes, max_episode_steps)
    check_positive("num_episodes", config.num_episodes, integer=True)
    weights, history = _train_source_jit(key, name=name, num_episodes=num_episodes,
                                         max_episode_steps=max_episode_steps)
    info = {"features": setup.features, "history": history,
            "episodes_trained": config.num_episodes}
    _, params = make(setup.task_name, setup.preset)
    num_actions = _checks.num_actions_of("params", params)
    return greedy_policy(setup.features, num_actions), weights, info
