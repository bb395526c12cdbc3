"""Data association: gating, nearest neighbour, joint compatibility (JCBB)."""

from jaxslam.association.gating import (
    BAILEY_GATE_AUGMENT,
    BAILEY_GATE_REJECT,
    NEW,
    REJECT,
    chi2_gate,
    difference_residual,
    innovation_covariances,
    pairwise_mahalanobis_sq,
    pairwise_residuals,
    unpaired_labels,
    wrap_bearing_residual,
)
from jaxslam.association.jcbb import DEFAULT_MAX_NODES, JCBBResult, jcbb
from jaxslam.association.nn import nearest_neighbour

__all__ = [
    "BAILEY_GATE_AUGMENT",
    "BAILEY_GATE_REJECT",
    "DEFAULT_MAX_NODES",
    "JCBBResult",
    "NEW",
    "REJECT",
    "chi2_gate",
    "difference_residual",
    "innovation_covariances",
    "jcbb",
    "nearest_neighbour",
    "pairwise_mahalanobis_sq",
    "pairwise_residuals",
    "unpaired_labels",
    "wrap_bearing_residual",
]
