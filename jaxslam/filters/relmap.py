"""The robocentric relative-map EKF (A. Mourikis and S. Roumeliotis, the analytic upper bounds on
SLAM covariance, Sec. III-A, Eqs. 1-10), with known association.

State: the landmarks' positions in the robot frame (the relative map), and
the world frame seen from the robot, o = (o_p, o_th): the world origin's
position o_p in the robot frame and its heading o_th relative to the robot,
as in robocentric mapping (Castellanos, Martinez-Cantin, Tardos, Neira,
"Robocentric map joining: improving the consistency of EKF-SLAM", RAS 55,
2007). The paper's filter has the landmarks alone; the world frame is carried
so that the pose comes out in the world frame (pose = the inverse of o),
and it changes nothing else: it is never observed and no landmark depends
on it, so the landmarks' estimates and covariances are those of Eqs. 1-10.
Layout over a fixed capacity of L landmarks (n = 2L + 3): o_p (2), then the
landmarks (2L, zero for inactive ones), then o_th; mean (n,), cov (n, n).

One step (`jaxslam.filters.relative_map`):
1. predict: every point (o_p and the active landmarks) moves into the new
   robot frame, p' = C(-dth) (p - d), and o_th' = o_th - dth; P' = Phi P
   Phi^T + G Q G^T (Eqs. 7-10);
2. update with the scan's robot-frame points of the mapped landmarks, H
   selecting them (Eqs. 14-16): no Jacobian and no linearisation error in
   the update;
3. a landmark seen for the first time enters as its measured point, with the
   point's covariance and no correlation with the rest: it needs no pose.
The pose output is the inverse of o with its Jacobian; the map outputs are
in the world frame (each landmark through that pose, with the full
covariance), so the metrics of absolute filters apply.

Shapes: L landmark capacity, K observation slots, n = 2L + 3.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from jaxslam.baselines import numpy_relmap
from jaxslam.filters import ekf
from jaxslam.filters.base import BenchSetup, Built, Family
from jaxslam.filters.ekf import EKFParams
from jaxslam.filters.relative_map import K_ROT, check_models, direct_update, displacement, move_points, predict_covariance, rotation, scan_points
from jaxslam.linalg import symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.sim import bench_scenario
from jaxslam.types import Gaussian, LandmarkMarginals, MapEstimate, NormalisedInnovation, Observations, StepOutput, Truth
from jaxslam.validation import check_int

RelMapParams = EKFParams
"""The noise parameters (control_cov (m, m), meas_cov (2, 2)): those of EKF-SLAM."""


@dataclasses.dataclass(frozen=True)
class RelMapConfig:
    """Static choices of the relative-map EKF (hashable; changing them recompiles).

    motion, sensor: the models (`jaxslam.filters.relative_map.check_models`);
    num_landmarks: map capacity L; dt: step [s]; landmark_outputs: return
    the map at every step, in the world frame and in the robot frame.
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    landmark_outputs: bool = False

    def __post_init__(self):
        check_models(self.motion, self.sensor, "the relative-map EKF")
        check_int("num_landmarks", self.num_landmarks)


class RelMapState(NamedTuple):
    """mean (n,), cov (n, n) (module docstring), active (L,) bool, overflow () int32 (observations that found no slot)."""

    mean: Array
    cov: Array
    active: Array
    overflow: Array


class RelMapOutput(NamedTuple):
    """Per-step summary. core: the pose in the world frame, log_likelihood of the update, overflow;
    innovation: nis, nis_dof; landmarks: the map in the world frame and relative: in the robot
    frame (with config.landmark_outputs, else None)."""

    core: StepOutput
    innovation: NormalisedInnovation
    landmarks: LandmarkMarginals | None = None
    relative: LandmarkMarginals | None = None


def pose_of_origin(origin: Float[Array, " 3"]) -> tuple[Float[Array, " 3"], Float[Array, "3 3"]]:
    """(the pose (3,) whose frame sees the world frame at `origin` (3,) = (o_p, o_th), its Jacobian (3, 3)):
    heading -o_th, position -C(heading) o_p. The map is its own inverse: it also gives the origin a pose sees."""
    heading = -origin[2]
    c = rotation(heading)
    position = -c @ origin[:2]
    top = jnp.concatenate([-c, -(K_ROT.astype(c.dtype) @ position)[:, None]], axis=1)
    return jnp.concatenate([position, heading[None]]), jnp.concatenate([top, jnp.array([[0.0, 0.0, -1.0]], c.dtype)])


def _origin_entries(n: int) -> Array:
    return jnp.array([0, 1, n - 1])


def init(params: RelMapParams, prior: Gaussian, config: RelMapConfig) -> RelMapState:
    """Empty map; the world frame seen from the prior pose (mean (3,), cov (3, 3))."""
    del params
    n = 2 * config.num_landmarks + 3
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    origin, jac = pose_of_origin(jnp.asarray(prior.mean, dtype))
    entries = _origin_entries(n)
    mean = jnp.zeros(n, dtype).at[entries].set(origin)
    cov = jnp.zeros((n, n), dtype).at[entries[:, None], entries[None, :]].set(symmetrize(jac @ jnp.asarray(prior.cov, dtype) @ jac.T))
    return RelMapState(mean, cov, jnp.zeros(config.num_landmarks, bool), jnp.zeros((), jnp.int32))


