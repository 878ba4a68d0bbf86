"""The paper's Parallel Contrastive Divergence trainer, one for any three-way model.

Parallel CD (paper section 3.2; NOT Persistent CD). Every epoch:

1. A fresh random pairing is drawn: with `m` source and `n` target rows the epoch has
   `N = max(m, n)` pairs, source row `perm_s[i] % m` with target row `perm_t[i] % n` for two
   independent random permutations of `range(N)`. Every row of the larger set is used once and
   every row of the smaller set `floor(N/min)` or `ceil(N/min)` times, so the smaller set is
   neither truncated nor over-weighted. In paired mode (`paired=True`, m == n) one permutation
   is shared and row i of the source stays with row i of the target.
2. The pairs are cut into `N // batch_size` batches (a partial last batch is dropped; the
   pairing changes every epoch, so no row is left out systematically).
   Key schedule (a contract the tests check): epoch e splits the running key into
   `(next, pair_key, chain_key)`; the pairing is `epoch_pairs(pair_key, m, n, paired)` and
   the random words for all the epoch's Gibbs steps are one draw
   `words = _prng.bits(chain_key, (n_batches, gibbs.n_words16(shape)))`, batch b's hidden
   uniforms being `gibbs.words_to_uniform16(words[b], shape)`, `shape = (k, batch_size,
   n_hidden)`.
3. For each batch, its `batch_size` chains run CD-k in parallel (`gibbs.run_chains`) and the
   derivatives are averaged over the chains for ONE learning step. The update is the
   gradient of `mean E(data, p(h|data)) - mean E(chain, p(h|chain))` (chain state held
   fixed; `cd_loss`), so TrRBM and FTrRBM (anything with the model interface) share this
   code: `jax.grad` of it, or the model's closed form `cd_gradient` where it has one (equal
   up to float rounding; a test checks it), which is cheaper to run and to compile.

The optimiser is an optax transformation (default SGD with momentum 0.9 and weight decay on the
weight tensors only, i.e. the leaves with ndim >= 2). Log-variances are frozen unless
`learn_variance=True`, and clamped after every update.

Stopping: the reconstruction error (mean over pairs of the summed squared error of both
visible layers after the k-step mean-field chain, standardised units) is recorded per epoch;
training stops after `patience` epochs without a relative improvement of `min_rel_improvement`
(a plateau) or at `max_epochs`. The parameters returned are those of the epoch with the lowest
reconstruction error (the paper trains "to the lowest reconstruction error").

Non-finite values: `train_core` (pure, jittable, vmappable over seeds) stops at the first epoch
whose parameters or reconstruction error are non-finite, keeps the best finite parameters and
reports `history.finite = False` and `history.epochs_run`; the wrapper `train` then raises a
`ValueError` naming the epoch and what to lower. NaN parameters are never returned.

The settings (`TrainConfig`), their defaults and how they were measured are in
`rbmtransfer.rbm.train_config`.
"""
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rbmtransfer import _checks, _prng, _runtime
from rbmtransfer.rbm import _gaussian, gibbs
from rbmtransfer.rbm.train_config import TrainConfig, check_config, make_optimizer

# The functions a three-way model module must provide (`check_model`).
MODEL_INTERFACE = ("init", "energy", "free_energy", "hidden_probs", "source_mean", "target_mean")

# epoch_pairs packs row indices into sort keys up to 2^12 rows (see there), else argsorts.
_PACKED_INDEX_BITS = 12


class History(NamedTuple):
    """Per-epoch record of a training run (entries past `epochs_run` are NaN)."""
    recon_error: chex.Array      # [max_epochs]
    free_energy_gap: chex.Array  # [max_epochs] mean F(data pairs) - mean F(chain states) on
    #                             the epoch's first batch, end-of-epoch parameters
    epochs_run: chex.Array       # [] int, epochs completed (including a non-finite one)
    best_epoch: chex.Array       # [] int, epoch (0-based) whose parameters are returned
    finite: chex.Array           # [] bool, False if training hit a non-finite value
    plateaued: chex.Array        # [] bool, True if stopped on a plateau


