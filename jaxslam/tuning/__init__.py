"""Gradient-based noise tuning: parameterisations, objectives, optax fitting."""

from jaxslam.tuning.fit import FitResult, fit
from jaxslam.tuning.objectives import OBJECTIVES, Batch, get_objective, make_batch, objective_values
from jaxslam.tuning.parameters import (
    NOISE_NAMES,
    CholeskyLogDiag,
    Log,
    Logit,
    Parameterisation,
    Softplus,
    noise_covariances,
    noise_parameterisation,
)

__all__ = [
    "NOISE_NAMES",
    "OBJECTIVES",
    "Batch",
    "CholeskyLogDiag",
    "FitResult",
    "Log",
    "Logit",
    "Parameterisation",
    "Softplus",
    "fit",
    "get_objective",
    "make_batch",
    "noise_covariances",
    "noise_parameterisation",
    "objective_values",
]
