"""Tests of nearest-code pairing, atom alignment and the sparse-coded Mapping factory."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rbmtransfer.baselines.sparse_mapping import (
    SparseMappingState,
    align_atoms,
    nearest_code_pairs,
    sparse_coded_mapping,
)
from rbmtransfer.mapping import Mapping


def test_nearest_code_pairs_on_a_hand_built_case():
    target = jnp.array([[0.0, 0.0, 0.0],
                        [1.0, 0.0, 0.0],
                        [0.0, 2.0, 0.0],
                        [0.0, 0.0, -3.0]])
    source = jnp.array([[0.9, 0.1, 0.0],     # -> 1
                        [0.0, 0.0, -2.0],    # -> 3 (distance 1 vs 2 to the origin)
                        [0.1, 0.1, 0.1],     # -> 0
                        [0.0, 1.2, 0.0],     # -> 2 (0.8 vs 1.2 to the origin)
                        [0.0, 0.0, -1.4],    # -> 0 (1.4 vs 1.6 to index 3)
                        [5.0, 5.0, 5.0]])    # -> 2 (the closest of the far ones)
    want = [1, 3, 0, 2, 0, 2]
    for chunk in (1, 4, 6, 1024):            # chunks that do and do not divide m
        assert nearest_code_pairs(source, target, chunk).tolist() == want


def test_nearest_code_pairs_matches_brute_force_under_jit():
    rng = np.random.default_rng(0)
    source = jnp.asarray(rng.normal(size=(37, 5)), jnp.float32)
    target = jnp.asarray(rng.normal(size=(23, 5)), jnp.float32)
    got = jax.jit(nearest_code_pairs, static_argnums=2)(source, target, 8)
    dist = np.linalg.norm(np.asarray(source)[:, None] - np.asarray(target)[None], axis=-1)
    assert got.dtype == jnp.int32
    np.testing.assert_array_equal(got, dist.argmin(1))


def test_align_atoms_orders_by_usage_and_keeps_reconstructions():
    dictionary = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3)), jnp.float32)
    codes = jnp.array([[0.0, -1.0, 0.2, 3.0],
                       [0.1, -1.0, 0.0, 2.0],
                       [0.0, -0.5, 0.0, 0.0]])
    d, c = align_atoms(dictionary, codes)
    np.testing.assert_allclose(c @ d, codes @ dictionary, atol=1e-6)
    usage = np.abs(np.asarray(c)).mean(0)
    assert np.all(np.diff(usage) <= 0)
    assert np.all(np.asarray(c).mean(0) >= 0)
    np.testing.assert_allclose(d[1], -dictionary[1], atol=1e-7)    # atom 1 flipped, 2nd used


SMALL = dict(n_atoms=6, n_inducing=16, n_dict_iter=10, n_code_iter=20, n_gp_steps=10)


def _tasks(seed, m=200, n=120):
    """Source triplets `[m, 5]` near zero, target triplets `[n, 9]` around 100 with scale 10."""
    rng = np.random.default_rng(seed)
    source = rng.normal(size=(m, 5)).astype(np.float32)
    target = (100.0 + 10.0 * rng.normal(size=(n, 9))).astype(np.float32)
    return source, target


KEYS = (0, 5)


MAPPING = sparse_coded_mapping(**SMALL)
# One compile serves every test here: fit is only called through this jitted vmap over seeds,
# as the experiments call it (the eager path is exercised by the factory's doctest).
_FIT_SEEDS = jax.jit(jax.vmap(MAPPING.fit, in_axes=(0, None, None)))


def _fit_seeds(source, target):
    return _FIT_SEEDS(jnp.stack([jax.random.key(k) for k in KEYS]), source, target)


@pytest.fixture(scope="module")
def fitted():
    source, target = _tasks(0)
    return MAPPING, source, target, _fit_seeds(source, target)


def test_fit_and_apply_shapes_and_units(fitted):
    mapping, source, target, batched = fitted
    state = jax.tree.map(lambda a: a[0], batched)
    assert isinstance(mapping, Mapping) and mapping.name == "sparse-coding"
    assert isinstance(state, SparseMappingState)
    assert state.source_dictionary.shape == (6, 5) and state.target_dictionary.shape == (6, 9)
    assert state.pairs.shape == (200,) and state.pairs.dtype == jnp.int32
    assert int(state.pairs.min()) >= 0 and int(state.pairs.max()) < 120
    out = mapping.apply(jax.random.key(1), state, source[:7])
    assert out.shape == (7, 9) and bool(jnp.all(jnp.isfinite(out)))
    # Outputs come back in target physical units (around 100, not around 0) ...
    assert 80.0 < float(out.mean()) < 120.0
    # ... and the GP reproduces its training pairs better than the target mean does.
    fit_err = jnp.mean((mapping.apply(None, state, source) - target[state.pairs]) ** 2)
    mean_err = jnp.mean((target[state.pairs] - target.mean(0)) ** 2)
    assert float(fit_err) < float(mean_err)
    # apply also maps a batch of seeds' states under the caller's vmap.
    both = jax.vmap(mapping.apply, in_axes=(None, 0, None))(None, batched, source[:3])
    assert both.shape == (2, 3, 9)
    np.testing.assert_allclose(both[0], out[:3], rtol=1e-5, atol=1e-4)


def test_fit_is_deterministic_per_key(fitted):
    mapping, source, target, batched = fitted
    again = _fit_seeds(source, target)
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(batched)):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(batched.target_dictionary[0], batched.target_dictionary[1])
    assert not np.array_equal(batched.pairs[0], batched.pairs[1])


def test_bad_input_gives_value_errors(fitted):
    mapping, source, target, batched = fitted
    state = jax.tree.map(lambda a: a[0], batched)
    with pytest.raises(ValueError, match="source"):
        mapping.apply(None, state, source[:, :4])
    with pytest.raises(ValueError, match="source"):
        mapping.fit(jax.random.key(0), source[:10], target)         # fewer rows than n_inducing
    bad = target.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="target"):
        mapping.fit(jax.random.key(0), source, bad)
    with pytest.raises(ValueError, match="align"):
        sparse_coded_mapping(align="hungarian")
    with pytest.raises(ValueError, match="n_atoms"):
        sparse_coded_mapping(n_atoms=0)
    with pytest.raises(ValueError, match="n_gp_steps"):
        sparse_coded_mapping(n_gp_steps=-1)
