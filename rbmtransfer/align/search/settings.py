"""`SearchSettings`: the static settings of the search, their checks, and what
`search="auto"` resolves to for given state widths."""
from __future__ import annotations

import math
from typing import NamedTuple

from rbmtransfer._checks import (
    check_choice,
    check_fields,
    is_count,
    is_count_or_zero,
    is_number,
)
from rbmtransfer.align.fallback import FALLBACKS, VERDICTS


class SearchSettings(NamedTuple):
    """The static settings of `search_mapping` (hashable; the README says how they were
    chosen).

    Attributes:
        reward_aware: choose lexicographically by reward agreement, then dynamics error;
          False: dynamics error alone.
        coarse_scales: common scales every discrete candidate is scored at first.
        fine_octaves: half-width (octaves) of each variable's first half-octave scale grid
          in the second stage (0: no per-variable scale fit).
        sweeps: coordinate-descent sweeps over the variables in the second stage (after the
          first, eighth-octave steps over half an octave either side).
        n_top: discrete candidates carried into the second stage (kept in `state.top`).
        tolerance: reward-agreement band of the lexicographic choice, in [0, 0.5).
        max_null_ratio: `state.informative` is `score / null_score < max_null_ratio`.
        n_score_rows: random source triplets the candidates are scored on.
        next_state: "mapped" (the source's `s'` mapped, the unmapped target variables
          completed by the target model) or "model" (the target model's `s'`).
        fallback: what `apply` returns when the fit is not informative:
          "model_episodes", "real" or "off" (`rbmtransfer.align.fallback`).
        target_outcome: what "good in the target" means for the reward agreement:
          "terminated" (not terminated) or "reward" (reward above the data's midrange).
        ambiguity_margin: `state.ambiguous` when the runner-up's lexicographic score is
          within this fraction of the choice's (`is_ambiguous`).
        verdict: when the fallback replaces the transfer (`fallback.VERDICTS`):
          "informative" (the fit fails its null) or "trusted" (it fails its null or is
          ambiguous). The default is "informative": on IP->CP the flag trips on fits whose
          transfer works, so refusing them is the user's call.
        search: which (slots, signs) the scale fit starts from: "exhaustive" (the whole
          `candidate_family`), "matched" (`matched_family`: the `n_top` assignments whose
          coupling invariants match best, with their signs; polynomial in the state
          widths), "beam" (`beam_search`: partial assignments scored by the dynamics,
          polynomial too; also maps a source with more state variables than the target,
          dropping the rest) or "auto" (exhaustive up to `max_exhaustive` (slots, signs)
          state maps, which covers every pair of up to 4 variables, else matched; a wider
          source is refused, since dropping variables is the user's call).
        beam_width: partial assignments the beam (or the matching's beam) keeps per step
          (narrower beams lose the right one: a partial map is judged with the other
          variables unknown).
        max_exhaustive: the most (slots, signs) state maps "auto" enumerates.
        spread_scales: the coarse stage also scores every common scale times each
          variable's spread ratio (target state spread over source state spread), so that
          variables whose scales differ widely are within reach.
        polish_steps: Adam steps on the log-scales of the best finalist and its runner-up
          of their dynamics error after the grid sweeps (0: none). The grid's
          eighth-octave steps leave coupled scales (a position and its velocity) up to 20%
          off; a polished scale is kept only where the lexicographic score improves.
        polish_lr: the polish's Adam learning rate (in log-scale units).
    """
    reward_aware: bool = True
    coarse_scales: tuple = (0.25, 0.5, 1.0, 2.0, 4.0)
    fine_octaves: float = 2.0
    sweeps: int = 3
    n_top: int = 8
    tolerance: float = 0.005
    max_null_ratio: float = 0.5
    n_score_rows: int = 600
    next_state: str = "mapped"
    fallback: str = "model_episodes"
    target_outcome: str = "terminated"
    ambiguity_margin: float = 0.1
    verdict: str = "informative"
    search: str = "auto"
    beam_width: int = 64
    max_exhaustive: int = 512
    spread_scales: bool = True
    polish_steps: int = 30
    polish_lr: float = 0.05


