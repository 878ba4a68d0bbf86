"""Tests of the three-way RBMs, Gibbs chains, standardiser and the Parallel CD trainer."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rbmtransfer import _prng, rbm
from rbmtransfer.rbm import ftrrbm, gibbs, standardise, trrbm
from rbmtransfer.rbm.parallel_cd import _train_jit

NS, NT, NH, NF = 3, 4, 5, 6


def _rand_params(key, model, learned_var=True):
    """Random parameters with non-zero biases and (optionally) non-unit variances.

    Drawn with NumPy (seeded from `key`): eager jax.random calls compile op by op, which cost
    seconds per test on the shared CPU.
    """
    seed = int(jax.random.key_data(key).sum()) % (2 ** 32)
    rng = np.random.default_rng(seed)
    shapes = jax.eval_shape(lambda k: model.init(k, NS, NT, NH, NF) if model is ftrrbm
                            else model.init(k, NS, NT, NH), key)
    out = []
    for f, x in zip(shapes._fields, shapes):
        if len(x.shape) >= 2 or learned_var or not f.endswith("log_var"):
            out.append(jnp.asarray(0.5 * rng.standard_normal(x.shape), jnp.float32))
        else:
            out.append(jnp.zeros(x.shape, jnp.float32))
    return type(shapes)(*out)


def _state(key):
    rng = np.random.default_rng(int(jax.random.key_data(key).sum()) % (2 ** 32))
    return (jnp.asarray(rng.standard_normal(NS), jnp.float32),
            jnp.asarray(rng.random(NH) < 0.5, jnp.float32),
            jnp.asarray(rng.standard_normal(NT), jnp.float32))


@pytest.mark.parametrize("model", [trrbm, ftrrbm])
def test_hidden_conditional_is_sigmoid_of_energy_difference(model, key):
    p = _rand_params(key, model)
    vs, h, vt = _state(jax.random.key(7))

    @jax.jit
    def both(p, vs, h, vt):
        energy = jax.vmap(model.energy, (None, None, 0, None))
        eye = jnp.eye(NH, dtype=bool)
        e0 = energy(p, vs, jnp.where(eye, 0.0, h[None]), vt)  # row j: h with h_j = 0
        e1 = energy(p, vs, jnp.where(eye, 1.0, h[None]), vt)
        return model.hidden_probs(p, vs, vt), jax.nn.sigmoid(e0 - e1)

    probs, want = both(p, vs, h, vt)
    np.testing.assert_allclose(probs, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("model", [trrbm, ftrrbm])
def test_gaussian_means_minimise_energy(model, key):
    p = _rand_params(key, model)
    vs, h, vt = _state(jax.random.key(8))

    @jax.jit
    def check(p, vs, h, vt):
        ms, mt = model.source_mean(p, vt, h), model.target_mean(p, vs, h)
        return (jax.grad(model.energy, argnums=1)(p, ms, h, vt),
                jax.grad(model.energy, argnums=3)(p, vs, h, mt),
                model.energy(p, ms + 0.1, h, vt) - model.energy(p, ms, h, vt))

    g_s, g_t, rise = check(p, vs, h, vt)
    np.testing.assert_allclose(g_s, 0.0, atol=1e-5)
    np.testing.assert_allclose(g_t, 0.0, atol=1e-5)
    # And they are minima (the energy is convex quadratic in each visible layer).
    assert rise > 0


def test_factored_equals_full(key):
    p = _rand_params(key, ftrrbm)
    vs, h, vt = _state(jax.random.key(9))

    @jax.jit  # one compile for all the comparisons (eager calls compile op by op)
    def both(p, vs, h, vt):
        q = ftrrbm.to_full(p)
        out = {}
        for name, mod, prm in (("f", ftrrbm, p), ("t", trrbm, q)):
            out[name] = (mod.energy(prm, vs, h, vt), mod.free_energy(prm, vs, vt),
                         mod.hidden_probs(prm, vs, vt), mod.source_mean(prm, vt, h),
                         mod.target_mean(prm, vs, h),
                         [jax.grad(mod.energy, arg)(prm, vs, h, vt) for arg in (1, 2, 3)],
                         jax.grad(mod.energy)(prm, vs, h, vt))
        return out

    out = both(p, vs, h, vt)
    (fe, ff, fp, fsm, ftm, fgs, gp), (te, tf, tp, tsm, ttm, tgs, gq) = out["f"], out["t"]
    np.testing.assert_allclose(fe, te, rtol=1e-5)
    np.testing.assert_allclose(ff, tf, rtol=1e-5)
    np.testing.assert_allclose(fp, tp, rtol=1e-5)
    np.testing.assert_allclose(fsm, tsm, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ftm, ttm, rtol=1e-5, atol=1e-6)
    # Gradients w.r.t. the states agree...
    for a, b in zip(fgs, tgs):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # ... and the factor gradients are the full gradient pulled back through W = Ws Wh Wt.
    np.testing.assert_allclose(
        gp.source_factors,
        np.einsum("ijk,fj,fk->fi", gq.weights, p.hidden_factors, p.target_factors), rtol=1e-4,
        atol=1e-6)
    for f in ("source_bias", "target_bias", "hidden_bias", "source_log_var", "target_log_var"):
        np.testing.assert_allclose(getattr(gp, f), getattr(gq, f), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("model", [trrbm, ftrrbm])
def test_free_energy_is_log_sum_exp_over_hidden_states(model, key):
    p = _rand_params(key, model)
    vs, _, vt = _state(jax.random.key(10))
    hs = jnp.array(list(itertools.product([0.0, 1.0], repeat=NH)))
    energies = jax.vmap(model.energy, (None, None, 0, None))(p, vs, hs, vt)
    np.testing.assert_allclose(jax.jit(model.free_energy)(p, vs, vt),
                               -jax.nn.logsumexp(-energies), rtol=1e-5)


def test_conditionals_reject_wrong_shapes(key):
    p = ftrrbm.init(key, NS, NT, NH, NF)
    with pytest.raises(AssertionError):
        ftrrbm.hidden_probs(p, jnp.zeros(NS + 1), jnp.zeros(NT))
    with pytest.raises(AssertionError):
        trrbm.target_mean(trrbm.init(key, NS, NT, NH), jnp.zeros(NS), jnp.zeros(NH + 2))


def test_cd_gradient_matches_paper_update_rules(key):
    """jax.grad of the CD objective equals the paper's hand-written FTrRBM statistics."""
    p = _rand_params(key, ftrrbm, learned_var=False)
    k1, k2, k3 = jax.random.split(jax.random.key(11), 3)
    vs0, vt0 = jax.random.normal(k1, (16, NS)), jax.random.normal(k2, (16, NT))

    @jax.jit
    def cd(p):
        chain = gibbs.run_chains(k3, ftrrbm, p, vs0, vt0, 2)
        g = jax.grad(lambda q: rbm.cd_loss(ftrrbm, q, vs0, vt0, chain))(p)
        return chain, g, jax.vmap(ftrrbm.hidden_probs, (None, 0, 0))(p, vs0, vt0)

    chain, g, h0 = cd(p)

    def stat(vs, h, vt):  # <xs_i (Wh h)_f (Wt xt)_f>, sigma = 1
        fs, fh, ft = vs @ p.source_factors.T, h @ p.hidden_factors.T, vt @ p.target_factors.T
        return (jnp.einsum("nf,nf,ni->fi", fh, ft, vs) / len(vs),
                jnp.einsum("nf,nf,nj->fj", fs, ft, h) / len(vs),
                jnp.einsum("nf,nf,nk->fk", fs, fh, vt) / len(vs))

    pos, neg = stat(vs0, h0, vt0), stat(chain.vs, chain.h_probs, chain.vt)
    for got, a, b in zip((g.source_factors, g.hidden_factors, g.target_factors), pos, neg):
        np.testing.assert_allclose(-got, a - b, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(-g.hidden_bias, h0.mean(0) - chain.h_probs.mean(0), rtol=1e-4,
                               atol=1e-6)
    # d/da of (v-a)^2/2 averaged: -(<vs>_0 - <vs>_k) + (a - a) => update <vs>_0 - <vs>_k.
    np.testing.assert_allclose(-g.source_bias, vs0.mean(0) - chain.vs.mean(0), rtol=1e-4,
                               atol=1e-6)


@pytest.mark.parametrize("model", [trrbm, ftrrbm])
def test_closed_form_cd_gradient_equals_autodiff(model, key):
    """The models' `cd_gradient` (the trainer's fast path) equals jax.grad of `cd_loss`,
    learned variances included, with log-variances inside and on the clamp bounds."""
    p = _rand_params(key, model)
    p = p._replace(source_log_var=jnp.array([0.3, -4.0, 2.0]))  # NS = 3: inside, both bounds
    k1, k2, k3 = jax.random.split(jax.random.key(14), 3)
    vs0, vt0 = jax.random.normal(k1, (16, NS)), jax.random.normal(k2, (16, NT))

    @jax.jit
    def both(p):
        chain = gibbs.run_chains(k3, model, p, vs0, vt0, 2)
        auto = jax.grad(lambda q: rbm.cd_loss(model, q, vs0, vt0, chain))(p)
        h0 = jax.vmap(model.hidden_probs, (None, 0, 0))(p, vs0, vt0)
        return auto, model.cd_gradient(p, vs0, h0, vt0, chain.vs, chain.h_probs, chain.vt)

    auto, closed = both(p)
    # The log-variance gradients are small differences of terms as large as the weight
    # gradients (float32 rounding), hence an absolute tolerance on the largest gradient's scale.
    scale = max(float(np.abs(a).max()) for a in auto)
    for f, a, b in zip(p._fields, auto, closed):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5 * scale, err_msg=f)


