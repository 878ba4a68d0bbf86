"""Which candidate the guard keeps: what a set can teach first, then the model returns."""
from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

# A reward spread below this (relative to 1 + |mean reward|) is float noise on a constant.
SPREAD_RTOL = 1e-6


def coverage(tr) -> tuple[Array, Array, Array]:
    """([] share of terminal rows, [] reward standard deviation, [] bool teaches) of labelled
    `Transitions`: it teaches when it holds a terminal row, a reward spread, or a constant
    positive reward (which LSPI imitates; `choose`)."""
    term = jnp.mean(tr.terminated_t.astype(jnp.float32))
    mean, std = jnp.mean(tr.r_t), jnp.std(tr.r_t)
    spread = std > SPREAD_RTOL * (1.0 + jnp.abs(mean))
    return term, std, (term > 0) | spread | (mean > SPREAD_RTOL)


def _first_within(returns: Array, eligible: Array, min_gain: float) -> Array:
    """[] int32: the first eligible candidate within `min_gain * max|returns|` of the best
    eligible return (the scale is over every compared candidate)."""
    used = ~jnp.isnan(returns)
    best = jnp.max(jnp.where(eligible, returns, -jnp.inf))
    tol = min_gain * jnp.max(jnp.where(used, jnp.abs(returns), 0.0)) + 1e-6
    return jnp.argmax(eligible & (returns >= best - tol)).astype(jnp.int32)


def choose(returns: Array, min_gain: float, teaches: Array | None = None
           ) -> tuple[Array, Array]:
    """(choice [] int32, rule [] int32): which candidate to keep, and what decided.

    Args:
        returns: [c] model returns; NaN: not compared.
        min_gain: a later candidate replaces an earlier one only if it beats it by more than
          `min_gain * max|returns|`.
        teaches: [c] bool, the set holds a terminal row, a reward spread or a constant
          positive reward (`coverage`; None: all do).

    Eligible are the compared candidates that teach, if any does, else all compared (so a set
    that cannot teach is kept only when none can). Among them the first (ties go to the
    earlier, more source-informed candidate) whose return is within the tolerance of the best
    eligible return. `rule` is 1 where the teaching rule changed the choice of the returns
    alone, else 0.

    Worked by hand: returns 26, 190, 200 keep the second (within 20 of 200); 195, -, 200 keep
    the first; a tie -1, -1, -1 where the first set teaches nothing keeps the second (rule 1).

    >>> [tuple(map(int, choose(jnp.array(r), 0.1, t))) for r, t in [
    ...     ([26.0, 190.0, 200.0], None), ([195.0, jnp.nan, 200.0], None),
    ...     ([-1.0, -1.0, -1.0], jnp.array([False, True, True]))]]
    [(1, 0), (0, 0), (1, 1)]
    """
    used = ~jnp.isnan(returns)
    plain = _first_within(returns, used, min_gain)
    if teaches is None:
        return plain, jnp.int32(0)
    good = used & teaches
    eligible = jnp.where(jnp.any(good), good, used)
    choice = _first_within(returns, eligible, min_gain)
    return choice, (choice != plain).astype(jnp.int32)
