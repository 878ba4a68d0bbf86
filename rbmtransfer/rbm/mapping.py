"""A trained three-way RBM as an inter-task mapping: fitting, source->target transfer.

`TrainedMapping` is the model state a user keeps: the parameters plus the two standardisers
fitted on the training triplets (and the training history), so `map_source_to_target` takes
and returns triplets in the tasks' own units.

Transfer inference: clamp the source layer to the standardised source
triplet, start the target layer at the target data mean (0 in standardised units) or at given
triplets, alternate `h ~ p(h | vs, vt)` and `vt = E[vt | vs, h]` for k steps and return the final
mean. Hidden states from training are never reused.
"""
import inspect
from typing import Any, NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rbmtransfer import _checks, _runtime
from rbmtransfer import mapping as _mapping
from rbmtransfer.rbm import gibbs, standardise
from rbmtransfer.rbm import parallel_cd as _train

DEFAULT_TRANSFER_STEPS = 10


class TrainedMapping(NamedTuple):
    """A trained RBM with its standardisers (a pytree)."""
    params: Any                             # the model's Params
    source_scaler: standardise.Standardiser  # [n_source] mean / scale
    target_scaler: standardise.Standardiser  # [n_target] mean / scale
    history: Optional[_train.History] = None


def _takes_factors(model: Any) -> bool:
    """Whether `model.init` takes a 5th positional size (`n_factors`, as FTrRBM's does)."""
    try:
        sig = inspect.signature(model.init)
    except (TypeError, ValueError):  # no signature to read: let `model.init` itself decide
        return True
    kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    params = list(sig.parameters.values())
    return (any(p.kind == inspect.Parameter.VAR_POSITIONAL for p in params)
            or sum(p.kind in kinds for p in params) >= 5)


def _check_sizes(model: Any, n_hidden, n_factors) -> None:
    """n_hidden a positive int; n_factors a positive int or None, and None for TrRBM."""
    _checks.check_positive("n_hidden", n_hidden, integer=True)
    if n_factors is not None:
        if not _takes_factors(model):
            name = getattr(model, "__name__", "this model").rsplit(".", 1)[-1]
            raise ValueError(f"n_factors must be None for {name} (it has no factors; a positive "
                             f"integer for ftrrbm), got {n_factors!r}")
        _checks.check_positive("n_factors", n_factors, integer=True)


def fit_core(key, model: Any, source, target, n_hidden: int, n_factors: Optional[int] = None,
             config: _train.TrainConfig = _train.TrainConfig(), init_kwargs: tuple = ()):
    """Pure, jittable, vmappable: standardise, initialise and train. Returns `TrainedMapping`.

    `model`, `n_hidden`, `n_factors`, `init_kwargs` (a tuple of (name, value) pairs for
    `model.init`) must be static; `config`'s numbers may be traced (see `TrainConfig`). It
    cannot raise: check `state.history.finite` afterwards, or `raise_if_diverged(state)`
    outside the trace (`fit` does that itself).
    """
    chex.assert_rank([source, target], 2)
    k_init, k_train = jax.random.split(_checks.check_key("key", key))
    s_scaler, t_scaler = standardise.fit(source), standardise.fit(target)
    sizes = (source.shape[1], target.shape[1], n_hidden) + (
        (n_factors,) if n_factors is not None else ())
    params = model.init(k_init, *sizes, **dict(init_kwargs))
    params, history = _train.train_core(
        k_train, model, params, standardise.transform(s_scaler, source),
        standardise.transform(t_scaler, target), config)
    return TrainedMapping(params, s_scaler, t_scaler, history)


_fit_jit = _runtime.jit(fit_core, static_argnums=(1, 4, 5, 7))


