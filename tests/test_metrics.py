"""Taylor & Stone transfer metrics on hand-made learning curves."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerance as tol

from rbmtransfer import metrics

X = jnp.array([0., 100., 200., 300., 400.])
# Transfer starts higher, reaches 3000 at x=200; the baseline only at x=400.
Y_T = jnp.array([1000., 2000., 3000., 3000., 3000.])
Y_B = jnp.array([0., 500., 1000., 2000., 3000.])


def test_hand_made_curves():
    m = metrics.transfer_metrics(X, Y_T, Y_B, threshold=3000., last=2)
    # Differences and means of two integers below 2**24, and x values gathered: no rounding.
    tol.exact(m.jumpstart, 1000.)
    # Trapezoids by hand: transfer 150k+250k+300k+300k, base 25k+75k+150k+250k. The code
    # against a closed form: 4 trapezoids of 3 roundings each (a sum, two products), summed.
    tol.same_math(m.total_reward_transfer, 1_000_000., terms=4 * 3)
    tol.same_math(m.total_reward_base, 500_000., terms=4 * 3)
    # (a_t - a_b) / a_b of those areas: 2 more roundings (a fast-math division 2 more).
    tol.same_math(m.transfer_ratio, 1.0, terms=2 * 4 * 3 + 4)
    tol.exact(m.asymptotic_transfer, 3000.)
    tol.exact(m.asymptotic_base, 2500.)
    tol.exact(m.asymptotic_gain, 500.)
    tol.exact(m.threshold_transfer, 200.)
    tol.exact(m.threshold_base, 400.)


def test_never_reaching_threshold_is_inf_and_negative_transfer_is_negative():
    assert np.isinf(float(metrics.samples_to_threshold(X, Y_B, 5000.)))
    # Two areas of 4 trapezoids (3 roundings each), then a difference and a division.
    tol.same_math(metrics.transfer_ratio(X, Y_B, Y_T), -0.5, terms=2 * 4 * 3 + 4)
    tol.exact(metrics.jumpstart(Y_B, Y_T), -1000.)


def test_area_matches_numpy_trapezoid_and_vmaps_under_jit():
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(0, 10, size=(4, 7)), axis=1).astype(np.float32)
    y = rng.uniform(0, 5, size=(4, 7)).astype(np.float32)
    got = jax.jit(jax.vmap(metrics.area_under_curve))(x, y)
    want = [np.trapezoid(y[i], x[i]) for i in range(4)]
    # The library against NumPy: 6 positive trapezoids of 3 roundings each, summed.
    tol.same_math(got, np.asarray(want), terms=6 * 3)
    batched = jax.jit(jax.vmap(lambda a, b: metrics.transfer_metrics(X, a, b, 3000.)))(
        jnp.stack([Y_T, Y_B]), jnp.stack([Y_B, Y_T]))
    assert batched.jumpstart.shape == (2,)
    # As in the tests above: two areas of 4 trapezoids, a difference and a division.
    tol.same_math(batched.transfer_ratio, np.array([1.0, -0.5]), terms=2 * 4 * 3 + 4)


def test_bad_last_raises():
    with pytest.raises(ValueError, match="last"):
        metrics.asymptotic_performance(Y_T, last=0)
