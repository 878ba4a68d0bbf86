"""Three-way RBMs (TrRBM, FTrRBM), Gibbs chains, standardisation and the paper's Parallel CD.

Models are modules of pure functions over a `Params` NamedTuple (`trrbm`, `ftrrbm`), written
for one unbatched example; `train` trains either with Parallel CD; `fit` standardises and
trains; `map_source_to_target` transfers triplets; `rbm_mapping` wraps it all as an
`rbmtransfer.mapping.Mapping`. Under `jax.jit`/`jax.vmap` training cannot raise on divergence:
check `state.history.finite` or call `raise_if_diverged(state)` on the result.
"""
from rbmtransfer.rbm import ftrrbm, gibbs, parallel_cd, standardise, train_config, trrbm
from rbmtransfer.rbm.gibbs import Chain, run_chains
from rbmtransfer.rbm.mapping import TrainedMapping, fit, fit_core, map_source_to_target, rbm_mapping
from rbmtransfer.rbm.parallel_cd import (
    History,
    cd_loss,
    epoch_pairs,
    raise_if_diverged,
    train,
    train_core,
)
from rbmtransfer.rbm.standardise import Standardiser
from rbmtransfer.rbm.train_config import TrainConfig, make_optimizer

__all__ = [
    "Chain", "History", "Standardiser", "TrainConfig", "TrainedMapping", "cd_loss",
    "epoch_pairs", "fit", "fit_core", "ftrrbm", "gibbs", "make_optimizer", "parallel_cd",
    "map_source_to_target", "raise_if_diverged", "rbm_mapping", "run_chains", "standardise",
    "train", "train_config", "train_core", "trrbm",
]