def _fields(params, fn):
    return params._replace(**{f: fn(f, getattr(params, f)) for f in params._fields})


def cd_loss(model: Any, params, vs0, vt0, chain: gibbs.Chain):
    """The CD objective whose gradient is the (negated) CD update.

    `mean_n E(vs0, p(h|vs0, vt0), vt0) - mean_n E(chain.vs, chain.h_probs, chain.vt)`, with the
    hidden probabilities and chain state treated as constants.

    Args:
        model: the model interface. params: its parameters.
        vs0, vt0: [n, n_source], [n, n_target] data pairs. chain: `gibbs.Chain` of n chains.

    Returns:
        Scalar.
    """
    energy = jax.vmap(model.energy, (None, 0, 0, 0))
    h0 = jax.lax.stop_gradient(jax.vmap(model.hidden_probs, (None, 0, 0))(params, vs0, vt0))
    chain = jax.lax.stop_gradient(chain)
    return (jnp.mean(energy(params, vs0, h0, vt0))
            - jnp.mean(energy(params, chain.vs, chain.h_probs, chain.vt)))


def cd_gradient(model: Any, params, vs0, vt0, chain: gibbs.Chain):
    """Gradient of `cd_loss` w.r.t. `params` (the negated CD update).

    Uses the model's closed form `model.cd_gradient(params, vs0, h0, vt0, vs_k, h_k, vt_k)`
    when it has one (both bundled models do: a few matrix products, about half the ops of
    autodiff through the vmapped energy, so faster to run and to compile), else `jax.grad`.
    """
    closed_form = getattr(model, "cd_gradient", None)
    if closed_form is None:
        return jax.grad(lambda p: cd_loss(model, p, vs0, vt0, chain))(params)
    chain = jax.lax.stop_gradient(chain)
    h0 = jax.vmap(model.hidden_probs, (None, 0, 0))(params, vs0, vt0)
    return closed_form(params, vs0, h0, vt0, chain.vs, chain.h_probs, chain.vt)


def epoch_pairs(key, m: int, n: int, paired: bool = False):
    """One epoch's random pairing: source and target row indices, each [max(m, n)] (int32).

    >>> s, t = epoch_pairs(jax.random.key(0), 6, 3)
    >>> sorted(s.tolist()), sorted(t.tolist())
    ([0, 1, 2, 3, 4, 5], [0, 0, 1, 1, 2, 2])
    """
    key = _checks.check_key("key", key)
    big = max(m, n)
    # Both permutations from one draw of random words (`_prng.bits`: the fused threefry) and
    # one sort call (jax.random.permutation makes several of each; all slow on CPU).
    bits = _prng.bits(key, (2, big))
    idx_bits = max(1, (big - 1).bit_length())
    if idx_bits <= _PACKED_INDEX_BITS:
        # Row index packed into the low bits of its random sort key: a single-operand sort,
        # 4x cheaper than argsort's key-value sort on CPU (measured 1.9 -> 0.4 ms for 2x3000).
        # Keys tie in their 32 - idx_bits random bits with probability ~big^2 / 2^(33 -
        # idx_bits) pairs per permutation (about 4 pairs of 3000 rows), and a tie keeps
        # index order: a negligible departure from a uniform permutation at these sizes.
        low = jnp.uint32((1 << idx_bits) - 1)
        keys = (bits & ~low) | jnp.arange(big, dtype=jnp.uint32)[None]
        perms = (jnp.sort(keys, axis=-1) & low).astype(jnp.int32)
    else:
        perms = jnp.argsort(bits, axis=-1).astype(jnp.int32)
    perm_s = perms[0]
    perm_t = perm_s if paired else perms[1]
    return perm_s % m, perm_t % n


class _Loop(NamedTuple):
    """The epoch loop's carry."""
    epoch: Any
    key: Any
    params: Any
    opt_state: Any
    best_params: Any
    best: Any
    best_epoch: Any
    since: Any
    finite: Any
    recon: Any
    gap: Any


