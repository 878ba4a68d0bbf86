"""Reinforcement learning: basis functions, LSTDQ/LSPI, online LSPI, SARSA(lambda), evaluation.

Public API (re-exported by name): `Basis`, `rbf_basis`, `grid_centres`,
`state_action_features`, `tile_coding`, `lp_pendulum_basis`, `cartpole_basis`,
`mountain_car_basis`, `mountain_car_3d_basis`, `acrobot_basis`;
`LSPIConfig`, `LSPIResult`, `lstdq`, `lspi`, `online_lspi`, `OnlineLSPIConfig`,
`OnlineLSPIResult`;
`q_values`, `greedy_action`, `GreedyPolicy`, `greedy_policy` (one weight layout,
`[num_actions * k]`, for LSPI and SARSA); `EvalResult`, `evaluate`; `SarsaConfig`,
`SarsaHistory`, `train_sarsa`, `source_setup`, `train_source`, `source_policy`.

A policy is a static function and its parameters: `policy(policy_params, s) -> action`,
passed as `(policy, policy_params)` to `evaluate`, `rbmtransfer.tasks.rollout` and
`rbmtransfer.transfer.policy_transitions`, so new weights never recompile.
"""
from rbmtransfer.rl.basis import (
    Basis,
    acrobot_basis,
    cartpole_basis,
    grid_centres,
    lp_pendulum_basis,
    mountain_car_3d_basis,
    mountain_car_basis,
    rbf_basis,
    state_action_features,
    tile_coding,
)
from rbmtransfer.rl.evaluation import EvalResult, evaluate
from rbmtransfer.rl.lspi import LSPIConfig, LSPIResult, lspi, lstdq
from rbmtransfer.rl.online import OnlineLSPIConfig, OnlineLSPIResult, online_lspi
from rbmtransfer.rl.policy import GreedyPolicy, greedy_action, greedy_policy, q_values
from rbmtransfer.rl.sarsa import (
    SarsaConfig,
    SarsaHistory,
    SourceSetup,
    source_policy,
    source_setup,
    train_sarsa,
    train_source,
)

__all__ = [
    "Basis", "EvalResult", "GreedyPolicy", "LSPIConfig", "LSPIResult", "OnlineLSPIConfig",
    "OnlineLSPIResult", "SarsaConfig", "SarsaHistory", "SourceSetup", "acrobot_basis",
    "cartpole_basis", "evaluate", "greedy_action", "greedy_policy", "grid_centres",
    "lp_pendulum_basis", "lspi", "lstdq",
    "mountain_car_3d_basis", "mountain_car_basis", "online_lspi", "q_values", "rbf_basis",
    "source_policy", "source_setup", "state_action_features", "tile_coding", "train_sarsa",
    "train_source",
]