# How the discrete candidates are found (`SearchSettings.search`).
SEARCHES = ("auto", "exhaustive", "matched", "beam")


# MASTER's own form: scale 1, dynamics error alone (`master_mapping`).
MASTER_SETTINGS = SearchSettings(reward_aware=False, coarse_scales=(1.0,), fine_octaves=0.0,
                                 spread_scales=False, polish_steps=0)


def check_settings(settings: SearchSettings) -> SearchSettings:
    """The settings, checked whole (at factory time, before any trace); `coarse_scales` as
    floats. Raises a ValueError naming the first bad field and what it expects."""
    check_fields(settings, SearchSettings, _settings_rules)
    check_choice("next_state", settings.next_state, ("mapped", "model"))
    check_choice("target_outcome", settings.target_outcome, ("terminated", "reward"))
    check_choice("fallback", settings.fallback, FALLBACKS)
    check_choice("search", settings.search, SEARCHES)
    check_choice("verdict", settings.verdict, tuple(VERDICTS))
    return settings._replace(coarse_scales=tuple(float(s) for s in settings.coarse_scales))


def _scales(x) -> tuple:
    return tuple(x) if isinstance(x, (tuple, list)) else ()


def _settings_rules(st: SearchSettings):
    return (
        ("reward_aware", isinstance(st.reward_aware, bool), "True or False"),
        ("spread_scales", isinstance(st.spread_scales, bool), "True or False"),
        ("coarse_scales", bool(_scales(st.coarse_scales))
         and all(is_number(s) and s > 0 for s in _scales(st.coarse_scales)),
         "a non-empty tuple of positive numbers"),
        ("fine_octaves", is_number(st.fine_octaves) and st.fine_octaves >= 0, "a number >= 0"),
        ("sweeps", is_count(st.sweeps), "a positive integer"),
        ("n_top", is_count(st.n_top), "a positive integer"),
        ("tolerance", is_number(st.tolerance) and 0 <= st.tolerance < 0.5,
         "a number in [0, 0.5)"),
        ("max_null_ratio", is_number(st.max_null_ratio) and st.max_null_ratio > 0,
         "a positive number"),
        ("n_score_rows", is_count(st.n_score_rows), "a positive integer"),
        ("ambiguity_margin", is_number(st.ambiguity_margin) and st.ambiguity_margin >= 0,
         "a number >= 0"),
        ("beam_width", is_count(st.beam_width), "a positive integer"),
        ("max_exhaustive", is_count(st.max_exhaustive), "a positive integer"),
        ("polish_steps", is_count_or_zero(st.polish_steps), "a non-negative integer"),
        ("polish_lr", is_number(st.polish_lr) and st.polish_lr > 0, "a positive number"),
    )


def check_widths(ds: int, dt: int) -> None:
    """Raises when `ds` source state variables cannot map injectively into `dt`."""
    if ds > dt:
        raise ValueError(f"cannot map {ds} source state variables injectively into {dt} target "
                         "variables; the source must not have more state variables than the "
                         "target, or use SearchSettings(search=\"beam\"), which maps each "
                         "target variable from one source variable and drops the rest")


def state_maps(ds: int, dt: int) -> int:
    """The number of (slots, signs) of `candidate_family` (0 when ds > dt): what the coarse
    stage's cost grows with, since the action maps share each state map's rollouts."""
    return math.perm(dt, ds) * 2 ** ds if ds <= dt else 0


def resolve_search(settings: SearchSettings, ds: int, dt: int) -> str:
    """"exhaustive", "matched" or "beam": what `settings.search` means for these widths."""
    if settings.search != "auto":
        return settings.search
    small = state_maps(ds, dt) <= settings.max_exhaustive
    return "exhaustive" if small or ds > dt else "matched"
