"""Data association: gating, nearest neighbour, joint compatibility (JCBB), ranked assignment."""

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
from jaxslam.association.gibbs import gibbs_assignments
from jaxslam.association.jcbb import DEFAULT_MAX_NODES, JCBBResult, jcbb
from jaxslam.association.nn import nearest_neighbour
from jaxslam.association.phd_costs import assignment_cost_matrix, phd_assignment_costs
from jaxslam.association.ranked import Assignment, RankedAssignments, assignment_cost, linear_assignment, murty

__all__ = [
    "Assignment",
    "BAILEY_GATE_AUGMENT",
    "BAILEY_GATE_REJECT",
    "DEFAULT_MAX_NODES",
    "JCBBResult",
    "NEW",
    "REJECT",
    "RankedAssignments",
    "assignment_cost",
    "assignment_cost_matrix",
    "chi2_gate",
    "difference_residual",
    "gibbs_assignments",
    "innovation_covariances",
    "jcbb",
    "linear_assignment",
    "murty",
    "nearest_neighbour",
    "pairwise_mahalanobis_sq",
    "pairwise_residuals",
    "phd_assignment_costs",
    "unpaired_labels",
    "wrap_bearing_residual",
]