def fit(key, model: Any, source, target, n_hidden: int, n_factors: Optional[int] = None,
        config: _train.TrainConfig = _train.TrainConfig(), **init_kwargs) -> TrainedMapping:
    """Fits a three-way RBM mapping on unpaired triplets in physical units.

    Args:
        key: PRNG key.
        model: `rbmtransfer.rbm.ftrrbm` or `rbmtransfer.rbm.trrbm` (or any model interface).
        source: [m, n_source] source triplets. target: [n, n_target] target triplets.
        n_hidden: hidden units. n_factors: factors (FTrRBM only; None for TrRBM).
        config: `TrainConfig`.
        **init_kwargs: passed to `model.init` (e.g. `factor_std=0.1`).

    Returns:
        `TrainedMapping` (params of the best epoch, standardisers, history).

    Raises:
        ValueError: bad input, or (called eagerly) a non-finite value during training. Under
            `jax.jit`/`jax.vmap` (a seed or learning-rate sweep: `config`'s numbers may be
            traced) it cannot raise on divergence: check `state.history.finite`.

    >>> from rbmtransfer.rbm import ftrrbm
    >>> k1, k2 = jax.random.split(jax.random.key(0))
    >>> st = fit(k1, ftrrbm, jax.random.normal(k1, (40, 5)), jax.random.normal(k2, (30, 9)),
    ...          8, 4, _train.TrainConfig(batch_size=20, max_epochs=2))
    >>> transfer = jax.jit(map_source_to_target, static_argnums=(1, 4))  # one compile
    >>> transfer(k2, ftrrbm, st, jnp.ones((3, 5)), 5).shape
    (3, 9)
    """
    key = _checks.check_key("key", key)
    _train.check_model(model)
    _check_sizes(model, n_hidden, n_factors)
    _train.check_config(config)
    source = _checks.check_array("source", source, ndim=2, min_len=2)
    target = _checks.check_array("target", target, ndim=2, min_len=2)
    sizes = (source.shape[1], target.shape[1], n_hidden) + (
        (n_factors,) if n_factors is not None else ())
    # Shapes only: an eager `model.init` dispatches (and compiles) each PRNG op one by one,
    # measured ~2.7 s of CPU at the paper's size, more than the whole training run.
    try:
        params = jax.eval_shape(lambda: model.init(jax.random.key(0), *sizes, **init_kwargs))
    except TypeError as err:
        raise ValueError(f"init_kwargs {sorted(init_kwargs)} are not accepted by "
                         f"{getattr(model, '__name__', 'the model')}.init: {err}") from err
    _train.check_inputs(model, params, source, target, config)
    state = _fit_jit(key, model, jnp.asarray(source, jnp.float32),
                     jnp.asarray(target, jnp.float32), n_hidden, n_factors, config,
                     tuple(sorted(init_kwargs.items())))
    if not _checks.is_traced(state.history.finite):
        _train.raise_if_diverged(state.history, config)
    return state


