"""The per-run loop the NumPy references share: a single-run filter applied to each run in turn."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from jaxtyping import Bool, Float, Int


def each_run(
    filter_one: Callable[..., Any],
    controls: Float[np.ndarray, "R T 2"],
    z: Float[np.ndarray, "R T K 2"],
    valid: Bool[np.ndarray, "R T K"],
    label: Int[np.ndarray, "R T K"],
    prior_means: Float[np.ndarray, "R 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "2 2"],
    meas_cov: Float[np.ndarray, "2 2"],
    **settings: Any,
) -> list:
    """`filter_one(controls, z, valid, label, prior_mean, prior_cov, control_cov, meas_cov, **settings)`
    on each run in turn: the run inputs with a leading run axis R, prior_means (R, 3); the
    results, one per run."""
    return [filter_one(controls[i], z[i], valid[i], label[i], prior_means[i], prior_cov, control_cov, meas_cov, **settings) for i in range(len(controls))]
