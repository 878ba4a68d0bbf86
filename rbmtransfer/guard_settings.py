"""The guard's static settings and learner (`rbmtransfer.align.guard`), in a module of their
own so that `rbmtransfer.transfer.algorithm1` can default to `GuardSettings()` without
importing the guard (which imports `transfer`) when it is defined."""
from __future__ import annotations

from typing import Any, NamedTuple

from rbmtransfer.rl.lspi import LSPIConfig


class GuardLearner(NamedTuple):
    """The target's learner: LSPI on `basis` with `config` (its validated setting, e.g.
    `cartpole_basis()`, `LSPIConfig(gamma=0.95)`; L&P: ridge 1e-8, solver "qr")."""
    basis: Any
    config: LSPIConfig


class GuardSettings(NamedTuple):
    """Static settings of `guarded_mapping` (hashable).

    Attributes:
        enabled: False: `apply` returns the inner mapping's output exactly.
        n_solve: rows of each candidate LSPI is solved on: None (default) every row, the set
          the learner is handed; a count, a random subset of that many (the same rows of each),
          which bounds the cost. A subset can judge a different set: on IP->CP-gym dev seed
          502 the greedy policy of 2000 of the 5000 transferred rows (+1 a step, no terminal
          row, so LSPI imitates their actions) fell in 15 model steps, that of all 5000
          balanced for 124.
        lspi_iterations: the guard's LSPI iteration cap (replaces `config.max_iterations`).
        n_starts: real target states each policy is rolled out from in the model.
        horizon: model steps per rollout (200 and `min_gain` 0.1: on dev seeds 500-502 they
          kept IP->CP's transferred set and refused L&P->CP's and IP->L&P's, 9 of 9).
        candidates: the candidates compared, in `CANDIDATES` order with "transferred"
          first ("mixed" is opt-in: on IP->CP dev seeds 500-502 the search's samples mixed
          with model episodes gave 398-691 real steps against 2070-2422, unseen by the model).
        model_envs: episodes run side by side for "model_episodes" (few, so that they run
          long enough to fail: 256 episodes of 1000 rows in all stop 4 steps from the start).
        mix_fraction: share of the "mixed" set's rows taken from "model_episodes".
        min_gain: a candidate replaces an earlier one only if its model return beats it by
          more than `min_gain` times the largest absolute return; among the candidates that
          teach (a terminal row or a reward spread) where any does (`guard.choose`).
    """
    enabled: bool = True
    n_solve: int | None = None
    lspi_iterations: int = 10
    n_starts: int = 32
    horizon: int = 200
    candidates: tuple = ("transferred", "target_data", "model_episodes")
    model_envs: int = 16
    mix_fraction: float = 0.5
    min_gain: float = 0.1