def map_source_to_target(key, model: Any, state, source_triplets, k: int = DEFAULT_TRANSFER_STEPS,
                         vt_init=None):
    """Maps source triplets to target triplets with k steps of clamped Gibbs inference.

    Jittable (k static) and vmappable (over key, state, triplets).

    Args:
        key: PRNG key.
        model: the model interface.
        state: a `TrainedMapping` (inputs/outputs in physical units), or bare model parameters
            (inputs/outputs in standardised units).
        source_triplets: [p, n_source] source triplets.
        k: Gibbs steps (>= 1).
        vt_init: optional [p, n_target] initial target triplets (same units as the output);
            default the target data mean.

    Returns:
        [p, n_target] target triplets (the final conditional means; actions not snapped).

    Raises:
        ValueError: a bad key, model, state, k or vt_init; source triplets of the wrong rank or
            width. Concrete (not traced) triplets must also be non-empty and finite; under a
            trace only the static shapes are checked.
    """
    key = _checks.check_key("key", key)
    _train.check_model(model)
    _checks.check_positive("k", k, integer=True)
    if isinstance(state, TrainedMapping):
        params, s_scaler, t_scaler = state.params, state.source_scaler, state.target_scaler
        ns, nt = _scaler_width("state.source_scaler", s_scaler), _scaler_width(
            "state.target_scaler", t_scaler)
    else:
        params = state
        ns = nt = None
    # Both bundled models name the visible biases source_bias / target_bias.
    bias_s, bias_t = getattr(params, "source_bias", None), getattr(params, "target_bias", None)
    if np.ndim(bias_s) != 1 or np.ndim(bias_t) != 1:
        raise ValueError(f"state must be a TrainedMapping or the model's params (with 1-d "
                         f"source_bias and target_bias), got {type(state).__name__}")
    for what, n, bias in (("source", ns, bias_s), ("target", nt, bias_t)):
        if n is not None and n != np.shape(bias)[0]:
            raise ValueError(f"state.{what}_scaler has width {n} but state.params has "
                             f"{np.shape(bias)[0]} {what} units")
    ns, nt = np.shape(bias_s)[0], np.shape(bias_t)[0]
    concrete = not _checks.is_traced(source_triplets)
    source_triplets = _checks.check_array("source_triplets", source_triplets, ndim=2,
                                          shape=(None, ns), min_len=1 if concrete else None)
    if vt_init is not None:
        vt_init = _checks.check_array("vt_init", vt_init, shape=(source_triplets.shape[0], nt))
    if not isinstance(state, TrainedMapping):
        s_scaler, t_scaler = standardise.identity(ns), standardise.identity(nt)
    vs = standardise.transform(s_scaler, source_triplets)
    if vt_init is None:
        vt = jnp.zeros((vs.shape[0], nt), vs.dtype)
    else:
        vt = standardise.transform(t_scaler, vt_init)
    chain = gibbs.run_chains(key, model, params, vs, vt, k, clamp_source=True)
    return standardise.inverse(t_scaler, chain.vt)


def _scaler_width(name: str, scaler) -> int:
    mean, scale = getattr(scaler, "mean", None), getattr(scaler, "scale", None)
    if np.ndim(mean) != 1 or np.shape(scale) != np.shape(mean):
        raise ValueError(f"{name} must be a Standardiser with 1-d mean and scale, got "
                         f"{type(scaler).__name__}")
    return np.shape(mean)[0]


def rbm_mapping(model: Any, n_hidden: int, n_factors: Optional[int] = None,
                config: _train.TrainConfig = _train.TrainConfig(),
                k: int = DEFAULT_TRANSFER_STEPS, name: Optional[str] = None,
                **init_kwargs) -> _mapping.Mapping:
    """An `rbmtransfer.mapping.Mapping` backed by a three-way RBM.

    `fit(key, source, target) -> TrainedMapping` standardises and trains. Called with
    concrete arrays it checks its input and raises ValueError if training diverges. Under
    `jax.jit` or `jax.vmap` (a seed sweep) it is pure and CANNOT raise: a diverged run returns
    its best finite parameters with `state.history.finite == False`, and the caller checks
    that flag, or calls `raise_if_diverged(state)` on the concrete result.
    `apply(key, state, source)` maps with `map_source_to_target(..., k)`.

    >>> from rbmtransfer.rbm import ftrrbm
    >>> m = rbm_mapping(ftrrbm, 80, 25)
    >>> m.name
    'ftrrbm'
    """
    _train.check_model(model)
    _check_sizes(model, n_hidden, n_factors)
    _train.check_config(config)
    _checks.check_positive("k", k, integer=True)

    def fit_fn(key, source, target):
        return fit(key, model, source, target, n_hidden, n_factors, config, **init_kwargs)

    def apply_fn(key, state, source):
        return map_source_to_target(key, model, state, source, k)

    if name is None:
        name = getattr(model, "__name__", "rbm").rsplit(".", 1)[-1]
    return _mapping.Mapping(name, fit_fn, apply_fn)
