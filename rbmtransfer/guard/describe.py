"""`describe_guard`: the guard's decision and its reasons in plain words."""
from __future__ import annotations

import jax
import numpy as np

from rbmtransfer.guard.choice import SPREAD_RTOL
from rbmtransfer.guard.settings import (
    BY_TEACHING,
    CANDIDATES,
    REFUSED_BY_MAPPING,
    SOURCE_INFORMED,
)
from rbmtransfer.guard.state import GuardDecision

# A set without a terminal row: no failure, and on a goal task (Mountain Car, Acrobot) no goal.
NO_END = "never shows the learner a terminal state"


def _refused_by_mapping(d: GuardDecision, used: list[int]) -> str:
    """The first clause where the inner mapping's own verdict refused the transfer."""
    rest = [i for i in used if CANDIDATES[i] not in SOURCE_INFORMED]
    names = " and ".join(CANDIDATES[i] for i in rest)
    return (f"guard REFUSED the transferred set and used the {CANDIDATES[int(d.choice)]} set: "
            f"the mapping itself refused to transfer (its verdict), so its output is its "
            f"fallback's samples, which owe nothing to the source; the guard chose among "
            f"{names} by the model returns"
            + (" (a tie goes to the real target data)" if "target_data" in names else ""))


def _preferred(d: GuardDecision, used: list[int]) -> list[int]:
    """The candidates `choose` prefers in a tie: those that teach, else those that hold every
    action, else all compared."""
    return ([i for i in used if bool(d.teaches[i])]
            or [i for i in used if bool(d.holds_actions[i])] or used)


def _admissible(d: GuardDecision, used: list[int]) -> list[int]:
    """The candidates whose returns `choose` compares (`choice.admissible`): those that hold
    every action or teach without one, else all compared."""
    return [i for i in used if bool(d.holds_actions[i]) or bool(d.teaches[i])] or used


def _cannot_teach(d: GuardDecision, i: int) -> str:
    """Why candidate `i`'s set cannot teach, in words."""
    if not bool(d.holds_actions[i]):
        return (f"the {CANDIDATES[i]} set lacks one of the target's actions and not every "
                f"reward in it is positive (LSPI's ridge leaves a missing action at Q ~ 0, above "
                f"the actions it holds, so the greedy policy takes it)")
    return (f"the {CANDIDATES[i]} set {NO_END} and its reward is a constant 0 (no spread, "
            f"nothing to imitate or to leave)")


def _verdict(d: GuardDecision, used: list[int], no_end: bool) -> str:
    """The first clause of `describe_guard`: what the guard kept, and which rule decided."""
    c = int(d.choice)
    if int(d.rule) == BY_TEACHING:
        preferred = _preferred(d, used)
        out = [i for i in used if i not in preferred]
        other = ("another candidate can" if any(bool(d.teaches[i]) for i in used) else
                 "another holds every action (none can teach)")
        why = (f"by the teaching rule: {'; '.join(_cannot_teach(d, i) for i in out)}; {other}, "
               f"so in a tie of the model returns (within min_gain) the guard passed "
               f"{'it' if len(out) == 1 else 'them'} over")
        return (f"guard kept the transferred set {why}" if c == 0 else
                f"guard REFUSED the transferred set and used the {CANDIDATES[c]} set {why}")
    if int(d.rule) == REFUSED_BY_MAPPING:
        return _refused_by_mapping(d, used)
    best = max(_admissible(d, used), key=lambda i: float(d.model_returns[i]))
    gap = (f"{float(d.model_returns[0]):.3g} against {CANDIDATES[best]}'s "
           f"{float(d.model_returns[best]):.3g}, paired 95% noise +-"
           f"{float(d.model_return_noise[0]):.2g}")
    if c != 0:
        return (f"guard REFUSED the transferred set and used the {CANDIDATES[c]} set by the "
                f"model returns: in the fitted target model the transferred set's policy "
                f"does worse, by more than min_gain and than the noise ({gap})")
    verdict = ("guard kept the transferred set by the model returns: in the fitted target "
               "model its policy does best" if best == 0 else
               f"guard kept the transferred set by the model returns: in the fitted target "
               f"model its policy ties with the best, within min_gain or the noise ({gap})")
    if no_end and bool(d.teaches[0]) and float(d.reward_std[0]) > SPREAD_RTOL:
        verdict += (f"; it shows no terminal state, but its rewards spread (std "
                    f"{float(d.reward_std[0]):.3g}), so LSPI can still rank its states")
    elif no_end and bool(d.teaches[0]):
        verdict += ("; it shows no terminal state, but its reward is a constant other than 0, "
                    "which LSPI's greedy policy imitates (if positive) or uses to leave the "
                    "states the set visited (if negative)")
    elif no_end:
        verdict += ("; it shows no terminal state and no reward spread, but neither does "
                    "any candidate")
    return verdict


def describe_guard(decision: GuardDecision) -> str:
    """The guard's decision and its reasons in plain words (host side, one seed).

    It says which rule decided (`GuardDecision.rule`), whether the transferred set lacks one
    of the target's actions (`GuardDecision.holds_actions`), and never says that the guard
    kept a set together with `NO_END` ("it never shows the learner a terminal state": a
    failure, or on a goal task the goal): a kept set with no terminal row either has a reward
    spread or no candidate teaches, and is worded as such."""
    d = jax.tree.map(np.asarray, decision)
    if d.choice.ndim:
        raise ValueError(f"describe_guard takes one seed's decision, got a choice of shape "
                         f"{d.choice.shape} (index the seed axis first)")
    pct = lambda x: f"{100 * float(x):.1f}%"
    cover = (f"the transferred set holds {pct(d.terminal_fraction[0])} terminal rows and reward "
             f"spread {float(d.reward_std[0]):.3g}, against {pct(d.real_terminal_fraction)} and "
             f"{float(d.real_reward_std):.3g} in the real target samples")
    model_term = d.terminal_fraction[CANDIDATES.index("model_episodes")]
    if bool(d.enabled):
        cover += f" and {pct(model_term)} terminal rows in the model episodes"
    can_end = float(d.real_terminal_fraction) > 0 or (bool(d.enabled) and model_term > 0)
    no_end = float(d.terminal_fraction[0]) == 0 and can_end
    if no_end and not (bool(d.enabled) and int(d.choice) == 0):
        cover += f": it {NO_END}"
    if not bool(d.holds_actions[0]):
        cover += "; it lacks one of the target's actions"
    if not bool(d.enabled):
        return f"guard off: the transferred set is used as it is ({cover})."
    used = [i for i in range(len(CANDIDATES)) if not np.isnan(d.model_returns[i])]
    rets = ", ".join(f"{CANDIDATES[i]} {float(d.model_returns[i]):.3g}" for i in used)
    box = ", ".join(f"{CANDIDATES[i]} {100 * float(d.rollout_in_box[i]):.0f}%" for i in used)
    trust = f"the rollouts' steps inside the model's data box (where it is trusted): {box}"
    verdict = _verdict(d, used, no_end)
    if not any(bool(d.teaches[i]) for i in used):
        full = all(bool(d.holds_actions[i]) for i in used)
        verdict += (" (no candidate teaches: the model returns alone decided)" if full or not
                    any(bool(d.holds_actions[i]) for i in used) else
                    " (no candidate teaches: the model returns decided among the sets that hold"
                    " every action)")
    return f"{verdict} (mean model returns: {rets}); {cover}; {trust}."
