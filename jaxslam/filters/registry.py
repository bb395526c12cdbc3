"""Filters by name: what the Monte-Carlo runner and the command line build.

A `FilterSpec` bundles a filter's static config, its differentiable params,
`run(params, prior, controls, observations, key) -> (final_state, outputs)`
(outputs carry at least pose_mean, pose_cov, nis, nis_dof, log_likelihood
per step) and `final_map(final_state) -> (means (L, 2), covs (L, 2, 2),
active (L,), joint map cov (2L, 2L) or None)`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax.numpy as jnp

from jaxslam.filters import ekf
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel


@dataclasses.dataclass(frozen=True)
class FilterSpec:
    name: str
    config: Any
    params: Any
    run: Callable
    final_map: Callable


def _make_ekf(motion, sensor, num_landmarks, dt, control_cov, meas_cov, *, joseph=False):
    config = ekf.EKFConfig(motion, sensor, num_landmarks, float(dt), joseph=joseph, landmark_outputs=False)
    params = ekf.EKFParams(jnp.asarray(control_cov), jnp.asarray(meas_cov))
    return FilterSpec("ekf", config, params, functools.partial(ekf.run, config=config), functools.partial(ekf.final_map, config=config))


FILTERS: dict[str, Callable[..., FilterSpec]] = {"ekf": _make_ekf}


def make_filter(
    name: str, motion: MotionModel, sensor: SensorModel, num_landmarks: int, dt: float, control_cov, meas_cov, **options
) -> FilterSpec:
    """Build the named filter for the given models, map capacity and noise covariances."""
    if name not in FILTERS:
        raise ValueError(f"unknown filter {name!r}; known filters: {', '.join(sorted(FILTERS))}")
    if num_landmarks < 1:
        raise ValueError(f"the map capacity must be positive, got {num_landmarks}")
    return FILTERS[name](motion, sensor, num_landmarks, dt, control_cov, meas_cov, **options)