def predict(params: RelMapParams, state: RelMapState, control: Float[ArrayLike, " m"], config: RelMapConfig) -> RelMapState:
    """Every point moves into the new robot frame (module docstring, 1.)."""
    L = config.num_landmarks
    moved, g = displacement(config.motion, control, config.dt)
    live = jnp.concatenate([jnp.ones(1, bool), state.active])
    points, g_points = move_points(state.mean[: 2 * L + 2].reshape(L + 1, 2), moved, g)
    points = jnp.where(live[:, None], points, 0.0)
    g_full = jnp.concatenate([(g_points * live[:, None, None]).reshape(2 * L + 2, -1), -g[2][None]])
    mean = jnp.concatenate([points.reshape(-1), state.mean[-1:] - moved[2]])
    cov = predict_covariance(state.cov, L + 1, rotation(-moved[2]), g_full, params.control_cov)
    return state._replace(mean=mean, cov=cov)


def _landmark_index(label: Array, num_landmarks: int) -> Array:
    """Entries (K, 2) of the landmarks named by `label` (clipped into range)."""
    return 2 + 2 * jnp.clip(label, 0, num_landmarks - 1)[:, None] + jnp.arange(2)


def _add_landmarks(state: RelMapState, points: Array, noise: Array, obs: Observations, config: RelMapConfig) -> RelMapState:
    """The landmarks seen for the first time (labels unique per scan) enter as their points (module docstring, 3.)."""
    L, n, k = config.num_landmarks, state.mean.shape[0], obs.z.shape[0]
    new = obs.valid & (obs.label >= 0) & (obs.label < L) & ~state.active[jnp.clip(obs.label, 0, L - 1)]
    index = jnp.where(new[:, None], _landmark_index(obs.label, L), n + jnp.arange(2 * k).reshape(k, 2))  # past the end: dropped
    mean = state.mean.at[index.reshape(-1)].set(points.reshape(-1), mode="drop", unique_indices=True)
    cov = state.cov.at[index[:, :, None], index[:, None, :]].set(noise, mode="drop", unique_indices=True)
    return state._replace(mean=mean, cov=cov, active=state.active.at[jnp.where(new, obs.label, L)].set(True, mode="drop"))


def _world_jacobians(state: RelMapState, config: RelMapConfig):
    """(pose (3,), pose Jacobian (3, 3), landmarks in the world frame (L, 2), and the Jacobians of the
    world-frame landmarks: (L, 2, 3) with respect to o = (o_p, o_th), rotation (2, 2) with respect to their own entries)."""
    L = config.num_landmarks
    pose, jac = pose_of_origin(state.mean[_origin_entries(state.mean.shape[0])])
    c = rotation(pose[2])
    turned = state.mean[2 : 2 * L + 2].reshape(L, 2) @ c.T
    through_pose = jnp.concatenate([jnp.broadcast_to(jnp.eye(2, dtype=c.dtype), (L, 2, 2)), (turned @ K_ROT.T.astype(c.dtype))[:, :, None]], axis=2)
    world = jnp.where(state.active[:, None], pose[:2] + turned, 0.0)
    return pose, jac, world, jnp.einsum("lab,bc->lac", through_pose, jac), c


def world_map(state: RelMapState, config: RelMapConfig) -> LandmarkMarginals:
    """The map in the world frame: means (L, 2), marginal covariances (L, 2, 2) (zero for inactive slots), active (L,)."""
    L, n = config.num_landmarks, state.mean.shape[0]
    _, _, world, through_origin, c = _world_jacobians(state, config)
    entries = jnp.concatenate([jnp.broadcast_to(_origin_entries(n), (L, 3)), _landmark_index(jnp.arange(L), L)], axis=1)  # (L, 5)
    jac = jnp.concatenate([through_origin, jnp.broadcast_to(c, (L, 2, 2))], axis=2)  # (L, 2, 5)
    sub = state.cov[entries[:, :, None], entries[:, None, :]]
    covs = jnp.einsum("lab,lbc,ldc->lad", jac, sub, jac) * state.active[:, None, None]
    return LandmarkMarginals(world, symmetrize(covs), state.active)


def relative_map(state: RelMapState, config: RelMapConfig) -> LandmarkMarginals:
    """The map in the robot frame: means (L, 2), marginal covariances (L, 2, 2), active (L,)."""
    L = config.num_landmarks
    blocks = state.cov[2 : 2 * L + 2, 2 : 2 * L + 2].reshape(L, 2, L, 2)
    return LandmarkMarginals(state.mean[2 : 2 * L + 2].reshape(L, 2), jnp.einsum("iaib->iab", blocks), state.active)


