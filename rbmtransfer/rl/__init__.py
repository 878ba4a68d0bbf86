"""Reinforcement learning: basis functions, LSTDQ/LSPI, online LSPI, SARSA(lambda), evaluation.

Public API (re-exported by name): `Basis`, `rbf_basis`, `grid_centres`,
`state_action_features`, `tile_coding`, `lp_pendulum_basis`, `cartpole_basis`;
`LSPIConfig`, `LSPIResult`, `lstdq`, `lspi`, `q_values`, `greedy_action`, `online_lspi`,
`OnlineLSPIResult`; `EvalResult`, `evaluate`, `greedy_policy`; `SarsaConfig`,
`SarsaHistory`, `train_sarsa`, `sarsa_policy`, `source_setup`, `train_source`,
`source_policy`.
"""
from rbmtransfer.rl.basis import (
    Basis,
    cartpole_basis,
    grid_centres,
    lp_pendulum_basis,
    rbf_basis,
    state_action_features,
    tile_coding,
)
from rbmtransfer.rl.evaluation import EvalResult, evaluate, greedy_policy
from rbmtransfer.rl.lspi import LSPIConfig, LSPIResult, greedy_action, lspi, lstdq, q_values
from rbmtransfer.rl.online import OnlineLSPIResult, online_lspi
from rbmtransfer.rl.sarsa import (
    SarsaConfig,
    SarsaHistory,
    SourceSetup,
    sarsa_policy,
    source_policy,
    source_setup,
    train_sarsa,
    train_source,
)

__all__ = [
    "Basis", "EvalResult", "LSPIConfig", "LSPIResult", "OnlineLSPIResult", "SarsaConfig",
    "SarsaHistory", "SourceSetup", "cartpole_basis", "evaluate", "greedy_action",
    "greedy_policy", "grid_centres", "lp_pendulum_basis", "lspi", "lstdq", "online_lspi",
    "q_values", "rbf_basis", "sarsa_policy", "source_policy", "source_setup",
    "state_action_features", "tile_coding", "train_sarsa", "train_source",
]
