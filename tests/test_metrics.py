"""Taylor & Stone transfer metrics on hand-made learning curves."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rbmtransfer import metrics

X = jnp.array([0., 100., 200., 300., 400.])
# Transfer starts higher, reaches 3000 at x=200; the baseline only at x=400.
Y_T = jnp.array([1000., 2000., 3000., 3000., 3000.])
Y_B = jnp.array([0., 500., 1000., 2000., 3000.])


def test_hand_made_curves():
    m = metrics.transfer_metrics(X, Y_T, Y_B, threshold=3000., last=2)
    assert float(m.jumpstart) == 1000.
    # Trapezoids by hand: transfer 150k+250k+300k+300k, base 25k+75k+150k+250k.
    assert float(m.total_reward_transfer) == pytest.approx(1_000_000.)
    assert float(m.total_reward_base) == pytest.approx(500_000.)
    assert float(m.transfer_ratio) == pytest.approx(1.0)
    assert float(m.asymptotic_transfer) == 3000.
    assert float(m.asymptotic_base) == 2500.
    assert float(m.asymptotic_gain) == 500.
    assert float(m.threshold_transfer) == 200.
    assert float(m.threshold_base) == 400.


def test_never_reaching_threshold_is_inf_and_negative_transfer_is_negative():
    assert np.isinf(float(metrics.samples_to_threshold(X, Y_B, 5000.)))
    assert float(metrics.transfer_ratio(X, Y_B, Y_T)) == pytest.approx(-0.5)
    assert float(metrics.jumpstart(Y_B, Y_T)) == -1000.


def test_area_matches_numpy_trapezoid_and_vmaps_under_jit():
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(0, 10, size=(4, 7)), axis=1).astype(np.float32)
    y = rng.uniform(0, 5, size=(4, 7)).astype(np.float32)
    got = jax.jit(jax.vmap(metrics.area_under_curve))(x, y)
    want = [np.trapezoid(y[i], x[i]) for i in range(4)]
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5)
    batched = jax.jit(jax.vmap(lambda a, b: metrics.transfer_metrics(X, a, b, 3000.)))(
        jnp.stack([Y_T, Y_B]), jnp.stack([Y_B, Y_T]))
    assert batched.jumpstart.shape == (2,)
    np.testing.assert_allclose(np.asarray(batched.transfer_ratio), [1.0, -0.5], rtol=1e-6)


def test_bad_last_raises():
    with pytest.raises(ValueError, match="last"):
        metrics.asymptotic_performance(Y_T, last=0)
