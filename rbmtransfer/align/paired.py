"""`paired_rbm_mapping`: the paper's three-way RBM trained on pairs a learned mapping proposes.

With the paper's random re-pairing the source and target layers are independent in the
training data, so the maximum-likelihood RBM models `p(vt | vs) = p(vt)`. Here each source
triplet is paired, once and for all, with the real target triplet nearest to its image under
an aligner (e.g. `search_mapping`), in the target data's standardised units, and the same
FTrRBM (or TrRBM) is trained by Parallel CD on those fixed pairs (`TrainConfig(paired=True)`).
The RBM then sees a real joint of source and target triplets; whether it transfers better
than the aligner itself is what the experiments measure.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp

from rbmtransfer._checks import check_key
from rbmtransfer.mapping import Mapping
from rbmtransfer.rbm import standardise
from rbmtransfer.rbm.mapping import DEFAULT_TRANSFER_STEPS, rbm_mapping
from rbmtransfer.rbm.parallel_cd import TrainConfig

Array = jax.Array


class PairedState(NamedTuple):
    """What `paired_rbm_mapping(...).fit` learns (a pytree).

    Attributes:
        aligner: the aligner's fitted state.
        rbm: the RBM's `TrainedMapping`, trained on the proposed pairs.
        pair_index: [m] int32 target row paired with each source row.
    """
    aligner: Any
    rbm: Any
    pair_index: Array


def nearest_rows(queries: Array, rows: Array) -> Array:
    """[p] int32 index of the row of `rows` [n, w] nearest each query [p, w] (Euclidean, in
    the units given: standardise first).

    >>> nearest_rows(jnp.array([[0.9], [0.1]]), jnp.array([[0.], [1.]])).tolist()
    [1, 0]
    """
    d2 = (jnp.sum(queries ** 2, 1)[:, None] - 2.0 * queries @ rows.T
          + jnp.sum(rows ** 2, 1)[None, :])
    return jnp.argmin(d2, axis=1).astype(jnp.int32)


def paired_rbm(model: Any, n_hidden: int, n_factors: Optional[int],
               config: TrainConfig = TrainConfig(), k: int = DEFAULT_TRANSFER_STEPS,
               name: str = "ftrrbm_paired", **init_kwargs) -> Mapping:
    """The RBM `Mapping` of `paired_rbm_mapping`: trained on fixed pairs (row i with row i)."""
    return rbm_mapping(model, n_hidden, n_factors, config._replace(paired=True), k, name,
                       **init_kwargs)


def train_on_pairs(key: Array, rbm: Mapping, aligner: Mapping, aligner_state: Any,
                   source: Array, target: Array) -> PairedState:
    """Pairs every source row with the target row nearest its image under the fitted aligner
    and trains `rbm` (`paired_rbm(...)`) on those pairs."""
    k_map, k_rbm = jax.random.split(check_key("key", key))
    image = aligner.apply(k_map, aligner_state, source)
    scaler = standardise.fit(target)
    idx = nearest_rows(standardise.transform(scaler, image),
                       standardise.transform(scaler, target))
    return PairedState(aligner_state, rbm.fit(k_rbm, source, target[idx]), idx)


def paired_rbm_mapping(model: Any, n_hidden: int, n_factors: Optional[int], aligner: Mapping,
                       config: TrainConfig = TrainConfig(), k: int = DEFAULT_TRANSFER_STEPS,
                       name: str = "ftrrbm_paired", **init_kwargs) -> Mapping:
    """An RBM `Mapping` trained on the pairs that `aligner` proposes (module docstring).

    Args:
        model: `rbmtransfer.rbm.ftrrbm` or `trrbm`.
        n_hidden, n_factors: RBM sizes (`n_factors` None for TrRBM).
        aligner: a fitted-from-data `Mapping` (e.g. `search_mapping(...)`).
        config: the RBM's `TrainConfig` (`paired=True` is set here).
        k: Gibbs alternations of the RBM's transfer inference.
        name: the mapping's name.
        **init_kwargs: passed to `model.init`.

    Returns:
        `Mapping` with `fit(key, source, target) -> PairedState` and `apply`, which maps
        through the RBM.
    """
    if not isinstance(aligner, Mapping):
        raise ValueError(f"aligner must be an rbmtransfer.mapping.Mapping, got "
                         f"{type(aligner).__name__}")
    rbm = paired_rbm(model, n_hidden, n_factors, config, k, name, **init_kwargs)

    def fit(key, source, target):
        k_align, k_pairs = jax.random.split(check_key("key", key))
        a_state = aligner.fit(k_align, source, target)
        return train_on_pairs(k_pairs, rbm, aligner, a_state, source, target)

    def apply(key, state, source):
        return rbm.apply(key, state.rbm, source)

    return Mapping(name=name, fit=fit, apply=apply)
