"""Tests of the three-way RBMs, Gibbs chains, standardiser and the Parallel CD trainer."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import tolerance as tol

from rbmtransfer import _prng, rbm
from rbmtransfer.rbm import _gaussian, ftrrbm, gibbs, standardise, trrbm
from rbmtransfer.rbm.parallel_cd import _train_jit

NS, NT, NH, NF = 3, 4, 5, 6
# The roundings of one energy: NS * NH * NT three-way terms (the full tensor's; the factored
# form's NF products of NS-, NH- and NT-term projections are fewer), NS + NT quadratic terms
# and NH bias terms.
E_TERMS = NS * NH * NT + NS + NT + NH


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


def _magnitudes(model, p, vs, h, vt):
    """The magnitudes of the terms that the energy and its conditionals sum (float64, from
    |weights| and |states|): the scale of their rounding, where the sums cancel.

    The factored model's projections sum terms bounded by those of the full tensor built from
    |factors|, so one tensor serves both models.
    """
    f64 = lambda x: np.asarray(x, np.float64)  # noqa: E731
    if model is ftrrbm:
        w = np.einsum("fi,fj,fk->ijk", *(np.abs(f64(x)) for x in
                                         (p.source_factors, p.hidden_factors, p.target_factors)))
    else:
        w = np.abs(f64(p.weights))
    clip = lambda lv: np.clip(f64(lv), _gaussian.LOG_VAR_MIN, _gaussian.LOG_VAR_MAX)  # noqa: E731
    ss, st = np.exp(0.5 * clip(p.source_log_var)), np.exp(0.5 * clip(p.target_log_var))
    vs, h, vt = f64(vs), np.abs(f64(h)), f64(vt)
    a, c, b = f64(p.source_bias), f64(p.target_bias), np.abs(f64(p.hidden_bias))
    xs, xt = np.abs(vs) / ss, np.abs(vt) / st
    quad_s, quad_t = 0.5 * (vs - a) ** 2 / ss ** 2, 0.5 * (vt - c) ** 2 / st ** 2
    inter_s = np.einsum("ijk,j,k->i", w, h, xt)  # the interaction's sums, per source unit
    inter_t = np.einsum("ijk,i,j->k", w, xs, h)
    hidden = b + np.einsum("ijk,i,k->j", w, xs, xt)
    return dict(
        energy=quad_s.sum() + quad_t.sum() + b @ h + np.einsum("ijk,i,j,k->", w, xs, h, xt),
        free_energy=quad_s.sum() + quad_t.sum() + np.sum(hidden + np.log(2.0)),
        hidden=hidden,
        source_mean=np.abs(a) + ss * inter_s, target_mean=np.abs(c) + st * inter_t,
        # dE/dvs = (vs - a) / ss^2 - inter_s / ss (cancelling at the conditional mean)
        d_vs=np.abs(vs - a) / ss ** 2 + inter_s / ss, d_vt=np.abs(vt - c) / st ** 2 + inter_t / st,
        # dE/dlog ss^2 = -(vs - a)^2 / (2 ss^2) + xs inter_s / 2
        d_source_log_var=quad_s + 0.5 * xs * inter_s, d_target_log_var=quad_t + 0.5 * xt * inter_t)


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
    # e0 - e1 cancels all of two energies but hidden unit j's input: two energies' rounding,
    # at the scale of an energy's terms (every h_j = 1 bounds both rows); the sigmoid's slope
    # is below 1.
    scale = _magnitudes(model, p, vs, np.ones(NH), vt)["energy"]
    tol.same_math(probs, want, terms=2 * E_TERMS, scale=scale)


@pytest.mark.parametrize("model", [trrbm, ftrrbm])
def test_gaussian_means_minimise_energy(model, key):
    p = _rand_params(key, model)
    vs, h, vt = _state(jax.random.key(8))

    @jax.jit
    def check(p, vs, h, vt):
        ms, mt = model.source_mean(p, vt, h), model.target_mean(p, vs, h)
        return (jax.grad(model.energy, argnums=1)(p, ms, h, vt),
                jax.grad(model.energy, argnums=3)(p, vs, h, mt),
                model.energy(p, ms + 0.1, h, vt) - model.energy(p, ms, h, vt), ms)

    g_s, g_t, rise, ms = check(p, vs, h, vt)
    # The gradient at the mean is the closed form 0: the mean's NH * NT (NS * NH) interaction
    # terms, then the gradient's same sum, cancelling at the scale of those terms.
    tol.same_math(g_s, np.zeros(NS), terms=2 * NH * NT,
                  scale=_magnitudes(model, p, ms, h, vt)["d_vs"].max())
    tol.same_math(g_t, np.zeros(NT), terms=2 * NS * NH,
                  scale=_magnitudes(model, p, vs, h, vt)["d_vt"].max())
    # And they are minima (the energy is convex quadratic in each visible layer): the rise
    # exceeds the rounding of the two energies it differences.
    assert rise > 2 * tol.rounding_rtol(E_TERMS) * _magnitudes(model, p, ms + 0.1, h, vt)["energy"]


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
    # Two programs of the same math: the full side first sums W's NF factor products, then
    # each quantity's own sum (its terms' magnitudes from `_magnitudes`, as the random-signed
    # sums cancel).
    mag = _magnitudes(ftrrbm, p, vs, h, vt)
    tol.same_math(fe, te, terms=NF + E_TERMS, scale=mag["energy"])
    # The hidden inputs' NS * NT terms, their softplus summed over NH units, the quadratics.
    tol.same_math(ff, tf, terms=NF + NS * NT + NH + NS + NT, scale=mag["free_energy"])
    # The hidden inputs' NS * NT terms; the sigmoid's slope is at most 1/4.
    tol.same_math(fp, tp, terms=NF + NS * NT, scale=0.25 * mag["hidden"].max())
    tol.same_math(fsm, tsm, terms=NF + NH * NT, scale=mag["source_mean"].max())
    tol.same_math(ftm, ttm, terms=NF + NS * NH, scale=mag["target_mean"].max())
    # Gradients w.r.t. the states agree...
    for g_f, g_t, terms, scale in zip(fgs, tgs, (NF + NH * NT, NF + NS * NT, NF + NS * NH),
                                      (mag["d_vs"], mag["hidden"], mag["d_vt"])):
        tol.same_math(g_f, g_t, terms=terms, scale=scale.max())
    # ... and the factor gradients are the full gradient pulled back through W = Ws Wh Wt:
    # dE/dW's products, then the pull-back's NH * NT-term sum (the factored side sums NH- and
    # NT-term projections).
    w_h, w_t = np.asarray(p.hidden_factors), np.asarray(p.target_factors)
    tol.same_math(gp.source_factors, np.einsum("ijk,fj,fk->fi", gq.weights, w_h, w_t),
                  terms=NH * NT + NH + NT,
                  scale=np.einsum("ijk,fj,fk->fi", np.abs(gq.weights), np.abs(w_h),
                                  np.abs(w_t)).max())
    # The biases' gradients are elementwise (no sum); the log-variances' add the interaction.
    for f, terms, scale in (("source_bias", 1, mag["d_vs"]), ("target_bias", 1, mag["d_vt"]),
                            ("hidden_bias", 1, np.ones(NH)),
                            ("source_log_var", NF + NH * NT, mag["d_source_log_var"]),
                            ("target_log_var", NF + NS * NH, mag["d_target_log_var"])):
        tol.same_math(getattr(gp, f), getattr(gq, f), terms=terms, scale=scale.max())


@pytest.mark.parametrize("model", [trrbm, ftrrbm])
def test_free_energy_is_log_sum_exp_over_hidden_states(model, key):
    p = _rand_params(key, model)
    vs, _, vt = _state(jax.random.key(10))
    hs = jnp.array(list(itertools.product([0.0, 1.0], repeat=NH)))
    energies = jax.vmap(model.energy, (None, None, 0, None))(p, vs, hs, vt)
    # Each of the 2^NH energies' roundings, then logsumexp's sum of 2^NH exponentials; the
    # analytic side sums fewer. An error in an energy moves the log-sum by at most as much.
    mag = _magnitudes(model, p, vs, np.ones(NH), vt)
    tol.same_math(jax.jit(model.free_energy)(p, vs, vt), -jax.nn.logsumexp(-energies),
                  terms=E_TERMS + 2 ** NH, scale=max(mag["energy"], mag["free_energy"]))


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
    # Each phase's statistic sums the batch's n = 16 rows of products of projections (at most
    # max(NS, NH, NT) terms); the two phases cancel in their difference, so the scale is the
    # statistics of the terms' magnitudes (the same sums over |factors| and |states|).
    n = len(vs0)
    terms = 2 * (n + max(NS, NH, NT))
    a_s, a_h, a_t = (np.abs(np.asarray(w)) for w in
                     (p.source_factors, p.hidden_factors, p.target_factors))

    def stat_abs(vs, h, vt):  # the statistics' sums over |factors| and |states|
        vs, h, vt = (np.abs(np.asarray(x)) for x in (vs, h, vt))
        fs, fh, ft = vs @ a_s.T, h @ a_h.T, vt @ a_t.T
        return (np.einsum("nf,nf,ni->fi", fh, ft, vs) / n,
                np.einsum("nf,nf,nj->fj", fs, ft, h) / n,
                np.einsum("nf,nf,nk->fk", fs, fh, vt) / n)

    mags = [a + b for a, b in zip(stat_abs(vs0, h0, vt0),
                                  stat_abs(chain.vs, chain.h_probs, chain.vt))]
    for got, a, b, mag in zip((g.source_factors, g.hidden_factors, g.target_factors), pos, neg,
                              mags):
        tol.same_math(-got, a - b, terms=terms, scale=float(mag.max()))
    h0, h_k = np.asarray(h0), np.asarray(chain.h_probs)
    tol.same_math(-g.hidden_bias, h0.mean(0) - h_k.mean(0), terms=2 * n,
                  scale=float((h0.mean(0) + h_k.mean(0)).max()))
    # d/da of (v-a)^2/2 averaged: -(<vs>_0 - <vs>_k) + (a - a) => update <vs>_0 - <vs>_k.
    vs0, vs_k, a = np.asarray(vs0), np.asarray(chain.vs), np.asarray(p.source_bias)[None]
    tol.same_math(-g.source_bias, vs0.mean(0) - vs_k.mean(0), terms=2 * n,
                  scale=float((np.abs(vs0 - a).mean(0) + np.abs(vs_k - a).mean(0)).max()))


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
        # Each phase's own gradient (the mean energy of its rows): the scale of the terms
        # that the CD gradient, their difference, cancels.
        energy = jax.vmap(model.energy, (None, 0, 0, 0))
        phases = [jax.grad(lambda q, v=v: jnp.mean(energy(q, *v)))(p)
                  for v in ((vs0, h0, vt0), (chain.vs, chain.h_probs, chain.vt))]
        return (auto, model.cd_gradient(p, vs0, h0, vt0, chain.vs, chain.h_probs, chain.vt),
                phases)

    auto, closed, phases = both(p)
    # Both sides sum the two phases' n = 16 rows (the closed form stacks them: 2n rows) of
    # products of the states and the hidden probabilities (each recomputed: NS * NT terms of
    # the hidden input); the log-variance gradients then sum the weight gradient times the
    # weights over the tensor's other axes (at most NH * NT terms). The log-variance
    # gradients are small differences of terms as large as the weight gradients, and each
    # gradient the difference of the phases': the scale is the largest phase gradient, over
    # all the parameters.
    n = vs0.shape[0]
    terms = 2 * n + NS * NT + NH * NT
    scale = max(float(np.abs(x).max()) for x in jax.tree.leaves(phases))
    tol.same_math(closed, auto, terms=terms, scale=scale)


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
        # The hidden sample h = (u < p(h | data)) is a choice: its uniforms' distance from the
        # probabilities they are compared with.
        margin = jnp.min(jnp.abs(noise[0] - jax.vmap(ftrrbm.hidden_probs, (None, 0, 0))(
            p, vs0, vt0)))
        return jax.tree.map(lambda x, d: x - lr * d, p, g), err, margin

    p, k_ep, pairings, recons, margins = p0, train_key, [], [], []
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
            p, err, margin = step(p, noise, src[idx_s[sl]], tgt[idx_t[sl]])
            errs.append(err)
            margins.append(float(margin))
        recons.append(np.mean(errs))
    # The trainer (closed-form gradient) against this replay (autodiff): two programs. A
    # learning step's longest chain: the gradient sums 2 x batch rows of products of
    # projections (NF + max(NS, NH, NT) terms); the Gibbs step's three conditionals
    # (NF + max(NS, NH, NT) each) and the error's NS + NT squares, batch rows and batches;
    # chained through the 2 epochs' m // batch learning steps each.
    proj = NF + max(NS, NH, NT)
    n_steps = 2 * (m // batch)
    terms = n_steps * (2 * batch + proj) + 3 * proj + NS + NT + batch + m // batch
    # The hidden samples agree only where each uniform is farther from its probability than
    # the probabilities' rounding (probabilities are at most 1).
    assert min(margins) > 2 * tol.rounding_rtol(terms), min(margins)
    tol.same_math(hist.recon_error, np.asarray(recons), terms=terms)
    # The pairing was re-drawn: epoch 0 and epoch 1 pair the rows differently.
    tol.differ(np.stack(pairings[0]), np.stack(pairings[1]))
    for idx_s, idx_t in pairings:  # every source row once, target rows evenly
        assert sorted(idx_s) == list(range(m))
        assert np.bincount(idx_t, minlength=n).max() - np.bincount(idx_t, minlength=n).min() <= 1


def test_paired_pairing_keeps_rows_together(key):
    s, t = rbm.epoch_pairs(key, 7, 7, paired=True)
    tol.exact(s, t)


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
    tol.same_program(a, b)
    tol.differ(a.params.source_factors, c.params.source_factors)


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
    # Two programs (vmapped and alone). The longest chain: the standardisers' means and
    # standard deviations over the n rows, then 2 epochs of n // batch learning steps, each a
    # gradient summing 2 x batch rows of products of projections (4 factors + at most 9
    # units) and the optimiser's global norm over every parameter.
    n, batch = src.shape[0], SMALL.batch_size
    n_params = sum(x.size for x in jax.tree.leaves(one.params))
    terms = 2 * n + SMALL.max_epochs * (n // batch) * (2 * batch + 4 + 9 + n_params)
    tol.same_math(one.params.source_factors, states.params.source_factors[0], terms=terms)


def test_standardiser_round_trip():
    x = np.random.default_rng(0).normal(3.0, 2.0, (50, 4)).astype(np.float32)
    s = standardise.fit(x)
    z = standardise.transform(s, x)
    n = x.shape[0]
    # The closed forms 0 and 1 against the code: the fitted mean (n terms), then z's mean
    # (n terms), which cancels at the scale of |x| / scale, the terms' magnitude.
    tol.same_math(z.mean(0), np.zeros(4), terms=2 * n,
                  scale=float(np.max(np.abs(x) / np.asarray(s.scale))))
    # The fitted mean and standard deviation (2n), then z's own (2n).
    tol.same_math(z.std(0), np.ones(4), terms=4 * n)
    # Elementwise: (x - mean) / scale * scale + mean, which cancels at the scale of
    # |x| + |mean|.
    tol.same_math(standardise.inverse(s, z), x, terms=tol.MIN_TERMS,
                  scale=float(np.max(np.abs(x)) + np.max(np.abs(np.asarray(s.mean)))))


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
    # Two programs (the identity scalers are exact). With the source clamped, the output is
    # the target mean of the clamped source and the last hidden sample: an 8-term hidden (a
    # 5-term source) projection and a 4-term sum over the factors.
    terms = 8 + 4
    tol.same_math(bare, wrapped, terms=terms)
    started = transfer(key, ftrrbm, st, x, 3, np.zeros((6, 9), np.float32))
    tol.same_math(started, wrapped, terms=terms)
    legacy = transfer(jax.random.PRNGKey(0), ftrrbm, p, x, 3)
    assert legacy.shape == (6, 9) and np.all(np.isfinite(legacy))
