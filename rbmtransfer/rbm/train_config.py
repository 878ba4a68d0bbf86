"""`TrainConfig`: the Parallel CD trainer's settings (`rbmtransfer.rbm.parallel_cd`), their
rules, and the optimiser they make.

Defaults, measured at the paper's IP->CP size (3000x5 source, 2000x9 target, synthetic
standardised triplets, 80 hidden, 25 factors, batch 100, CD-1, default stopping rule):

    factor_std  lr    grad clip  epochs  recon error first -> best
    0.01        1e-2  10         21      14.03 -> 14.03  (barely moves; the plateau rule stops it)
    0.05        1e-2  10         21      14.03 -> 14.02  (same)
    0.1         1e-3  10         181     13.92 -> 6.95
    0.1         1e-2  10         117     13.90 -> 6.20   <- defaults
    0.1         3e-2  10         92      13.62 -> 6.23
    0.3         1e-2  none       1       NaN in epoch 0 (mean-field reconstructions explode)
    0.3         1e-2  10         186     185   -> 6.48

Hence `factor_std=0.1` (`ftrrbm.init`), `learning_rate=1e-2`, and two cheap stabilisers on
by default: the averaged CD gradient is clipped to global norm 10 (`max_grad_norm`) and the
mean-field reconstructions to +-20 standardised units (`recon_clip`); neither is active in a
healthy run at the defaults, they only stop a bad initial scale from diverging. (Memisevic's
per-factor filter-norm normalisation was not needed with these and is not implemented.)
A small initial scale learns slowly at first: with `factor_std <= 0.05` raise `patience`.
"""
from typing import Optional

import jax
import optax

from rbmtransfer._config import (
    Rule,
    check,
    field,
    flag,
    in_interval,
    in_range,
    optional,
    positive,
    positive_int,
    record,
)


def _default_optimizer(config) -> bool:
    """The default optimiser's settings are used (and checked) only without a custom one."""
    return config.optimizer is None


def _transformation(name, value):
    if not (callable(getattr(value, "init", None)) and callable(getattr(value, "update", None))):
        raise ValueError(f"{name} must be an optax GradientTransformation or None, got "
                         f"{type(value).__name__}")


transformation = Rule(_transformation, "an optax GradientTransformation",
                      "optax GradientTransformations")


@record
class TrainConfig:
    """Training settings: a pytree whose numbers may be traced.

    The counts, the flags and a custom `optimizer` are its static structure; the numbers
    (`learning_rate`, `momentum`, `weight_decay`, `min_rel_improvement`, `recon_clip`,
    `max_grad_norm`) are its leaves, so `jax.jit` takes the config as an ordinary argument
    and a learning-rate sweep vmapped over seeds compiles once. (`None` for `recon_clip` or
    `max_grad_norm` changes the structure, hence the program.)

    Attributes:
        k: CD-k Gibbs steps per learning step.
        batch_size: chains per learning step (clipped to the number of pairs).
        max_epochs: hard limit on epochs.
        learning_rate, momentum, weight_decay: the default optimiser's settings.
        optimizer: an optax GradientTransformation replacing the default (then
            learning_rate/momentum/weight_decay/max_grad_norm are ignored, and not checked).
        patience: epochs without improvement that count as a plateau.
        min_rel_improvement: relative decrease of the reconstruction error that counts, in
            [0, 1) (a relative improvement of 1 or more can never be reached).
        learn_variance: also learn the visible log-variances (clamped).
        paired: keep source row i with target row i (requires equal lengths).
        recon_clip: clip mean-field reconstructions to [-recon_clip, recon_clip] (standardised
            units); None disables it.
        max_grad_norm: the default optimiser first clips the averaged CD gradient to this
            global norm (None disables it).
    """
    k: int = field(1, positive_int, static=True)
    batch_size: int = field(100, positive_int, static=True)
    max_epochs: int = field(500, positive_int, static=True)
    learning_rate: float = field(1e-2, positive, when=_default_optimizer)
    momentum: float = field(0.9, in_range(0.0), when=_default_optimizer)
    weight_decay: float = field(1e-4, in_range(0.0), when=_default_optimizer)
    optimizer: Optional[optax.GradientTransformation] = field(
        None, optional(transformation), static=True)
    patience: int = field(20, positive_int, static=True)
    min_rel_improvement: float = field(1e-3, in_interval(0.0, 1.0, "[)"))
    learn_variance: bool = field(False, flag, static=True)
    paired: bool = field(False, flag, static=True)
    recon_clip: Optional[float] = field(20.0, optional(positive))
    max_grad_norm: Optional[float] = field(10.0, optional(positive), when=_default_optimizer)


def check_config(config: TrainConfig) -> TrainConfig:
    """Checks a `TrainConfig`'s settings (no data needed); raises ValueError naming the field.

    The default optimiser's settings (learning_rate, momentum, weight_decay, max_grad_norm)
    are checked only when `config.optimizer` is None (otherwise they are unused).

    >>> check_config(TrainConfig()).k
    1
    """
    return check(config, TrainConfig, "config")


def weight_mask(params):
    """True for the weight tensors (leaves with ndim >= 2), False for biases/log-variances."""
    return jax.tree.map(lambda x: x.ndim >= 2, params)


def make_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    """The optimiser `train` uses: `config.optimizer` or SGD+momentum with masked decay."""
    if config.optimizer is not None:
        return config.optimizer
    clip = ([optax.clip_by_global_norm(config.max_grad_norm)]
            if config.max_grad_norm is not None else [])
    return optax.chain(*clip, optax.add_decayed_weights(config.weight_decay, mask=weight_mask),
                       optax.sgd(config.learning_rate, momentum=config.momentum))
