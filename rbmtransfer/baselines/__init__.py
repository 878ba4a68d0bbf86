"""Baselines: the hand-coded and the sparse-coded inter-task mappings."""
from rbmtransfer.baselines.hand_coded import HandCodedState, hand_coded_mapping
from rbmtransfer.baselines.sparse_mapping import (
    SparseMappingConfig,
    SparseMappingState,
    sparse_coded_mapping,
)

__all__ = ["HandCodedState", "SparseMappingConfig", "SparseMappingState", "hand_coded_mapping",
           "sparse_coded_mapping"]