class _Run(NamedTuple):
    """What one training run's epochs close over: the model, the data, the settings, the
    optimiser and the static sizes (chains per batch, batches per epoch, hidden units)."""
    model: Any
    source: Any
    target: Any
    config: TrainConfig
    opt: optax.GradientTransformation
    batch: int
    n_batches: int
    nh: int


def _freeze(learn_var: bool, f: str, g):
    return g if learn_var or not f.endswith("log_var") else jnp.zeros_like(g)


def _clamp(f: str, x):
    return _gaussian.clamp_log_var(x) if f.endswith("log_var") else x


def _batch_step(run: _Run, carry, inputs):
    """One CD-k learning step on one batch of pairs (a `lax.scan` step)."""
    params, opt_state = carry
    words, idx_s, idx_t = inputs
    noise = gibbs.words_to_uniform16(words, (run.config.k, run.batch, run.nh))
    vs0, vt0 = run.source[idx_s], run.target[idx_t]
    chain = gibbs.run_chains_with_noise(noise, run.model, params, vs0, vt0,
                                        clip=run.config.recon_clip)
    grads = _fields(cd_gradient(run.model, params, vs0, vt0, chain),
                    lambda f, g: _freeze(run.config.learn_variance, f, g))
    recon = jnp.mean(jnp.sum(jnp.square(vs0 - chain.vs), -1)
                     + jnp.sum(jnp.square(vt0 - chain.vt), -1))
    updates, opt_state = run.opt.update(grads, opt_state, params)
    params = _fields(optax.apply_updates(params, updates), _clamp)
    return (params, opt_state), (recon, chain.vs, chain.vt)


def _epoch(run: _Run, s: _Loop) -> _Loop:
    """One epoch: a fresh pairing, its batches' learning steps, and the stopping rule's
    bookkeeping (the `lax.while_loop` body)."""
    config, batch, n_batches = run.config, run.batch, run.n_batches
    free_energy = jax.vmap(run.model.free_energy, (None, 0, 0))
    key, pair_key, chain_key = jax.random.split(s.key, 3)
    idx_s, idx_t = epoch_pairs(pair_key, run.source.shape[0], run.target.shape[0],
                               config.paired)
    cut = n_batches * batch
    xs = (_prng.bits(chain_key, (n_batches, gibbs.n_words16((config.k, batch, run.nh)))),
          idx_s[:cut].reshape(n_batches, batch), idx_t[:cut].reshape(n_batches, batch))
    (params, opt_state), (recons, chain_vs, chain_vt) = jax.lax.scan(
        lambda carry, inputs: _batch_step(run, carry, inputs), (s.params, s.opt_state), xs)
    recon = jnp.mean(recons)
    # Free-energy gap on the epoch's first batch only (a diagnostic; computing it for
    # every batch cost ~10-20% of the epoch).
    first_s, first_t = run.source[xs[1][0]], run.target[xs[2][0]]
    gap = (jnp.mean(free_energy(params, first_s, first_t))
           - jnp.mean(free_energy(params, chain_vs[0], chain_vt[0])))
    leaves_ok = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(params)]
    finite = jnp.isfinite(recon) & jnp.all(jnp.stack(leaves_ok))
    better = finite & (recon < s.best * (1.0 - config.min_rel_improvement))
    best_params = jax.tree.map(lambda a, b: jnp.where(better, a, b), params, s.best_params)
    return _Loop(s.epoch + 1, key, params, opt_state, best_params,
                 jnp.where(better, recon, s.best), jnp.where(better, s.epoch, s.best_epoch),
                 jnp.where(better, 0, s.since + 1), finite,
                 s.recon.at[s.epoch].set(recon), s.gap.at[s.epoch].set(gap))


