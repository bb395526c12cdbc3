"""The dual-map filter (A. Mourikis and S. Roumeliotis, the analytic upper bounds on SLAM covariance,
Sec. III-B, Eqs. 11-18, and the pose of Sec. IV, Eqs. 27-33), with known association.

State: two copies of the map over a fixed capacity of L landmarks, the
relative map X_R (the landmarks in the robot frame) and the absolute map
X_G (in the world frame), mean (4L,) = (X_R (2L,), X_G (2L,)) and their
joint covariance (4L, 4L); no robot pose. Only the relative copy moves with
the robot (Eq. 11, Phi = diag(I_N kron C(-dth), I), G = (G_R, 0)); the
scans observe it directly (Eq. 14, H = [I 0]), and the absolute copy is
corrected through the correlations of the two (Eqs. 12-16).

The maps start at the first scan that sees at least two landmarks: both
copies of every landmark in it, the relative one the scan's point z_i, the
absolute one g(x, z_i) = p + C(th) z_i at the robot's pose x then, with the
covariance of that pair (Eq. 13 for a pose known exactly, where the absolute
frame is the robot's; here the world frame, so that the pose's prior and the
odometry up to the first scan enter through Tx = dg/dx = [I, K C(th) z_i]).
Until then the pose is dead-reckoned (the EKF's vehicle prediction) and
scans of fewer than two landmarks are not used (the two maps need two
landmarks to define the pose).

The pose (Eqs. 27-33) is the least-squares fit of the two maps over
x = (p, th), e_i = p + C(th) X_R,i - X_G,i (Eq. 29), linearised with
H_th,i = [I, K C(th) X_R,i] (Eq. 33) and H_X = [I_N kron C(th), -I] (Eq. 31):
the pose error is dx = A dX, A = -(H_th^T H_th)^-1 H_th^T H_X, and its
covariance A P A^T. The paper weighs the fit by W^-1, W = H_X P H_X^T
(Eqs. 28, 30, 32: P_xx = (H_th^T W^-1 H_th)^-1). In exact arithmetic W has
rank 3 (every map error the fit sees is a pose error, H_X dX = -H_th dx: the
two maps are estimated as one rigid motion apart), so the weighted problem
is singular; and in the EKF the 2N - 3 near-zero eigenvalues of W are
linearisation artefacts (their Jacobians at different estimates) that W^-1
takes for exact constraints: over 300 steps of `dualmap_square` the weighted
fit's heading variance (with 1e-12 m^2 added to W's diagonal) is 30-99.99 %
below EKF-SLAM's, the unweighted fit's within 5 %. Since the residuals lie in the
range of H_th, every weight gives the same fit in exact arithmetic, and
A P A^T = H_th^+ W H_th^+T is then Eq. 32 (= P_xx for W = H_th P_xx H_th^T);
so the fit here is unweighted, which is exact in closed form (2-D Procrustes:
the heading atan2 of the centred maps' cross and dot products, the position
between their centroids) and needs no inverse of W.

A landmark first seen after the maps started enters with its relative copy
z and its absolute copy g(x^, z) at the fitted pose; the fit's pose error is
a linear function of the state's error, dx = A dX, so the absolute copy's error is Tx A dX + C(th) dz and its covariance
rows follow (the EKF's initialisation through the implicit pose).

Outputs: the fitted pose (dead-reckoned before the maps start) in the world
frame; with `landmark_outputs` the absolute map (world frame) and the
relative map (robot frame) at every step. The dual map and EKF-SLAM with
relative-position observations use every measurement once; they agree up to
linearisation (tests, `dualmap_square`).

Shapes: L landmark capacity, K observation slots, n = 4L.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, PRNGKeyArray

from jaxslam.baselines import numpy_dualmap
from jaxslam.filters import ekf
from jaxslam.filters.base import BenchSetup, Built, Family
from jaxslam.filters.ekf import EKFParams
from jaxslam.filters.relative_map import K_ROT, check_models, direct_update, displacement, move_points, predict_covariance, rotate_leading_blocks, rotation, scan_points
from jaxslam.linalg import inverse_3x3, symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.sim import bench_scenario
from jaxslam.types import Gaussian, LandmarkMarginals, MapEstimate, NormalisedInnovation, Observations, StepOutput, Truth
from jaxslam.validation import check_int

DualMapParams = EKFParams
"""The noise parameters (control_cov (m, m), meas_cov (2, 2)): those of EKF-SLAM."""


@dataclasses.dataclass(frozen=True)
class DualMapConfig:
    """Static choices of the dual-map filter (hashable; changing them recompiles).

    motion, sensor: the models (`jaxslam.filters.relative_map.check_models`);
    num_landmarks: map capacity L; dt: step [s]; landmark_outputs: return both
    maps at every step.
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    landmark_outputs: bool = False

    def __post_init__(self):
        check_models(self.motion, self.sensor, "the dual-map filter")
        check_int("num_landmarks", self.num_landmarks)


