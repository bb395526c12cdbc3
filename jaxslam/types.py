"""Shared pytrees: the containers every filter, simulator and loader speaks.

`SimData` holds the runs of a data file (simulated or loaded) as NumPy
arrays; `Scenario` is a simulation set-up (see jaxslam.sim).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import numpy as np
from jaxtyping import ArrayLike, Int

from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel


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


class MixtureUse(NamedTuple):
    """How full a mixture filter's fixed-capacity mixtures are after a step: components ()
    int32, the most non-empty components a particle holds; capped () bool: the capacity
    cap dropped a merged component of some particle (of any weight)."""

    components: jax.Array
    capped: jax.Array


class InformationSparsity(NamedTuple):
    """The fill-in of an information filter's information matrix Y at a step.

    nonzeros () int32: entries of Y with magnitude above 1e-9 of its largest
    diagonal entry (over the active rows and columns); entries () int32: the
    active rows times the active columns (the count a dense matrix would have).
    """

    nonzeros: jax.Array
    entries: jax.Array


class SimData(NamedTuple):
    """Simulated (or loaded) runs; the data-file arrays of jaxslam.

    controls (R, T, m), z (R, T, K, 2), valid (R, T, K), label (R, T, K),
    initial_pose (R, 3), truth_pose (R, T, 3), landmarks (R, L, 2), dt [s].
    """

    controls: np.ndarray
    z: np.ndarray
    valid: np.ndarray
    label: np.ndarray
    initial_pose: np.ndarray
    truth_pose: np.ndarray | None
    landmarks: np.ndarray | None
    dt: float

    @property
    def observations(self) -> Observations:
        return Observations(self.z, self.valid, self.label)

    @property
    def runs(self) -> int:
        return int(self.controls.shape[0])

    @property
    def steps(self) -> int:
        return int(self.controls.shape[1])

    def select(self, runs: slice | Int[ArrayLike, " r"]) -> "SimData":
        """The runs at the given indices (a slice or an index array)."""
        pick = lambda a: None if a is None else a[runs]  # noqa: E731
        return SimData(*(pick(a) for a in self[:-1]), self.dt)


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """A simulation set-up: everything needed to simulate runs (jaxslam.sim).

    controls (T, m) noise-free controls; truth_pose (T, 3) the pose after
    applying controls[t] (the same in every run; runs differ in control
    noise, sensor noise, detections and clutter); landmarks (L, 2) [m];
    initial_pose (3,), initial_cov (3, 3); dt [s]; noise standard deviations
    named after the two controls and the two measurement components:
    sigma_v, sigma_w (speed and turn rate for the unicycle; speed and
    steering angle for the bicycle), sigma_r [m], sigma_b [rad]; max_obs K
    slots per scan; obs_every: observe after every `obs_every`-th control
    step; truncate_nearest: keep the K nearest detections (by design, e.g.
    `bench`) rather than requiring K to hold every visible landmark;
    detection_prob and clutter_rate (mean Poisson clutter points per scan);
    gates: the (pairing, new-landmark) squared Mahalanobis gates of unknown
    association that the scenario's reference uses (None: the library's
    defaults).
    """

    name: str
    motion: MotionModel
    sensor: SensorModel
    landmarks: np.ndarray
    controls: np.ndarray
    truth_pose: np.ndarray
    initial_pose: np.ndarray
    initial_cov: np.ndarray
    dt: float
    sigma_v: float
    sigma_w: float
    sigma_r: float
    sigma_b: float
    max_obs: int
    obs_every: int = 1
    truncate_nearest: bool = True
    detection_prob: float = 1.0
    clutter_rate: float = 0.0
    gates: tuple[float, float] | None = None

    @property
    def steps(self) -> int:
        return int(self.controls.shape[0])

    @property
    def control_cov(self) -> np.ndarray:
        return np.diag([self.sigma_v**2, self.sigma_w**2])

    @property
    def meas_cov(self) -> np.ndarray:
        return np.diag([self.sigma_r**2, self.sigma_b**2])

    def noise(self) -> dict[str, float]:
        return {"sigma_v": self.sigma_v, "sigma_w": self.sigma_w, "sigma_r": self.sigma_r, "sigma_b": self.sigma_b}

    def truncated(self, steps: int | None) -> "Scenario":
        """The same scenario limited to its first `steps` steps."""
        if steps is None or steps == self.steps:
            return self
        if not 1 <= steps <= self.steps:
            raise ValueError(f"scenario {self.name!r} has {self.steps} steps; cannot run {steps}")
        return dataclasses.replace(self, controls=self.controls[:steps], truth_pose=self.truth_pose[:steps])
