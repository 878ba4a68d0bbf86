"""The triplet encoding: transitions as RBM visible vectors `[s, action_value, s']`, back, and
labelled with a task's own reward and termination (`label`)."""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from rbmtransfer import _checks
from rbmtransfer._checks import check_array
from rbmtransfer._types import Task, Transitions

__all__ = ["from_triplets", "label", "to_triplets"]

Array = jax.Array


def to_triplets(transitions: Transitions, params) -> Array:
    """Encodes transitions as RBM visible vectors `[s, action_value, s']`.

    Args:
        transitions: `Transitions` with leading axis n (`s_tm1`, `s_t` [n, d], `a_tm1` [n]).
        params: the task's params (for `action_values`).

    Returns:
        [n, 2 d + 1] float32.

    Raises:
        ValueError: inconsistent shapes, non-finite values, or (for concrete arrays) action
          indices outside `[0, len(params.action_values))`; under `jit` only shapes are checked.

    >>> import jax.numpy as jnp
    >>> from rbmtransfer.tasks import make
    >>> _, p = make("cartpole")
    >>> tr = Transitions(jnp.zeros((3, 4)), jnp.array([0, 1, 2]), jnp.zeros(3),
    ...                  jnp.ones((3, 4)), jnp.zeros(3, bool), jnp.zeros(3, bool))
    >>> to_triplets(tr, p)[:, 4]
    Array([-10.,   0.,  10.], dtype=float32)
    """
    _checks.check_transitions("transitions", transitions,
                                num_actions=_checks.num_actions_of("params", params))
    s_tm1 = jnp.asarray(transitions.s_tm1, jnp.float32)
    s_t = jnp.asarray(transitions.s_t, jnp.float32)
    a_tm1 = jnp.asarray(transitions.a_tm1)
    a = jnp.asarray(params.action_values, jnp.float32)[a_tm1]
    return jnp.concatenate([s_tm1, a[:, None], s_t], axis=1)


def from_triplets(triplets: Array, params) -> tuple[Array, Array, Array]:
    """Decodes `[s, action_value, s']` rows, snapping the action to the nearest action value.

    Args:
        triplets: [n, 2 d + 1] float (e.g. transferred by an RBM).
        params: the task's params (for `action_values`).

    Returns:
        `(s_tm1 [n, d] float32, a_tm1 [n] int32 index of the nearest action value,
        s_t [n, d] float32)`.

    >>> import jax.numpy as jnp
    >>> from rbmtransfer.tasks import make
    >>> _, p = make("cartpole")
    >>> from_triplets(jnp.array([[0., 0., 0., 0., 7.2, 1., 1., 1., 1.]]), p)[1]
    Array([2], dtype=int32)
    """
    triplets = check_array("triplets", triplets, ndim=2)
    width = triplets.shape[1]
    if width % 2 != 1 or width < 3:
        raise ValueError(f"triplets must have an odd width 2 * state_dim + 1, got {width}")
    d = (width - 1) // 2
    triplets = jnp.asarray(triplets, jnp.float32)
    values = jnp.asarray(params.action_values, jnp.float32)
    a = jnp.argmin(jnp.abs(triplets[:, d, None] - values[None, :]), axis=1).astype(jnp.int32)
    return triplets[:, :d], a, triplets[:, d + 1:]


def label(triplets: Array, task: Task, params) -> Transitions:
    """Target triplets -> `Transitions`: actions snapped, rewards/terminations from the task.

    The reward is `task.reward(s, a_snapped, s', params)` and `terminated_t` is
    `task.terminated(s', params)`; `truncated_t` is False (a transferred sample has no
    horizon).

    Args:
        triplets: [n, 2 d + 1] target triplets in physical units (e.g. `Mapping.apply`).
        task: the target task.
        params: its params.

    Returns:
        `Transitions` with leading axis `n`.

    >>> from rbmtransfer.tasks import make
    >>> task, params = make("cartpole")
    >>> tr = label(jnp.array([[0., 0., .1, 0., 7., 0., 0., .3, 0.]]), task, params)
    >>> tr.a_tm1.tolist(), round(float(tr.r_t[0]), 4), tr.terminated_t.tolist()
    ([2], 0.9553, [True])
    """
    chex.assert_rank(triplets, 2)
    chex.assert_axis_dimension(triplets, 1, 2 * task.state_dim + 1)
    s_tm1, a_tm1, s_t = from_triplets(triplets, params)
    r_t = jax.vmap(task.reward, in_axes=(0, 0, 0, None))(s_tm1, a_tm1, s_t, params)
    term = jax.vmap(task.terminated, in_axes=(0, None))(s_t, params)
    return Transitions(s_tm1, a_tm1, r_t.astype(jnp.float32), s_t, term,
                       jnp.zeros_like(term))