class DualMapState(NamedTuple):
    """mean (4L,) = (relative map, absolute map), cov (4L, 4L), active (L,) bool, anchored () bool
    (the maps have started), pose (3,) and pose_cov (3, 3) (dead-reckoned until the maps start,
    then the last fit), overflow () int32 (observations that found no slot)."""

    mean: Array
    cov: Array
    active: Array
    anchored: Array
    pose: Array
    pose_cov: Array
    overflow: Array


class DualMapOutput(NamedTuple):
    """Per-step summary. core: the pose in the world frame (module docstring), log_likelihood of the
    update, overflow; innovation: nis, nis_dof; landmarks: the absolute map and relative: the relative
    map (with config.landmark_outputs, else None)."""

    core: StepOutput
    innovation: NormalisedInnovation
    landmarks: LandmarkMarginals | None = None
    relative: LandmarkMarginals | None = None


class PoseFit(NamedTuple):
    """pose (3,), cov (3, 3) (Eq. 32) and gain (3, 4L): the fit's pose error per state error, dx = gain dX."""

    pose: Array
    cov: Array
    gain: Array


def init(params: DualMapParams, prior: Gaussian, config: DualMapConfig) -> DualMapState:
    """No map yet; the pose is the prior (mean (3,), cov (3, 3))."""
    del params
    n = 4 * config.num_landmarks
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    return DualMapState(
        jnp.zeros(n, dtype), jnp.zeros((n, n), dtype), jnp.zeros(config.num_landmarks, bool), jnp.zeros((), bool),
        jnp.asarray(prior.mean, dtype), jnp.asarray(prior.cov, dtype), jnp.zeros((), jnp.int32),
    )  # fmt: skip


def predict(params: DualMapParams, state: DualMapState, control: Float[ArrayLike, " m"], config: DualMapConfig) -> DualMapState:
    """The relative copy moves into the new robot frame (Eqs. 11-12); the pose is moved by the odometry
    (and its covariance predicted, which counts until the maps start)."""
    L = config.num_landmarks
    moved, g = displacement(config.motion, control, config.dt)
    points, g_points = move_points(state.mean[: 2 * L].reshape(L, 2), moved, g)
    points = jnp.where(state.active[:, None], points, 0.0)
    g_full = jnp.concatenate([(g_points * state.active[:, None, None]).reshape(2 * L, -1), jnp.zeros((2 * L, g.shape[1]), g.dtype)])
    mean = jnp.concatenate([points.reshape(-1), state.mean[2 * L :]])
    cov = predict_covariance(state.cov, L, rotation(-moved[2]), g_full, params.control_cov)
    f, g_pose = config.motion.jacobians(state.pose, control, config.dt)
    pose_cov = symmetrize(f @ state.pose_cov @ f.T + g_pose @ params.control_cov @ g_pose.T)
    return state._replace(mean=mean, cov=cov, pose=config.motion(state.pose, control, config.dt), pose_cov=pose_cov)


