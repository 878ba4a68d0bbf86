"""`SearchConfig`: the static settings of the search, their rules, and what
`search="auto"` resolves to for given state widths."""
from __future__ import annotations

import math

from rbmtransfer._config import (
    check,
    count,
    field,
    flag,
    in_interval,
    in_range,
    one_of,
    positive,
    positive_int,
    record,
    tuple_of,
)
from rbmtransfer.align.fallback import FALLBACKS, VERDICTS

# How the discrete candidates are found (`SearchConfig.search`).
SEARCHES = ("auto", "exhaustive", "matched", "beam")


def _floats(scales) -> tuple:
    return tuple(float(s) for s in scales)


@record
class SearchConfig:
    """The static settings of `search_mapping` (hashable; docs/design.md says how they were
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
    reward_aware: bool = field(True, flag, static=True)
    coarse_scales: tuple = field((0.25, 0.5, 1.0, 2.0, 4.0), tuple_of(positive), static=True,
                                 convert=_floats)
    fine_octaves: float = field(2.0, in_range(0.0), static=True)
    sweeps: int = field(3, positive_int, static=True)
    n_top: int = field(8, positive_int, static=True)
    tolerance: float = field(0.005, in_interval(0.0, 0.5, "[)"), static=True)
    max_null_ratio: float = field(0.5, positive, static=True)
    n_score_rows: int = field(600, positive_int, static=True)
    next_state: str = field("mapped", one_of("mapped", "model"), static=True)
    fallback: str = field("model_episodes", one_of(*FALLBACKS), static=True)
    target_outcome: str = field("terminated", one_of("terminated", "reward"), static=True)
    ambiguity_margin: float = field(0.1, in_range(0.0), static=True)
    verdict: str = field("informative", one_of(*VERDICTS), static=True)
    search: str = field("auto", one_of(*SEARCHES), static=True)
    beam_width: int = field(64, positive_int, static=True)
    max_exhaustive: int = field(512, positive_int, static=True)
    spread_scales: bool = field(True, flag, static=True)
    polish_steps: int = field(30, count, static=True)
    polish_lr: float = field(0.05, positive, static=True)


# The old name, which users' code may use.
SearchSettings = SearchConfig

# MASTER's own form: scale 1, dynamics error alone (`master_mapping`).
MASTER_SETTINGS = SearchConfig(reward_aware=False, coarse_scales=(1.0,), fine_octaves=0.0,
                               spread_scales=False, polish_steps=0)


def check_settings(settings: SearchConfig, name: str = "settings") -> SearchConfig:
    """The settings, checked whole by their rules (at factory time, before any trace);
    `coarse_scales` as floats. Raises a ValueError naming the first bad field
    (`settings.n_top must be ...`) and what it expects."""
    return check(settings, SearchConfig, name)


def check_widths(ds: int, dt: int) -> None:
    """Raises when `ds` source state variables cannot map injectively into `dt`."""
    if ds > dt:
        raise ValueError(f"cannot map {ds} source state variables injectively into {dt} target "
                         "variables; the source must not have more state variables than the "
                         "target, or use SearchConfig(search=\"beam\"), which maps each "
                         "target variable from one source variable and drops the rest")


def state_maps(ds: int, dt: int) -> int:
    """The number of (slots, signs) of `candidate_family` (0 when ds > dt): what the coarse
    stage's cost grows with, since the action maps share each state map's rollouts."""
    return math.perm(dt, ds) * 2 ** ds if ds <= dt else 0


def resolve_search(settings: SearchConfig, ds: int, dt: int) -> str:
    """"exhaustive", "matched" or "beam": what `settings.search` means for these widths."""
    if settings.search != "auto":
        return settings.search
    small = state_maps(ds, dt) <= settings.max_exhaustive
    return "exhaustive" if small or ds > dt else "matched"