def train_core(key, model: Any, params, source, target, config: TrainConfig = TrainConfig()):
    """Pure, jittable Parallel CD training (no host checks; see `train`).

    `model` must be static (closed over or `static_argnums`); `config` is a pytree whose
    numbers may be traced. vmap over `key` (and `params`, or the config's numbers) to train
    many seeds in one kernel.

    Args:
        key: PRNG key. model: model interface. params: initial parameters.
        source: [m, n_source] standardised source triplets.
        target: [n, n_target] standardised target triplets (n == m if `config.paired`).
        config: `TrainConfig`.

    Returns:
        `(params, history)`: the finite parameters of the best epoch and a `History`.
    """
    key = _checks.check_key("key", key)
    chex.assert_rank([source, target], 2)
    m, n = source.shape[0], target.shape[0]
    n_pairs = m if config.paired else max(m, n)
    batch = min(config.batch_size, n_pairs)
    opt = make_optimizer(config)
    nh = gibbs.n_hidden(model, params, source.shape[1], target.shape[1])
    run = _Run(model, source, target, config, opt, batch, n_pairs // batch, nh)

    def cond(s: _Loop):
        return (s.epoch < config.max_epochs) & (s.since < config.patience) & s.finite

    nan = jnp.full((config.max_epochs,), jnp.nan)
    init = _Loop(jnp.int32(0), key, params, opt.init(params), params, jnp.float32(jnp.inf),
                 jnp.int32(-1), jnp.int32(0), jnp.bool_(True), nan, nan)
    s = jax.lax.while_loop(cond, lambda s: _epoch(run, s), init)
    history = History(s.recon, s.gap, s.epoch, s.best_epoch, s.finite,
                      s.finite & (s.since >= config.patience))
    return s.best_params, history


_train_jit = _runtime.jit(train_core, static_argnums=(1,))


def check_model(model: Any, name: str = "model") -> Any:
    """Checks that `model` has the model interface (`MODEL_INTERFACE`, all callable).

    >>> from rbmtransfer.rbm import trrbm
    >>> check_model(trrbm) is trrbm
    True
    """
    missing = [f for f in MODEL_INTERFACE if not callable(getattr(model, f, None))]
    if missing:
        raise ValueError(f"{name} must be a model module such as rbmtransfer.rbm.ftrrbm or "
                         f"rbmtransfer.rbm.trrbm (with {', '.join(MODEL_INTERFACE)}), got "
                         f"{model!r} (lacks {', '.join(missing)})")
    return model


def check_inputs(model: Any, params, source, target, config: TrainConfig):
    """Host-side checks of `train`'s inputs; raises ValueError naming the argument.

    `params` may be concrete (also checked finite) or `jax.eval_shape` structs (shapes only).
    """
    check_model(model)
    config = check_config(config)
    source = _checks.check_array("source", source, ndim=2, min_len=1)
    target = _checks.check_array("target", target, ndim=2, min_len=1)
    for leaf in jax.tree.leaves(params):
        if isinstance(leaf, jax.ShapeDtypeStruct):
            continue
        if not np.all(np.isfinite(np.asarray(leaf))):
            raise ValueError("params must be finite")
    try:
        jax.eval_shape(model.hidden_probs, params, source[0], target[0])
    except AssertionError as err:
        raise ValueError(f"source {tuple(source.shape)} / target {tuple(target.shape)} do not "
                         f"match the model's layer sizes: {err}") from err
    except (TypeError, AttributeError, IndexError) as err:
        raise ValueError(f"params must be the parameters of {getattr(model, '__name__', model)} "
                         f"(from its init), got {type(params).__name__}: {err}") from err
    if config.paired and source.shape[0] != target.shape[0]:
        raise ValueError(f"paired training needs as many source as target rows, got "
                         f"{source.shape[0]} and {target.shape[0]}")
    return jnp.asarray(source, jnp.float32), jnp.asarray(target, jnp.float32)


def train(key, model: Any, params, source, target, config: TrainConfig = TrainConfig()):
    """Trains a three-way RBM with the paper's Parallel CD (see the module docstring).

    Args:
        key: PRNG key.
        model: anything with the model interface as attributes (e.g. `rbmtransfer.rbm.ftrrbm`).
        params: initial parameters (`model.init(...)`).
        source: [m, n_source] source triplets, standardised (see `rbmtransfer.rbm.fit`, which
            standardises for you).
        target: [n, n_target] target triplets, standardised.
        config: `TrainConfig`.

    Returns:
        `(params, history)`: the parameters of the epoch with the lowest reconstruction error,
        and a `History`.

    Raises:
        ValueError: bad shapes, non-finite input, bad settings, or (called eagerly) a
            non-finite value during training (the message names the epoch and what to
            lower). Under `jax.jit`/`jax.vmap` it cannot raise: check `history.finite`.

    >>> from rbmtransfer.rbm import ftrrbm
    >>> k1, k2, k3 = jax.random.split(jax.random.key(0), 3)
    >>> vs, vt = jax.random.normal(k1, (40, 5)), jax.random.normal(k2, (30, 9))
    >>> p, h = train(k3, ftrrbm, ftrrbm.init(k3, 5, 9, 8, 4), vs, vt,
    ...              TrainConfig(batch_size=20, max_epochs=3))
    >>> int(h.epochs_run), bool(h.finite)
    (3, True)
    """
    key = _checks.check_key("key", key)
    source, target = check_inputs(model, params, source, target, config)
    params, history = _train_jit(key, model, params, source, target, config)
    if not isinstance(history.finite, jax.core.Tracer):
        raise_if_diverged(history, config)
    return params, history


def raise_if_diverged(state, config: TrainConfig | None = None) -> None:
    """Raises a ValueError if training recorded a non-finite value; returns None otherwise.

    `train`, `fit` and `rbm_mapping(...).fit` call it themselves when given concrete arrays.
    Under `jax.jit` or `jax.vmap` (e.g. a `rbmtransfer.sweep.run` over seeds) they cannot
    raise: training stops at the first non-finite epoch, keeps the best finite parameters and
    sets `history.finite = False`. Check the result afterwards, outside the trace, with this
    function or by reading `state.history.finite`.

    Args:
        state: a `TrainedMapping`, a `History`, or either with leading axes (one entry per
          seed of a sweep); concrete, not traced.
        config: the `TrainConfig` trained with, to name its settings in the message.

    Raises:
        ValueError: some entry diverged: names the epoch (and the seed index when batched)
          and the settings to lower.

    >>> import numpy as np
    >>> ok = History(np.zeros(3), np.zeros(3), np.int32(3), np.int32(2), np.bool_(True),
    ...              np.bool_(False))
    >>> raise_if_diverged(ok)
    """
    history = getattr(state, "history", state)
    if not isinstance(history, History):
        raise ValueError(f"state must be a TrainedMapping or a History, got "
                         f"{type(state).__name__}")
    if isinstance(history.finite, jax.core.Tracer):
        raise ValueError("raise_if_diverged needs concrete values: call it outside jax.jit "
                         "(inside, read state.history.finite instead)")
    finite = np.asarray(history.finite)
    if bool(np.all(finite)):
        return
    epochs = np.broadcast_to(np.asarray(history.epochs_run), finite.shape)
    first = tuple(int(i) for i in np.argwhere(~finite)[0])
    epoch = int(epochs[first]) - 1
    where = f" (seed index {first[0] if len(first) == 1 else first})" if first else ""
    config = TrainConfig() if config is None else config
    lr = (f"config.learning_rate (now {_setting(config.learning_rate)})"
          if config.optimizer is None else "the optimiser's learning rate")
    raise ValueError(
        f"training diverged: a non-finite value appeared in epoch {epoch}{where}; lower {lr} "
        f"or the initial weight scale (factor_std / weight_std), or set a smaller "
        f"config.recon_clip (now {_setting(config.recon_clip)})")


def _setting(value) -> str:
    # A swept setting is an array (one value per seed); a tracer has no value to show.
    if value is None or isinstance(value, jax.core.Tracer):
        return str(value)
    arr = np.asarray(value)
    return f"{arr.item():g}" if arr.ndim == 0 else np.array2string(arr, precision=3)