def _placement(pose: Array, points: Array) -> tuple[Array, Array, Array]:
    """(absolute positions (K, 2) = p + C(th) z_k of robot-frame points (K, 2) seen from pose (3,),
    their Jacobians Tx (K, 2, 3) with respect to the pose, C(th) (2, 2))."""
    c = rotation(pose[2])
    turned = points @ c.T
    tx = jnp.concatenate([jnp.broadcast_to(jnp.eye(2, dtype=c.dtype), turned.shape + (2,)), (turned @ K_ROT.T.astype(c.dtype))[:, :, None]], axis=2)
    return pose[:2] + turned, tx, c


def _slot_entries(label: Array, use: Array, L: int) -> tuple[Array, Array]:
    """(relative, absolute) entries (K, 2) of the landmarks labelled in the K slots; slots not in
    `use` point past the end, each to its own entry (their writes are dropped)."""
    k = label.shape[0]
    rel = 2 * jnp.clip(label, 0, L - 1)[:, None] + jnp.arange(2)
    past = 4 * L + jnp.arange(4 * k).reshape(2, k, 2)
    return jnp.where(use[:, None], rel, past[0]), jnp.where(use[:, None], 2 * L + rel, past[1])


def _write_block(cov: Array, rel: Array, ab: Array, rel_rel: Array, ab_rel: Array, ab_ab: Array) -> Array:
    """cov with the joint block of K landmarks' two copies written: rel_rel (K, 2, 2) on the diagonal
    (the scan's points are independent), ab_rel (K, 2, 2) between a landmark's copies, ab_ab (K, 2, K, 2)."""
    k = rel.shape[0]
    eye = jnp.eye(k, dtype=cov.dtype)[:, None, :, None]
    index = jnp.concatenate([rel.reshape(-1), ab.reshape(-1)])
    rr = (eye * rel_rel[:, :, None, :]).reshape(2 * k, 2 * k)
    ar = (eye * ab_rel[:, :, None, :]).reshape(2 * k, 2 * k)
    block = jnp.block([[rr, ar.T], [ar, ab_ab.reshape(2 * k, 2 * k)]])
    return cov.at[index[:, None], index[None, :]].set(symmetrize(block), mode="drop", unique_indices=True)


def _start_maps(state: DualMapState, points: Array, noise: Array, seen: Array, label: Array, config: DualMapConfig) -> DualMapState:
    """Both copies of every landmark `seen` in the scan, placed at the dead-reckoned pose (module docstring)."""
    L = config.num_landmarks
    rel, ab = _slot_entries(label, seen, L)
    placed, tx, c = _placement(state.pose, points)
    ab_ab = jnp.einsum("kai,ij,lbj->kalb", tx, state.pose_cov, tx) + jnp.eye(points.shape[0], dtype=c.dtype)[:, None, :, None] * (c @ noise @ c.T)[:, :, None, :]
    mean = state.mean.at[rel.reshape(-1)].set(points.reshape(-1), mode="drop", unique_indices=True).at[ab.reshape(-1)].set(placed.reshape(-1), mode="drop", unique_indices=True)
    cov = _write_block(state.cov, rel, ab, noise, c @ noise, ab_ab)
    active = state.active.at[jnp.where(seen, label, L)].set(True, mode="drop")
    return state._replace(mean=mean, cov=cov, active=active, anchored=jnp.ones((), bool))


