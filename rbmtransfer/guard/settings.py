"""The guard's settings, its target learner, and the candidate sets it compares."""
from __future__ import annotations

import math
from typing import Any, NamedTuple

from rbmtransfer._checks import check_positive
from rbmtransfer.rl.lspi import LSPIConfig, check_basis, check_config

# In order of preference on a tie: source-informed first, then real target data, then the
# model's own (on IP->L&P dev seed 501 model episodes and real data tied in the model, and
# gave 6 and 3000 real steps).
CANDIDATES = ("transferred", "mixed", "target_data", "model_episodes")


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


def check_settings(st: GuardSettings) -> GuardSettings:
    """Clear errors for bad settings (at factory time)."""
    if not isinstance(st, GuardSettings):
        raise ValueError(f"settings must be a GuardSettings, got {type(st).__name__}")
    if not isinstance(st.enabled, bool):
        raise ValueError(f"settings.enabled must be True or False, got {st.enabled!r}")
    for f in ("lspi_iterations", "n_starts", "horizon", "model_envs"):
        check_positive(f"settings.{f}", getattr(st, f), integer=True)
    if st.n_solve is not None:
        check_positive("settings.n_solve", st.n_solve, integer=True)
    mix = st.mix_fraction
    if isinstance(mix, bool) or not isinstance(mix, (int, float)) or not 0 < mix < 1:
        raise ValueError(f"settings.mix_fraction must be a number in (0, 1), got {mix!r}")
    gain = st.min_gain
    if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not (
            0 <= gain < math.inf):
        raise ValueError(f"settings.min_gain must be a finite number >= 0, got {gain!r}")
    cands = tuple(st.candidates) if isinstance(st.candidates, (tuple, list)) else None
    if (not cands or cands[0] != "transferred" or len(set(cands)) != len(cands)
            or len(cands) < 2 or any(c not in CANDIDATES for c in cands)
            or list(cands) != sorted(cands, key=CANDIDATES.index)):
        raise ValueError(f"settings.candidates must be 'transferred' and at least one of "
                         f"{CANDIDATES[1:]}, in that order, got {st.candidates!r}")
    return st._replace(candidates=cands)


def check_learner(learner, target) -> None:
    if not isinstance(learner, GuardLearner):
        raise ValueError(f"learner must be a GuardLearner(basis, config), got "
                         f"{type(learner).__name__}")
    check_basis(learner.basis, target.state_dim)
    if not isinstance(learner.config, LSPIConfig):
        raise ValueError(f"learner.config must be an LSPIConfig, got "
                         f"{type(learner.config).__name__}")
    check_config(learner.config)
