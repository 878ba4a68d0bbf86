"""Mapping learners that find the inter-task correspondence from the target's own dynamics.

The paper's three-way RBMs learn from randomly re-paired source and target triplets, so
nothing in their objective ties a source triplet to a target one. The learners here use the
signal that random pairing throws away: a model of the target task's dynamics, fitted on the
same random target triplets, judges how well a candidate correspondence explains the source
transitions. Each learner is an `rbmtransfer.mapping.Mapping` (`fit(key, source, target)`,
`apply(key, state, source)`), pure, jittable and vmappable like the RBM mappings.

- `ridge_dynamics`: the target dynamics model (`dynamics`).
- `search_mapping`, `master_mapping`: the discrete MASTER-style search (`search`).
- `refined_mapping`: a continuous affine map refined from the search's best candidates
  (`refine`).
- `paired_rbm_mapping`: the paper's FTrRBM trained on pairs proposed by a learned mapping
  (`paired`).
- `model_task`: the fitted target model as a task (the search's default fallback runs
  random episodes in it).
- `statemap`: the map representation and the scores.
- `guarded_mapping`: a guard over any mapping that judges its samples from target data (`guard`).
"""
from rbmtransfer.align import dynamics, guard, model_task, paired, refine, search, statemap
from rbmtransfer.align.dynamics import DynamicsModel, RidgeDynamics, ridge_dynamics
from rbmtransfer.align.guard import (
                                     GuardDecision,
                                     GuardLearner,
                                     GuardSettings,
                                     GuardState,
                                     describe_guard,
                                     guarded_mapping,
)
from rbmtransfer.align.model_task import ModelTaskParams
from rbmtransfer.align.paired import PairedState, nearest_rows, paired_rbm_mapping
from rbmtransfer.align.refine import RefinedState, refined_mapping
from rbmtransfer.align.search import (
                                      Correspondence,
                                      SearchState,
                                      candidate_family,
                                      describe,
                                      master_mapping,
                                      search_mapping,
)
from rbmtransfer.align.statemap import StateMap

__all__ = [
    "GuardDecision", "GuardLearner", "GuardSettings", "GuardState", "describe_guard", "guard",
    "guarded_mapping",
    "Correspondence", "DynamicsModel", "ModelTaskParams", "PairedState", "RefinedState",
    "RidgeDynamics", "SearchState", "StateMap", "candidate_family", "describe", "dynamics",
    "master_mapping", "model_task", "nearest_rows", "paired", "paired_rbm_mapping", "refine",
    "refined_mapping", "ridge_dynamics", "search", "search_mapping", "statemap",
]