def test_trainer_step_is_sgd_on_cd_gradient_with_fresh_pairing_each_epoch(key):
    """Reproduces two epochs by hand from the documented key schedule."""
    m, n, batch = 12, 8, 4
    k1, k2 = jax.random.split(jax.random.key(12))
    src, tgt = jax.random.normal(k1, (m, NS)), jax.random.normal(k2, (n, NT))
    p0 = ftrrbm.init(key, NS, NT, NH, NF)
    lr = 0.05
    cfg = rbm.TrainConfig(batch_size=batch, max_epochs=2, patience=10, k=1, recon_clip=None,
                          optimizer=optax.sgd(lr))
    train_key = jax.random.key(13)
    _, hist = rbm.train(train_key, ftrrbm, p0, src, tgt, cfg)
    # By hand (one jitted learning step, applied batch by batch).
    @jax.jit
    def step(p, noise, vs0, vt0):
        chain = gibbs.run_chains_with_noise(noise, ftrrbm, p, vs0, vt0)
        g = jax.grad(lambda q: rbm.cd_loss(ftrrbm, q, vs0, vt0, chain))(p)
        g = g._replace(source_log_var=0 * g.source_log_var, target_log_var=0 * g.target_log_var)
        err = jnp.mean(jnp.sum((vs0 - chain.vs) ** 2, -1) + jnp.sum((vt0 - chain.vt) ** 2, -1))
        return jax.tree.map(lambda x, d: x - lr * d, p, g), err

    p, k_ep, pairings, recons = p0, train_key, [], []
    for _ in range(2):
        k_ep, k_pair, k_chain = jax.random.split(k_ep, 3)
        idx_s, idx_t = rbm.epoch_pairs(k_pair, m, n)
        pairings.append((np.asarray(idx_s), np.asarray(idx_t)))
        shape = (1, batch, NH)  # one batch's uniforms: k = 1 step of `batch` chains
        words = _prng.bits(k_chain, (m // batch, gibbs.n_words16(shape)))
        errs = []
        for b in range(m // batch):
            sl = slice(b * batch, (b + 1) * batch)
            noise = gibbs.words_to_uniform16(words[b], shape)
            p, err = step(p, noise, src[idx_s[sl]], tgt[idx_t[sl]])
            errs.append(err)
        recons.append(np.mean(errs))
    np.testing.assert_allclose(hist.recon_error, recons, rtol=1e-4)
    # The pairing was re-drawn: epoch 0 and epoch 1 pair the rows differently.
    assert not np.array_equal(np.stack(pairings[0]), np.stack(pairings[1]))
    for idx_s, idx_t in pairings:  # every source row once, target rows evenly
        assert sorted(idx_s) == list(range(m))
        assert np.bincount(idx_t, minlength=n).max() - np.bincount(idx_t, minlength=n).min() <= 1


def test_paired_pairing_keeps_rows_together(key):
    s, t = rbm.epoch_pairs(key, 7, 7, paired=True)
    np.testing.assert_array_equal(s, t)


def _paper_size_data(seed=0):
    rng = np.random.default_rng(seed)

    def triplets(m, d):
        s, a = rng.uniform(-1, 1, (m, d)), rng.uniform(-1, 1, (m, 1))
        s2 = s + 0.1 * np.tanh(s @ rng.normal(size=(d, d))) + 0.1 * a
        return np.concatenate([s, a, s2], 1).astype(np.float32)

    return triplets(3000, 2), triplets(2000, 4)


SMALL = rbm.TrainConfig(batch_size=50, max_epochs=2)  # one compiled shape for the small fits


def test_same_key_same_result_and_other_key_differs(key):
    src, tgt = _paper_size_data()
    src, tgt = src[:200], tgt[:200]
    a = rbm.fit(jax.random.key(1), ftrrbm, src, tgt, 8, 4, SMALL)
    b = rbm.fit(jax.random.key(1), ftrrbm, src, tgt, 8, 4, SMALL)
    c = rbm.fit(jax.random.key(2), ftrrbm, src, tgt, 8, 4, SMALL)
    jax.tree.map(np.testing.assert_array_equal, a, b)
    assert not np.allclose(a.params.source_factors, c.params.source_factors)


def test_paper_size_training_lowers_reconstruction_error_and_stays_finite():
    src, tgt = _paper_size_data()
    cfg = rbm.TrainConfig(max_epochs=20, patience=20)
    st = rbm.fit(jax.random.key(3), ftrrbm, src, tgt, 80, 25, cfg)
    r = np.asarray(st.history.recon_error)
    assert int(st.history.epochs_run) == 20 and bool(st.history.finite)
    assert r[-1] < 0.8 * r[0]
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(st.params))


def test_paired_mode_learns_a_linear_map():
    rng = np.random.default_rng(4)
    a_map = rng.normal(size=(5, 9)).astype(np.float32)
    x = rng.normal(size=(500, 5)).astype(np.float32)
    y = x @ a_map + 3.0 + 0.05 * rng.normal(size=(500, 9)).astype(np.float32)
    x_new = rng.normal(size=(200, 5)).astype(np.float32)
    y_new = x_new @ a_map + 3.0
    mapping = rbm.rbm_mapping(ftrrbm, 40, 25, rbm.TrainConfig(paired=True, batch_size=50,
                                                               max_epochs=150), k=10)
    state = mapping.fit(jax.random.key(5), x, y)
    pred = jax.jit(mapping.apply)(jax.random.key(6), state, x_new)
    err = float(np.mean((np.asarray(pred) - y_new) ** 2))
    base = float(np.mean((y.mean(0) - y_new) ** 2))
    assert err < 0.4 * base, (err, base)


def test_map_source_to_target_jit_vmap_and_units(key):
    src, tgt = _paper_size_data()
    src, tgt = src[:200], tgt[:200] * 10.0 + 100.0  # target in its own (large) units
    mapping = rbm.rbm_mapping(ftrrbm, 8, 4, SMALL)
    keys = jax.random.split(key, 3)
    states = jax.jit(jax.vmap(mapping.fit, (0, None, None)))(keys, src, tgt)
    assert states.params.source_factors.shape == (3, 4, 5)
    out = jax.jit(jax.vmap(mapping.apply, (0, 0, None)))(keys, states, src[:7])
    assert out.shape == (3, 7, 9)
    assert np.all(np.isfinite(out))
    assert abs(float(jnp.mean(out)) - float(np.mean(tgt))) < 5.0  # in target units, not z-scores
    # One seed under vmap equals the same seed alone.
    one = rbm.fit(keys[0], ftrrbm, src, tgt, 8, 4, SMALL)
    np.testing.assert_allclose(one.params.source_factors, states.params.source_factors[0],
                               rtol=1e-5, atol=1e-6)


def test_standardiser_round_trip():
    x = np.random.default_rng(0).normal(3.0, 2.0, (50, 4)).astype(np.float32)
    s = standardise.fit(x)
    z = standardise.transform(s, x)
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z.std(0), 1.0, atol=1e-4)
    np.testing.assert_allclose(standardise.inverse(s, z), x, rtol=1e-5)


def test_bad_input_raises_value_error(key):
    p = ftrrbm.init(key, 5, 9, 8, 4)
    good_s, good_t = np.zeros((10, 5), np.float32), np.zeros((10, 9), np.float32)
    with pytest.raises(ValueError, match="source"):
        rbm.train(key, ftrrbm, p, np.zeros(5), good_t)
    with pytest.raises(ValueError, match="match the model"):
        rbm.train(key, ftrrbm, p, np.zeros((10, 6)), good_t)
    with pytest.raises(ValueError, match="finite"):
        rbm.train(key, ftrrbm, p, good_s.copy() * np.nan, good_t)
    with pytest.raises(ValueError, match="batch_size"):
        rbm.train(key, ftrrbm, p, good_s, good_t, rbm.TrainConfig(batch_size=0))
    with pytest.raises(ValueError, match="paired"):
        rbm.train(key, ftrrbm, p, good_s, good_t[:5], rbm.TrainConfig(paired=True))
    with pytest.raises(ValueError, match="n_hidden"):
        rbm.fit(key, ftrrbm, good_s, good_t, 0, 4)


def test_divergence_raises_naming_epoch_and_never_returns_nan(key):
    src, tgt = _paper_size_data()
    src, tgt = standardise.transform(standardise.fit(src), src)[:400], tgt[:400]
    p = ftrrbm.init(key, 5, 9, 16, 8, factor_std=1.0)
    cfg = rbm.TrainConfig(learning_rate=10.0, recon_clip=None, max_grad_norm=None,
                          max_epochs=50)
    with pytest.raises(ValueError, match=r"epoch \d+.*lower config.learning_rate"):
        rbm.train(key, ftrrbm, p, src, tgt, cfg)
    # The wrapper's own jitted core (already compiled above): the core keeps finite params.
    params, hist = _train_jit(key, ftrrbm, p, jnp.asarray(src), jnp.asarray(tgt), cfg)
    assert not bool(hist.finite)
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(params))
    # What a jitted or swept fit leaves for the caller to check: the public helper raises.
    state = rbm.TrainedMapping(params, standardise.fit(src), standardise.fit(tgt), hist)
    with pytest.raises(ValueError, match=r"training diverged: .* epoch \d+; lower config"):
        rbm.raise_if_diverged(state, cfg)
    ok = hist._replace(finite=np.bool_(True))
    rbm.raise_if_diverged(ok)
    swept = jax.tree.map(lambda *xs: np.stack(xs), ok, hist, hist)
    with pytest.raises(ValueError, match=r"epoch \d+ \(seed index 1\)"):
        rbm.raise_if_diverged(swept)
    with pytest.raises(ValueError, match="needs concrete values"):
        jax.jit(rbm.raise_if_diverged)(hist)
    with pytest.raises(ValueError, match="TrainedMapping or a History"):
        rbm.raise_if_diverged(params)


def test_transfer_checks_pass_valid_input_unchanged_under_jit(key):
    # The host checks of map_source_to_target let every valid form through: bare params and a
    # TrainedMapping with identity scalers agree, vt_init = the mean equals the default start,
    # and a legacy uint32[2] key is a key.
    p = ftrrbm.init(key, 5, 9, 8, 4)
    st = rbm.TrainedMapping(p, rbm.standardise.identity(5), rbm.standardise.identity(9))
    x = np.random.default_rng(0).normal(size=(6, 5)).astype(np.float32)
    transfer = jax.jit(rbm.map_source_to_target, static_argnums=(1, 4))
    bare, wrapped = transfer(key, ftrrbm, p, x, 3), transfer(key, ftrrbm, st, x, 3)
    np.testing.assert_allclose(bare, wrapped, rtol=1e-6, atol=1e-6)
    started = transfer(key, ftrrbm, st, x, 3, np.zeros((6, 9), np.float32))
    np.testing.assert_allclose(started, wrapped, rtol=1e-6, atol=1e-6)
    legacy = transfer(jax.random.PRNGKey(0), ftrrbm, p, x, 3)
    assert legacy.shape == (6, 9) and np.all(np.isfinite(legacy))