def step(
    params: RelMapParams, state: RelMapState, control: Float[ArrayLike, " m"], obs: Observations, key: PRNGKeyArray | None = None, *, config: RelMapConfig
) -> tuple[RelMapState, RelMapOutput]:
    """One predict / update / add cycle (module docstring); `key` is unused."""
    del key
    L, n = config.num_landmarks, state.mean.shape[0]
    state = predict(params, state, control, config)
    points, noise = scan_points(config.sensor, obs.z, params.meas_cov)
    in_map = obs.valid & (obs.label >= 0) & (obs.label < L)
    updating = in_map & state.active[jnp.clip(obs.label, 0, L - 1)]
    mean, cov, nis, dof, loglik = direct_update(state.mean, state.cov, _landmark_index(obs.label, L), points, noise, updating)
    overflow = jnp.sum(obs.valid & (obs.label >= L)).astype(jnp.int32)
    state = _add_landmarks(RelMapState(mean, cov, state.active, state.overflow + overflow), points, noise, obs, config)
    pose, jac = pose_of_origin(state.mean[_origin_entries(n)])
    entries = _origin_entries(n)
    pose_cov = symmetrize(jac @ state.cov[entries[:, None], entries[None, :]] @ jac.T)
    maps = (world_map(state, config), relative_map(state, config)) if config.landmark_outputs else (None, None)
    return state, RelMapOutput(StepOutput(pose, pose_cov, loglik, overflow), NormalisedInnovation(nis, dof), *maps)


def final_map(state: RelMapState, config: RelMapConfig) -> MapEstimate:
    """The map in the world frame: means (L, 2), marginal covs (L, 2, 2), active (L,), and the joint
    covariance (2L, 2L) through the pose (zero for inactive slots)."""
    L, n = config.num_landmarks, state.mean.shape[0]
    _, _, world, through_origin, c = _world_jacobians(state, config)
    jac = jnp.zeros((L, 2, n), c.dtype).at[:, :, _origin_entries(n)].set(through_origin)
    jac = jac.at[jnp.arange(L)[:, None, None], jnp.arange(2)[None, :, None], _landmark_index(jnp.arange(L), L)[:, None, :]].set(jnp.broadcast_to(c, (L, 2, 2)))
    jac = (jac * state.active[:, None, None]).reshape(2 * L, n)
    joint = symmetrize(jac @ state.cov @ jac.T)
    marginals = world_map(state, config)
    return MapEstimate(world, marginals.covs, state.active, joint)


@dataclasses.dataclass(frozen=True)
class RelMap:
    """The relative-map EKF with its config bound: the `jaxslam.filters.base.Filter` of this module."""

    config: RelMapConfig
    name: str = "relmap"
    uses_key: ClassVar[bool] = False
    needs_truth: ClassVar[bool] = False
    labelled_map: ClassVar[bool] = True
    remat: ClassVar[bool] = False

    def check(self, params: RelMapParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        ekf.check_inputs(self.config.motion, params, prior, controls, observations)

    def init(self, params: RelMapParams, prior: Gaussian, key: PRNGKeyArray | None = None) -> RelMapState:
        return init(params, prior, self.config)

    def step(
        self, params: RelMapParams, state: RelMapState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray | None = None, truth: Truth | None = None
    ) -> tuple[RelMapState, RelMapOutput]:
        return step(params, state, control, observations, config=self.config)

    def final_map(self, state: RelMapState) -> MapEstimate:
        return final_map(state, self.config)


def build(config: RelMapConfig, name: str = "relmap") -> RelMap:
    """The filter object of `config` (registry name `name`)."""
    return RelMap(config, name)


VARIANTS = {"relmap": "robocentric relative-map EKF (Mourikis and Roumeliotis), the world frame carried for the pose"}


def make(
    name: str,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
    control_cov: Float[ArrayLike, "m m"],
    meas_cov: Float[ArrayLike, "2 2"],
    *,
    slots: int | None = None,
) -> Built:
    """The relative-map EKF `name` and its params; it has no options."""
    del slots
    if name not in VARIANTS:
        raise ValueError(f"unknown relative-map variant {name!r}; known: {', '.join(VARIANTS)}")
    config = RelMapConfig(motion, sensor, num_landmarks, float(dt))
    return Built(build(config, name), RelMapParams(jnp.asarray(control_cov), jnp.asarray(meas_cov)))


def _numpy_reference(filt: RelMap, params: RelMapParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_relmap` on the first `runs` runs of `data` (SimData), float64."""
    del seed
    c = filt.config
    numpy_relmap.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.label[:runs], data.initial_pose[:runs],
        initial_cov, np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64),
        motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt,
    )  # fmt: skip


FAMILY = Family(VARIANTS, make, (), bench=BenchSetup(scenario=bench_scenario, options=lambda particles, landmarks: {}, reference=_numpy_reference, numpy_runs=10))
"""The relative-map EKF as the registry, the command line and `bench` see it."""
