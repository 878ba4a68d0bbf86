"""The guard's records: what `fit` learns, what `decide` says, and the wrapped mapping."""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax

from rbmtransfer import tasks
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics
from rbmtransfer.guard.settings import GuardConfig, GuardLearner
from rbmtransfer.mapping import Mapping

Array = jax.Array


class GuardState(NamedTuple):
    """What `fit` learns (a pytree; leading seed axis when vmapped).

    Attributes:
        inner: the inner mapping's state.
        model: the target `RidgeDynamics` fitted on the target triplets.
        target_data: [n, 2dt+1] the real random target triplets.
    """
    inner: Any
    model: RidgeDynamics
    target_data: Array


class GuardDecision(NamedTuple):
    """Why `decide` kept the set it kept (a pytree; leading seed axis when vmapped).

    Attributes:
        choice: [] int32 index into `CANDIDATES`.
        rule: [] int32, what decided (`RULES`): 0 the model returns (the same choice as
          without the teaching rule); 1 the teaching rule (it excluded a set that cannot teach,
          `teaches`, that the returns alone would have kept); 2 the inner mapping's own
          verdict refused the transfer (`Mapping.verdict`): its output is its fallback's
          samples, so "transferred" and "mixed" were not chosen from.
        enabled: [] bool, False when the guard is off (then only the coverage is filled).
        model_returns: [4] mean return of each candidate's greedy policy in the model (NaN
          for a candidate not in `settings.candidates`; so are the next two).
        model_steps: [4] mean steps before the model's state terminated (or `horizon`).
        rollout_in_box: [4] share of those steps inside the model's data box.
        terminal_fraction: [4] share of terminal rows in each candidate set.
        reward_std: [4] standard deviation of each set's rewards.
        teaches: [4] bool, the set can teach (`coverage`): it holds a terminal row, a reward
          spread or a constant positive reward, and every target action unless every reward
          is positive.
        holds_actions: [4] bool, the set holds a row of each of the target's actions
          (`coverage`; where the guard is off only the first is filled, the rest False).
        real_terminal_fraction: [] the same for the real target triplets ("target_data").
        real_reward_std: [] likewise.
        model_return_noise: [4] half-width of the paired 95% interval of each candidate's
          mean model return minus the best eligible candidate's, over the same starts (a
          candidate within it ties with the best; NaN when the guard is off).
    """
    choice: Array
    rule: Array
    enabled: Array
    model_returns: Array
    model_steps: Array
    rollout_in_box: Array
    terminal_fraction: Array
    reward_std: Array
    teaches: Array
    holds_actions: Array
    real_terminal_fraction: Array
    real_reward_std: Array
    model_return_noise: Array


class GuardedMapping(NamedTuple):
    """A `Mapping` (`name`, `fit`, `apply`) plus `decide(key, state, source,
    target_samples=None) -> (triplets [p, 2dt+1], GuardDecision)` (`apply` is
    `decide(...)[0]`) and `candidates(key, state, source, target_samples=None) -> [4, p,
    2dt+1]`, the sets `decide` chose from. `target_samples` [k, 2dt+1]: the real target
    triplets the user has (`guarded_mapping`). `.mapping` is the plain `Mapping`."""
    name: str
    fit: Callable
    apply: Callable
    decide: Callable
    candidates: Callable

    @property
    def mapping(self) -> Mapping:
        return Mapping(self.name, self.fit, self.apply)


class GuardStatic(NamedTuple):
    """The static parts of one `guarded_mapping` (what its pure functions close over)."""
    mapping: Any
    target: Any
    target_params: Any
    learner: GuardLearner
    settings: GuardConfig
    model: DynamicsModel
    num_actions: int
    name: str

    @property
    def width(self) -> int:
        return 2 * self.target.state_dim + 1

    def label(self, triplets: Array):
        return tasks.label(triplets, self.target, self.target_params)