def fit_pose(mean: Float[Array, " n"], cov: Float[Array, "n n"], active: Bool[Array, " L"]) -> PoseFit:
    """The pose that best maps the relative copy onto the absolute one (Eqs. 27-33, unweighted, module
    docstring): mean (4L,), cov (4L, 4L), active (L,) the mapped landmarks (at least two)."""
    L = active.shape[0]
    w = active.astype(mean.dtype)
    count = jnp.maximum(jnp.sum(w), 1.0)
    rel, ab = mean[: 2 * L].reshape(L, 2), mean[2 * L :].reshape(L, 2)
    rel_mean, ab_mean = w @ rel / count, w @ ab / count
    r, a = (rel - rel_mean) * w[:, None], ab - ab_mean
    heading = jnp.arctan2(jnp.sum(r[:, 0] * a[:, 1] - r[:, 1] * a[:, 0]), jnp.sum(r * a))
    c = rotation(heading)
    pose = jnp.concatenate([ab_mean - c @ rel_mean, heading[None]])
    _, tx, _ = _placement(pose, rel)
    h = (tx * w[:, None, None]).reshape(2 * L, 3)  # H_th (Eq. 33)
    normal = h.T @ h + jnp.where(jnp.sum(w) >= 2, 0.0, 1.0) * jnp.eye(3, dtype=mean.dtype)  # finite before the maps start
    through = jnp.concatenate([rotate_leading_blocks(h, L, c.T), -h]).T  # H_th^T H_X (3, 4L), H_X = [I_N kron C, -I] (Eq. 31)
    gain = -inverse_3x3(normal)[0] @ through
    return PoseFit(pose, symmetrize(gain @ cov @ gain.T), gain)


def _add_landmarks(state: DualMapState, fit: PoseFit, points: Array, noise: Array, new: Array, label: Array, config: DualMapConfig) -> DualMapState:
    """The landmarks first seen after the maps started: relative copy z, absolute copy at the fitted pose (module docstring)."""
    L = config.num_landmarks
    rel, ab = _slot_entries(label, new, L)
    placed, tx, c = _placement(fit.pose, points)
    rows = jnp.einsum("kai,in->kan", tx, fit.gain @ state.cov).reshape(-1, state.cov.shape[0])  # absolute copy error Tx A dX: its covariance rows
    cov = state.cov.at[ab.reshape(-1)].set(rows, mode="drop", unique_indices=True).at[:, ab.reshape(-1)].set(rows.T, mode="drop", unique_indices=True)
    ab_ab = jnp.einsum("kai,ij,lbj->kalb", tx, fit.cov, tx) + jnp.eye(points.shape[0], dtype=c.dtype)[:, None, :, None] * (c @ noise @ c.T)[:, :, None, :]
    cov = _write_block(cov, rel, ab, noise, c @ noise, ab_ab)
    mean = state.mean.at[rel.reshape(-1)].set(points.reshape(-1), mode="drop", unique_indices=True).at[ab.reshape(-1)].set(placed.reshape(-1), mode="drop", unique_indices=True)
    return state._replace(mean=mean, cov=cov, active=state.active.at[jnp.where(new, label, L)].set(True, mode="drop"))


def maps(state: DualMapState, config: DualMapConfig) -> tuple[LandmarkMarginals, LandmarkMarginals]:
    """(the absolute map (world frame), the relative map (robot frame)): means (L, 2), marginal covs (L, 2, 2), active (L,)."""
    L = config.num_landmarks
    blocks = jnp.einsum("iaib->iab", state.cov.reshape(2 * L, 2, 2 * L, 2))
    means = state.mean.reshape(2 * L, 2)
    return LandmarkMarginals(means[L:], blocks[L:], state.active), LandmarkMarginals(means[:L], blocks[:L], state.active)


