"""The transfer guard: judges a mapping's transferred samples from target data only.

A mapping can be right and its samples still useless: source policy samples that never reach
the target's failure region hold no terminal row, and LSPI learns nothing about failure from
them. `guarded_mapping` wraps any `rbmtransfer.mapping.Mapping`; its `decide` compares the
transferred set with real target data and model episodes in a target model fitted on the
random target triplets, and keeps the one whose greedy policy does best there; among
returns the model cannot tell apart, one that can teach (`choose`). A transfer the mapping
itself refused (`Mapping.verdict`) is not among them. `describe_guard` says why, in words.
`rank_sources` ranks several candidate sources for one target by what the search and the
guard say of each; `map_set_mapping` transfers through one map or a union of maps, chosen
by what their sets can teach. It sits above `align` (the mappings) and `rl` (the learner it
solves), beside `rbmtransfer.transfer`, which applies it.
"""
from rbmtransfer.guard.choice import SPREAD_RTOL, choose, coverage, paired_noise
from rbmtransfer.guard.describe import describe_guard
from rbmtransfer.guard.episodes import model_episodes
from rbmtransfer.guard.guarded import guarded_mapping
from rbmtransfer.guard.mapset import describe_map_set, map_set_mapping
from rbmtransfer.guard.settings import (
    CANDIDATES,
    RULES,
    SOURCE_INFORMED,
    GuardConfig,
    GuardLearner,
    GuardSettings,
    check_learner,
    check_settings,
)
from rbmtransfer.guard.sources import (
    NONE,
    SourceCandidate,
    SourceRanking,
    SourceRecord,
    rank_sources,
    source_record,
)
from rbmtransfer.guard.sources_rank import rank_records, source_words
from rbmtransfer.guard.state import GuardDecision, GuardedMapping, GuardState

__all__ = [
    "CANDIDATES", "NONE", "RULES", "SOURCE_INFORMED", "SPREAD_RTOL", "GuardConfig",
    "GuardDecision", "GuardLearner", "GuardSettings", "GuardState", "GuardedMapping",
    "SourceCandidate", "SourceRanking", "SourceRecord", "check_learner", "check_settings",
    "choose", "coverage", "describe_guard", "describe_map_set", "guarded_mapping",
    "map_set_mapping", "model_episodes", "paired_noise", "rank_records", "rank_sources",
    "source_record", "source_words",
]
