"""The discrete candidates: `Correspondence`, the enumerated `candidate_family` (every
injective assignment of the source state variables to target variables, each with a sign,
with every map of source actions to target actions) and the `StateMap` of one candidate."""
from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer.align import statemap as sm
from rbmtransfer.align.search.settings import check_widths

Array = jax.Array


class Correspondence(NamedTuple):
    """One member of the candidate family (leaves may carry a leading candidate axis).

    Attributes:
        slots: [ds] int32 target variable of each source variable.
        signs: [ds] float32 +-1.
        scales: [ds] float32 > 0.
        actions: [n_source_actions] int32 target action of each source action.
        model_steps: [] int32 target-model steps one source step spans
          (1..`statemap.MAX_MODEL_STEPS`), chosen by the score.
    """
    slots: Array
    signs: Array
    scales: Array
    actions: Array
    model_steps: Array


def action_maps(n_sa: int, n_ta: int) -> np.ndarray:
    """[n_ta ** n_sa, n_sa] int32 every map of source actions to target actions (the last
    source action varies fastest)."""
    maps = list(itertools.product(range(n_ta), repeat=n_sa))
    return np.asarray(maps, np.int32).reshape(len(maps), n_sa)


def candidate_family(ds: int, dt: int, n_sa: int, n_ta: int) -> Correspondence:
    """Every (slots, signs, actions) candidate, scales 1: leaves [n_discrete, ...] (NumPy).

    >>> fam = candidate_family(2, 4, 2, 3)
    >>> fam.slots.shape[0]        # 12 injective slot pairs x 4 signs x 9 action maps
    432
    """
    check_widths(ds, dt)
    maps = action_maps(n_sa, n_ta)
    states = [(sl, sg) for sl in itertools.permutations(range(dt), ds)
              for sg in itertools.product((1.0, -1.0), repeat=ds)]
    n_state, n_am = len(states), maps.shape[0]
    slots = np.asarray([sl for sl, _ in states], np.int32).reshape(n_state, ds)
    signs = np.asarray([sg for _, sg in states], np.float32).reshape(n_state, ds)
    n = n_state * n_am
    return Correspondence(np.repeat(slots, n_am, 0), np.repeat(signs, n_am, 0),
                          np.ones((n, ds), np.float32), np.tile(maps, (n_state, 1)),
                          np.ones((n,), np.int32))


def to_statemap(c: Correspondence, dt: int, n_ta: int) -> sm.StateMap:
    """The `StateMap` of one hard candidate: `matrix[slots[i], i] = signs[i] * scales[i]`."""
    onehot = jax.nn.one_hot(c.slots, dt, dtype=jnp.float32)            # [ds, dt]
    matrix = (onehot * (c.signs * c.scales)[:, None]).T                # [dt, ds]
    mapped = jnp.clip(jnp.sum(onehot, axis=0), 0.0, 1.0)
    return sm.StateMap(matrix=matrix, offset=jnp.zeros((dt,), jnp.float32), mapped=mapped,
                       action_probs=jax.nn.one_hot(c.actions, n_ta, dtype=jnp.float32))


def with_every_action_map(slots: Array, signs: Array, amaps: Array) -> Correspondence:
    """The family of state maps `slots`, `signs` [b, ds], each with every action map of
    `amaps` [n_am, n_sa] (leaves [b * n_am, ...], action maps fastest), scales 1."""
    (b, ds), n_am = slots.shape, amaps.shape[0]
    return Correspondence(jnp.repeat(slots, n_am, 0), jnp.repeat(signs, n_am, 0),
                          jnp.ones((b * n_am, ds), jnp.float32), jnp.tile(amaps, (b, 1)),
                          jnp.ones((b * n_am,), jnp.int32))


def _state_family(family: Correspondence, n_am: int):
    """The distinct (slots, signs) of `family` (its action maps vary fastest) and the
    distinct action maps (the leaves may be traced: a beam's survivors)."""
    n = family.slots.shape[0] // n_am
    # Indexed as they come: an enumerated family stays NumPy (constants in the program).
    take = lambda x: x[::n_am][:n]
    return take(family.slots), take(family.signs), family.actions[:n_am]


def _num_actions(params) -> int:
    return int(np.shape(params.action_values)[0])