def step(
    params: DualMapParams, state: DualMapState, control: Float[ArrayLike, " m"], obs: Observations, key: PRNGKeyArray | None = None, *, config: DualMapConfig
) -> tuple[DualMapState, DualMapOutput]:
    """One predict / update / start / fit / add cycle (module docstring); `key` is unused."""
    del key
    L = config.num_landmarks
    state = predict(params, state, control, config)
    points, noise = scan_points(config.sensor, obs.z, params.meas_cov)
    seen = obs.valid & (obs.label >= 0) & (obs.label < L)
    updating = seen & state.active[jnp.clip(obs.label, 0, L - 1)]
    mean, cov, nis, dof, loglik = direct_update(state.mean, state.cov, 2 * jnp.clip(obs.label, 0, L - 1)[:, None] + jnp.arange(2), points, noise, updating)
    overflow = jnp.sum(obs.valid & (obs.label >= L)).astype(jnp.int32)
    state = state._replace(mean=mean, cov=cov, overflow=state.overflow + overflow)
    start = ~state.anchored & (jnp.sum(seen) >= 2)  # the first scan with two landmarks
    state = jax.lax.cond(start, lambda s: _start_maps(s, points, noise, seen, obs.label, config), lambda s: s, state)
    fit = fit_pose(state.mean, state.cov, state.active)
    new = seen & ~state.active[jnp.clip(obs.label, 0, L - 1)] & state.anchored
    state = jax.lax.cond(jnp.any(new), lambda s: _add_landmarks(s, fit, points, noise, new, obs.label, config), lambda s: s, state)
    state = state._replace(pose=jnp.where(state.anchored, fit.pose, state.pose), pose_cov=jnp.where(state.anchored, fit.cov, state.pose_cov))
    outputs = maps(state, config) if config.landmark_outputs else (None, None)
    return state, DualMapOutput(StepOutput(state.pose, state.pose_cov, loglik, overflow), NormalisedInnovation(nis, dof), *outputs)


def final_map(state: DualMapState, config: DualMapConfig) -> MapEstimate:
    """The absolute map (world frame): means (L, 2), marginal covs (L, 2, 2), active (L,), joint cov (2L, 2L)."""
    absolute, _ = maps(state, config)
    L = config.num_landmarks
    return MapEstimate(absolute.means, absolute.covs, state.active, state.cov[2 * L :, 2 * L :])


@dataclasses.dataclass(frozen=True)
class DualMap:
    """The dual-map filter with its config bound: the `jaxslam.filters.base.Filter` of this module."""

    config: DualMapConfig
    name: str = "dualmap"
    uses_key: ClassVar[bool] = False
    needs_truth: ClassVar[bool] = False
    labelled_map: ClassVar[bool] = True
    remat: ClassVar[bool] = False

    def check(self, params: DualMapParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        ekf.check_inputs(self.config.motion, params, prior, controls, observations)

    def init(self, params: DualMapParams, prior: Gaussian, key: PRNGKeyArray | None = None) -> DualMapState:
        return init(params, prior, self.config)

    def step(
        self, params: DualMapParams, state: DualMapState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray | None = None, truth: Truth | None = None
    ) -> tuple[DualMapState, DualMapOutput]:
        return step(params, state, control, observations, config=self.config)

    def final_map(self, state: DualMapState) -> MapEstimate:
        return final_map(state, self.config)


def build(config: DualMapConfig, name: str = "dualmap") -> DualMap:
    """The filter object of `config` (registry name `name`)."""
    return DualMap(config, name)


VARIANTS = {"dualmap": "dual-map filter: relative and absolute maps, the pose by their least-squares fit (Mourikis and Roumeliotis)"}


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
    """The dual-map filter `name` and its params; it has no options."""
    del slots
    if name not in VARIANTS:
        raise ValueError(f"unknown dual-map variant {name!r}; known: {', '.join(VARIANTS)}")
    config = DualMapConfig(motion, sensor, num_landmarks, float(dt))
    return Built(build(config, name), DualMapParams(jnp.asarray(control_cov), jnp.asarray(meas_cov)))


def _numpy_reference(filt: DualMap, params: DualMapParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_dualmap` on the first `runs` runs of `data` (SimData), float64."""
    del seed
    c = filt.config
    numpy_dualmap.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.label[:runs], data.initial_pose[:runs],
        initial_cov, np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64),
        motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt,
    )  # fmt: skip


FAMILY = Family(VARIANTS, make, (), bench=BenchSetup(scenario=bench_scenario, options=lambda particles, landmarks: {}, reference=_numpy_reference, numpy_runs=10))
"""The dual-map filter as the registry, the command line and `bench` see it."""
