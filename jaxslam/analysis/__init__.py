"""Analysis of filter runs: consistency tests (NEES, NIS), accuracy metrics and rigid alignment."""

from jaxslam.analysis.alignment import Alignment, rigid_alignment
from jaxslam.analysis.association import AssociationCounts, association_accuracy
from jaxslam.analysis.consistency import (
    Chi2Test,
    average_over_runs,
    chi2_average_test,
    chi2_bounds,
    consistency_summary,
    departure_time,
    landmark_nees,
    map_nees,
    nees,
    pose_error,
    pose_nees,
    position_nees,
    wrap_angle,
)
from jaxslam.analysis.metrics import (
    GospaResult,
    OspaResult,
    gospa,
    gospa_batch,
    ospa,
    ospa_batch,
    rmse_over_time,
    rmse_overall,
)

__all__ = [
    "Alignment",
    "rigid_alignment",
    "AssociationCounts",
    "association_accuracy",
    "Chi2Test",
    "average_over_runs",
    "chi2_average_test",
    "chi2_bounds",
    "consistency_summary",
    "departure_time",
    "landmark_nees",
    "map_nees",
    "nees",
    "pose_error",
    "pose_nees",
    "position_nees",
    "wrap_angle",
    "GospaResult",
    "OspaResult",
    "gospa",
    "gospa_batch",
    "ospa",
    "ospa_batch",
    "rmse_over_time",
    "rmse_overall",
]
