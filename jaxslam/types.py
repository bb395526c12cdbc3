"""Shared pytrees: the containers every filter, simulator and loader speaks."""

from __future__ import annotations

from typing import NamedTuple

import jax


class Observations(NamedTuple):
    """The measurements of one scan (or a batch of scans, with leading axes).

    z:     (..., K, 2) measurement per slot (range [m], bearing [rad] for the
           range-bearing sensor).
    valid: (..., K) bool, True where the slot holds a measurement.
    label: (..., K) int32, true landmark index, -1 for clutter or unknown.
           Filters that solve association themselves ignore it.
    """

    z: jax.Array
    valid: jax.Array
    label: jax.Array


class Gaussian(NamedTuple):
    """A Gaussian density: mean (..., n), cov (..., n, n)."""

    mean: jax.Array
    cov: jax.Array


class MapEstimate(NamedTuple):
    """A filter's map: L slots (landmarks, or mixture components of a set filter).

    means (L, 2) [m], covs (L, 2, 2) marginal covariances, active (L,) bool
    (the slots that hold an estimated landmark); joint_cov (2L, 2L) the joint
    map covariance where the filter keeps one (EKF family), else None;
    weights (L,) the PHD weights of a set filter's components, else None.
    """

    means: jax.Array
    covs: jax.Array
    active: jax.Array
    joint_cov: jax.Array | None = None
    weights: jax.Array | None = None


class Truth(NamedTuple):
    """The true states given to a filter that linearises at them (`Filter.needs_truth`).

    pose: (3,) the true pose after the step (over a run: (T, 3)); landmarks: (L, 2) [m].
    """

    pose: jax.Array
    landmarks: jax.Array


class StepOutput(NamedTuple):
    """What every filter reports at every step.

    pose_mean (D,), pose_cov (D, D): the pose estimate; log_likelihood ():
    the filter's estimate of log p(z_t | z_1:t-1) (0 for a step without
    measurements); overflow () int32: what the step lost to the map's
    capacity (observations, or landmark-weight mixture components).
    """

    pose_mean: jax.Array
    pose_cov: jax.Array
    log_likelihood: jax.Array
    overflow: jax.Array


class NormalisedInnovation(NamedTuple):
    """The normalised innovation squared of a step's update (Gaussian filters).

    nis (): nu^T S^-1 nu over the step's updates; nis_dof (): its degrees of
    freedom (2 per updated observation, 0 when none).
    """

    nis: jax.Array
    nis_dof: jax.Array


class ParticleDiagnostics(NamedTuple):
    """A particle filter's weights at a step.

    map_index () int32: the highest-weight particle (index into the state
    after resampling); ess (): effective sample size of the updated weights,
    in [1, N]; resampled () bool.
    """

    map_index: jax.Array
    ess: jax.Array
    resampled: jax.Array


class LandmarkMarginals(NamedTuple):
    """The map at a step: means (L, 2), marginal covs (L, 2, 2), active (L,) bool."""

    means: jax.Array
    covs: jax.Array
    active: jax.Array


class AssociationDecisions(NamedTuple):
    """What a filter that solves data association made of a scan.

    labels (K,) int32: the map slot each observation was given (-1: none);
    created (K,) bool: whether it created its landmark; truncated () bool:
    whether the search stopped at its effort bound.
    """

    labels: jax.Array
    created: jax.Array
    truncated: jax.Array


class GateCount(NamedTuple):
    """gated () int32: observations an innovation gate left out of the step."""

    gated: jax.Array


class LandmarkCount(NamedTuple):
    """count () int32: the number of landmarks a set filter estimates (round of the MAP map's PHD mass)."""

    count: jax.Array
