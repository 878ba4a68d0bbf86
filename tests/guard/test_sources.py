"""Source selection (`rbmtransfer.guard.rank_sources`, also `align.rank_sources`): on a
synthetic target built with `make_task`, a related source (the target seen through a
permutation, signs, scales and an action order) is ranked before an unrelated one (noise),
"none" is the choice when every source is unrelated, and bad input is named before any
compile."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import align, guard, tasks, transfer
from rbmtransfer.rl.basis import grid_centres, rbf_basis
from rbmtransfer.rl.lspi import LSPIConfig
from rbmtransfer.tasks import make_task
from rbmtransfer.tasks import transformed as tf


class CartParams(NamedTuple):
    action_values: jax.Array = jnp.array([-1.0, 0.0, 1.0], jnp.float32)
    max_steps: int = 100
    reset_low: jax.Array = jnp.array([-0.5, -0.5], jnp.float32)
    reset_high: jax.Array = jnp.array([0.5, 0.5], jnp.float32)


def _cart(key, s, a, p):
    """A damped cart on a wavy track (the sine pins the scale of x), pushed left, not at all
    or right; it fails beyond |x| = 1."""
    v = 0.95 * s[1] + 0.1 * p.action_values[a] - 0.1 * jnp.sin(3.0 * s[0])
    return jnp.stack([s[0] + 0.1 * v, v])


def _noise(key, s, a, p):
    """The next state owes nothing to the state or the action."""
    return jax.random.uniform(key, (2,), jnp.float32, -1.0, 1.0)


def _drift(key, s, a, p):
    return 0.5 * jax.random.normal(key, (2,), jnp.float32)


def _failed(s2, p):
    return jnp.abs(s2[0]) > 1.0


# -1 on leaving the track, else 0 (L&P's reward): random sets of the related source and of
# the target tie in the guard's model returns, and a tie goes to the source.
CART = make_task("cart", 2, _cart, lambda s, a, s2, p: -_failed(s2, p).astype(jnp.float32),
                 _failed)
NOISE = make_task("noise", 2, _noise, lambda s, a, s2, p: jnp.float32(0.0),
                  lambda s2, p: jnp.bool_(False))
DRIFT = make_task("drift", 2, _drift, lambda s, a, s2, p: -jnp.abs(s2[0]),
                  lambda s2, p: jnp.bool_(False))
RELATED = tf.transformed(CART, CartParams(), tf.Transform(
    np.array([1, 0]), np.array([1.0, -1.0], np.float32), np.array([2.0, 0.5], np.float32),
    np.array([2, 1, 0])))
# Small sizes: the tests check the ranking, not the tuned defaults.
SEARCH = align.SearchConfig(n_score_rows=300, n_top=4, sweeps=1, coarse_scales=(0.5, 1.0, 2.0),
                            fine_octaves=1.0, polish_steps=0)
GUARD = guard.GuardConfig(n_solve=500, lspi_iterations=5, n_starts=16, horizon=50)
LEARNER = guard.GuardLearner(rbf_basis(grid_centres([[-1, 0, 1], [-1, 0, 1]]), 0.5),
                             LSPIConfig(gamma=0.95, max_iterations=10))


def candidate(name, task, params, seed, n=1000):
    """Random source triplets for the search and random-episode triplets to transfer (16
    environments: the episodes run long enough to leave the cart's track)."""
    k1, k2 = jax.random.split(jax.random.key(seed))
    return guard.SourceCandidate(
        name, task, params, transfer.random_triplets(k1, task, params, n),
        tasks.to_triplets(tasks.random_transitions(k2, task, params, 800, num_envs=16), params))


def rank(sources):
    return align.rank_sources(CART, CartParams(), sources, jax.random.key(3), learner=LEARNER,
                              n_target=1000, num_envs=16, search=SEARCH, guard=GUARD)


def test_the_related_source_is_ranked_first_and_the_reason_says_why():
    r = rank([candidate("noise", NOISE, CartParams(), 1), candidate("related", *RELATED, 2)])
    assert r.choice == "related" and r.order == ("related", "noise"), r.reason
    rel, noise = r.records["related"], r.records["noise"]
    # Margins first: the related fit is far below the 0.5 the verdict needs, the noise far
    # above it (a verdict is a comparison of float scores).
    assert float(rel.ratio) < 0.1 and float(noise.ratio) > 0.8
    tol.exact([rel.informative, noise.informative], [True, False])
    tol.exact([r.kept["related"], r.kept["noise"]], [True, False])
    assert guard.RULES[int(noise.guard.rule)] == "refused_by_mapping"
    assert r.reason.startswith("chose related: the only source whose transfer the guard keeps")
    assert "noise: refused: the search's fit is no better than its null" in r.reason
    assert r.reasons["related"].startswith("related: kept: the search's fit beats its null")


def test_none_when_every_source_is_unrelated():
    r = rank([candidate("noise", NOISE, CartParams(), 1), candidate("drift", DRIFT,
                                                                    CartParams(), 4)])
    assert r.choice == "none" and set(r.order) == {"noise", "drift"}, r.reason
    assert not any(r.kept.values())
    assert r.reason.startswith("none: the guard refuses every source's transfer")


class NoReward(NamedTuple):
    """A target that lacks `reward`."""
    name: str
    state_dim: int
    reset: object
    step: object
    terminated: object
    dynamics: object


def test_bad_input_is_named_before_any_compile(compiles):
    good = candidate("related", *RELATED, 2, n=50)
    base3 = make_task("cart_passenger", 3, lambda k, s, a, p: s, CART.reward,
                      lambda s2, p: jnp.bool_(False))
    p3 = CartParams(reset_low=-jnp.ones(3), reset_high=jnp.ones(3))
    row = jnp.zeros((50, 7))
    wide = guard.SourceCandidate("wide", base3, p3, row, row)
    no_reward = NoReward("cart", 2, CART.reset, CART.step, CART.terminated, CART.dynamics)
    counter = compiles()
    cases = [
        ([], None, "sources must be a non-empty list of SourceCandidate"),
        ([good, wide], None, r"sources\[1\] \('wide'\) has 3 state variables, more than the "
                             r"target's 2 \(the sources' widths: \[2, 3\]\).*search=\"beam\""),
        ([good, good], None, r"sources\[1\].name must be a unique"),
        ([good._replace(transfer=row)], None, r"sources\[0\].transfer must have shape"),
        ([(1, 2)], None, r"sources\[0\] must be a SourceCandidate"),
        ([good], no_reward, "target is missing the callable 'reward'"),
    ]
    for sources, target, msg in cases:
        with pytest.raises(ValueError, match=msg):
            align.rank_sources(CART if target is None else target, CartParams(), sources,
                               jax.random.key(0), learner=LEARNER, search=SEARCH, guard=GUARD)
    with pytest.raises(ValueError, match="learner must be a GuardLearner"):
        align.rank_sources(CART, CartParams(), [good], jax.random.key(0), learner=None)
    with pytest.raises(ValueError, match="search.n_top must be"):
        align.rank_sources(CART, CartParams(), [good], jax.random.key(0), learner=LEARNER,
                           search=SEARCH._replace(n_top=0))
    assert counter.count == 0


def test_the_ranking_orders_kept_sources_by_model_return_and_ties_by_the_ratio():
    def record(choice, ret, ratio, informative=True):
        returns = jnp.array([ret, jnp.nan, 10.0, 5.0], jnp.float32)
        dec = guard.GuardDecision(jnp.int32(choice), jnp.int32(0), jnp.bool_(True), returns,
                                  *([jnp.zeros(4)] * 5), jnp.ones(4, bool), jnp.float32(0.0),
                                  jnp.float32(0.0), jnp.zeros(4))
        return guard.SourceRecord(jnp.bool_(informative), jnp.bool_(False),
                                  jnp.float32(ratio), jnp.float32(1.0), jnp.float32(ratio), dec)

    # b's kept set returns 30, a's 20 (beyond min_gain 0.1 * 30 = 3): b first.
    r = guard.rank_records({"a": record(0, 20.0, 0.01), "b": record(0, 30.0, 0.2),
                            "c": record(2, 1.0, 0.9, False)})
    assert r.order == ("b", "a", "c") and r.choice == "b"
    assert "its kept set has the highest model return" in r.reason
    # Within min_gain (29 against 30): the lower ratio decides.
    r = guard.rank_records({"a": record(0, 29.0, 0.01), "b": record(0, 30.0, 0.2)})
    assert r.order == ("a", "b") and "tie within min_gain" in r.reason
    tol.exact(r.model_return["b"], 30.0)
