"""D-SLAM: decoupled localisation and mapping with a compact relative map (Z. Wang, S. Huang,
G. Dissanayake, "D-SLAM: decoupled localization and mapping").

The map is estimated without the robot: a static extended information filter (EIF) on the
features in the common frame (origin at f1, x-axis toward f2; `jaxslam.filters.dslam_geometry`),
updated with the part z_map of each recast scan that does not depend on the robot pose
(Eqs. 3-6, 8-10). With no prediction step
its information matrix is exactly sparse: the entries of two features are linked only when
some scan observed both (its non-zero pattern is the co-observation graph). The robot pose
relative to the map frame is estimated on the side (Eqs. 11-14) and never feeds the mapping.

Relinearisation (`scan_buffer`, `relinearise_threshold`, `relinearise_iterations`). Eq. 10
linearises each scan's z_map once, at the estimate of its own step. At a loop closure the mean
moves far (here the robot closes the loop where it saw f1 and f2 first), the past scans'
linearisation points are stale, and Y holds information the scans do not carry: the paper's
filter is overconfident. With a scan buffer (`jaxslam.filters.dslam_scans`) the first B scans
used for mapping are kept, and a kept scan whose features moved more than the threshold since
its linearisation is relinearised at the current estimate: its old term leaves Y and y, its
term at the estimate enters (the same entries: Y keeps the co-observation pattern). A pass
over all kept scans followed by the mean recovery is a Gauss-Newton iteration of the batch
least-squares problem of their z_map; two passes a step (the first at the previous step's
mean, the second at the mean just recovered) keep the filter on that batch optimum (their map
NEES agree to 1e-3) also in the step that closes the loop. On `dslam_grid`, 50 runs each of
seeds 0, 1 and 2, map NEES per dof in the common frame against the 95 % bounds [0.976, 1.024]:
0.996, 1.028 and 1.001 (all 150: 1.008 in [0.986, 1.014]; seed 1's 1.028 is that of its batch
optimum itself, a property of the recast measurements, not of the filter; EKF-SLAM's is 1.022
there); without the buffer, the paper's filter, 1.322, 1.194 and 1.072 (seed 0: map RMSE 0.85 m
against 0.39 m). `DSLAMConfig` defaults to no buffer (B = 0, the paper's filter); the
registry's `dslam` (`make`, the command line) keeps B = 2L scans (`default_scan_buffer`).

Map coordinates (`coordinates` option). The paper's state (Eq. 7) is the relative map, every
feature's polar coordinates (alpha_i12 [rad], d_1i [m]) about f1 ("polar"). The default,
"cartesian", estimates the same features by their Cartesian coordinates (x_i, y_i) [m] in the
same frame: the measurements z_map, their covariances, the update (Eq. 10) and the exact
sparsity of Y are unchanged, only H_map's parametrisation differs. Relinearised, both reach the
same batch optimum (seed 0, 50 runs: map NEES per dof 0.996 and RMSE 0.391 m in either). Each
scan linearised once, the polar map is far more overconfident: polar coordinates about f1 are
strongly curved near f1, where the loop closes, and the correction at the closure, comparable
to the distance of the features near f1, is far from quadratic in them (seed 0, 50 runs: map
NEES per dof 4.54 polar, 1.32 Cartesian). Cartesian is the default because it degrades less
where scans are linearised once (those beyond the buffer).

State over a fixed capacity of L features (label i = map slot i, known association; labels
beyond the capacity are counted in `overflow`): information matrix Y (2L, 2L) and vector y (2L,)
over the map's entries in row-major order (feature i: 2i = x_i [m] or alpha_i12 [rad], 2i + 1
= y_i [m] or d_1i [m]), the recovered mean rel (L, 2), the Cholesky factor of Y on its active
entries (the others carry an identity), `active` (L,), the labels of f1 and f2 (`anchors`, -1
until the frame exists), the robot pose (3,) and covariance (3, 3) in the map frame, and
`frame` (3,), the pose of the map frame in the output frame (below). The entries fixed by the
frame (f1's two; f2's y, or its angle) are never active, so n features give 2n - 3 estimated
quantities.

One step, with the scan's usable observations ordered with the mapped features first (in slot
order), then the new ones (in slot order):
1. recast the scan (`dslam_geometry.recast_scan`): z_rob, z_map and their joint covariance by
   the Jacobian of the transform (Sec. IV-B);
2. localisation (Eqs. 11-14): estimate 2 predicts the previous pose with the process model;
   estimate 1 solves Eq. 13 for the pose from the range-bearing measurements of the scan's
   mapped features and the map of the previous step with its covariance (the map uncertainty
   enters as measurement noise, H_m P_map H_m^T; Gauss-Newton from the pose that z_rob and the
   two reference features give, `localisation_iterations` passes, the covariance from the last
   pass's Jacobians); the two correlated estimates are fused by covariance intersection,
   P^-1 = w P1^-1 + (1 - w) P2^-1, with w in [0, 1] minimising det P or trace P
   (`ci_criterion`) by a golden-section search of `ci_iterations` steps (both criteria are
   unimodal in w: log det P is convex and trace P is convex in w);
3. mapping (Eqs. 8-10): features new in the scan are initialised from z_map and the current
   estimates of the two reference features, then Y += H^T R_map^-1 H and
   y += H^T R_map^-1 (z_map - H_map(X) + H X), H the Jacobian of H_map at the estimate; the
   scan is kept (with a scan buffer), the kept scans that moved are relinearised at the
   estimate, and the mean is recovered by a Cholesky solve of Y (`jaxslam.linalg`), as many
   times as `relinearise_iterations` (one: relinearised at the previous step's mean).
The first scan with at least two usable observations fixes the frame: its first two (in slot
order; the simulator's slots are nearest first) become f1 and f2, z_map initialises the map,
and the pose is z_rob alone (its covariance from the recast). Before that the pose is predicted
in the prior's frame. Later scans with fewer than two mapped features are not used for mapping
(a new feature cannot be placed without two mapped ones, and the robot pose must not feed the
map), and the pose is predicted only.

Output frame (`frame` option). "map": the common frame itself (f1 at the origin, f2 on +x).
"truth": the common frame placed at its true pose in the world (origin at the true f1, x-axis
toward the true f2), which needs the true landmarks (`Filter.needs_truth`); they are read once,
when the frame is fixed, and only to place the outputs: the pose mean and covariance and the
map are rigidly moved, so an error in the world frame is the error in the map frame against the
truth expressed in the map frame, rotated. The generic pose NEES, RMSE and map errors are then
honest comparisons with the world-frame truth. Before the frame exists the pose is in the
prior's frame (the world, for simulated data).

No likelihood: the core log_likelihood is 0. `final_map` returns the absolute map in the output
frame with its marginal covariances and no joint covariance (in the common frame the joint
covariance of 2n coordinates has rank 2n - 3: `absolute_map(..., joint=True)` gives it and
`dslam_geometry.common_frame_nees` the map NEES on the 2n - 3 estimated coordinates).

Shapes: L capacity, K observation slots; lengths [m], angles [rad].
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

from jaxslam.baselines import numpy_dslam
from jaxslam.filters.base import BenchSetup, Built, Family, Option
from jaxslam.filters.dslam_geometry import (
    COORDINATES,
    check_coordinates,
    check_sensor,
    coordinates_jacobian,
    coordinates_to_point,
    frame_of,
    point_to_coordinates,
    points_from_frame,
    polar_jacobian,
    polar_to_point,
    pose_from_frame,
    recast_scan,
    robot_from_recast,
    second_entry,
)
from jaxslam.filters.dslam_scans import (
    ScanBuffer,
    add_information,
    block_diagonal,
    empty_buffer,
    entry_index,
    map_whitener,
    moved_scans,
    push,
    relinearise,
    scan_information,
)
from jaxslam.linalg import adjugate_3x3, cho_solve, cholesky, inverse_3x3, solve_lower, symmetrize, wrap_angle
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.sim import bench_scenario
from jaxslam.types import Gaussian, InformationSparsity, LandmarkMarginals, MapEstimate, Observations, StepOutput, Truth
from jaxslam.validation import check_filter_inputs, check_int, check_positive_number, is_number

CI_CRITERIA = ("det", "trace")
"""What covariance intersection minimises over its weight: det P or trace P."""
FRAMES = ("truth", "map")
"""Output frames: the map frame placed at its true pose in the world, or the map frame itself."""
SPARSITY_THRESHOLD = 1e-9
"""An entry of Y is a non-zero when its magnitude exceeds this fraction of Y's largest diagonal entry."""


@dataclasses.dataclass(frozen=True)
class DSLAMConfig:
    """Static choices of D-SLAM (hashable; changing them recompiles).

    motion (3-dim pose), sensor (range-bearing, or robot-frame relative position): the models;
    num_landmarks: capacity L; dt: step [s]; ci_criterion: "det" or "trace", what covariance
    intersection minimises; frame: the output frame, "truth" (needs the true landmarks) or
    "map" (module docstring); landmark_outputs: return every feature's absolute mean and
    marginal covariance at every step (a solve with 2L right-hand sides per step);
    localisation_iterations: Gauss-Newton passes of the pose from the scan and the map;
    ci_iterations: golden-section steps of the CI weight (the bracket shrinks by 0.618 a step);
    coordinates: the map's, "cartesian" (x_i, y_i) or "polar" (alpha_i12, d_1i, Eq. 7) in the
    common frame (module docstring: the polar map is overconfident after loop closures near f1);
    scan_buffer: B, how many scans (the first B used for mapping) are kept for relinearisation
    (0, the default here: none, the paper's filter, each scan linearised once; the registry's
    default is `default_scan_buffer`); relinearise_threshold [m]: a kept
    scan is relinearised when one of its features has moved farther than this in the common
    frame since its linearisation (0: whenever it moved); relinearise_iterations: relinearisation
    passes per step, each followed by a mean recovery (the first at the previous step's mean,
    the others at the mean just recovered: each after the first costs a Cholesky factorisation;
    with one, a scan that moves the mean far, a loop closure, is relinearised only at the next
    step, and for that step the map is overconfident);
    slots: K, the observation slots of the scans (needed with a scan buffer).
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    ci_criterion: str = "det"
    frame: str = "truth"
    landmark_outputs: bool = False
    localisation_iterations: int = 2
    ci_iterations: int = 40
    coordinates: str = "cartesian"
    scan_buffer: int = 0
    relinearise_threshold: float = 0.0
    relinearise_iterations: int = 2
    slots: int | None = None

    def __post_init__(self):
        if self.motion.dim != 3:
            raise ValueError(f"D-SLAM localises a 3-DOF pose: the motion model's state must be (x, y, heading), got dim {self.motion.dim}")
        check_sensor(self.sensor)
        check_int("num_landmarks", self.num_landmarks)
        if self.num_landmarks < 2:
            raise ValueError(f"D-SLAM's map frame needs two features: num_landmarks must be at least 2, got {self.num_landmarks}")
        check_positive_number("dt", self.dt, "s")
        if self.ci_criterion not in CI_CRITERIA:
            raise ValueError(f"ci_criterion must be one of {', '.join(map(repr, CI_CRITERIA))}, got {self.ci_criterion!r}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {', '.join(map(repr, FRAMES))}, got {self.frame!r}")
        check_int("localisation_iterations", self.localisation_iterations)
        check_int("ci_iterations", self.ci_iterations)
        check_coordinates(self.coordinates)
        check_int("scan_buffer", self.scan_buffer, allow_zero=True)
        if not (is_number(self.relinearise_threshold) and self.relinearise_threshold >= 0):
            raise ValueError(f"relinearise_threshold must be a non-negative number [m], got {self.relinearise_threshold!r}")
        check_int("relinearise_iterations", self.relinearise_iterations)
        if self.scan_buffer > 0:
            if self.slots is None:
                raise ValueError("D-SLAM keeps scans for relinearisation (scan_buffer > 0): give slots, the observation slots K of the scans")
            check_int("slots", self.slots)


class DSLAMParams(NamedTuple):
    """Differentiable noise parameters: control_cov (m, m), meas_cov (2, 2)."""

    control_cov: jax.Array
    meas_cov: jax.Array


class DSLAMState(NamedTuple):
    """info_matrix (2L, 2L), info_vector (2L,), rel (L, 2) the map's mean in its coordinates (rows
    (x_i, y_i), or (alpha_i12, d_1i) with coordinates="polar"), chol (2L, 2L) the Cholesky factor of Y on its active entries (identity elsewhere),
    active (L,) bool, anchors (2,) int32 the labels of f1, f2 (-1 before the frame exists),
    pose_mean (3,), pose_cov (3, 3) in the map frame, frame (3,) the map frame's pose in the
    output frame, overflow () int32 observations whose label does not fit the capacity, scans the
    scans kept for relinearisation (`dslam_scans.ScanBuffer`, capacity config.scan_buffer)."""

    info_matrix: jax.Array
    info_vector: jax.Array
    rel: jax.Array
    chol: jax.Array
    active: jax.Array
    anchors: jax.Array
    pose_mean: jax.Array
    pose_cov: jax.Array
    frame: jax.Array
    overflow: jax.Array
    scans: ScanBuffer


class DSLAMOutput(NamedTuple):
    """Per-step summary.

    core: the pose in the output frame (module docstring), log_likelihood 0, overflow;
    sparsity: the non-zeros of Y (above SPARSITY_THRESHOLD of its largest diagonal entry,
    over its active rows and columns) and the active dimension squared; landmarks: with
    config.landmark_outputs (else None) every feature's absolute mean and marginal covariance
    in the output frame (f1's covariance is zero, f2's has rank 1).
    """

    core: StepOutput
    sparsity: InformationSparsity
    landmarks: LandmarkMarginals | None = None


def entry_mask(active: Bool[ArrayLike, " L"], anchors: Int[ArrayLike, " 2"], coordinates: str = "cartesian") -> Bool[Array, "L 2"]:
    """The estimated entries (L, 2) of the map: those of active features, less the three the
    frame fixes (both of f1 = anchors[0]; of f2 = anchors[1] its y, or its angle in polar
    `coordinates`)."""
    active, anchors = jnp.asarray(active, bool), jnp.asarray(anchors)
    ids = jnp.arange(active.shape[0])
    not_first = ids != anchors[0]
    fixed = jnp.stack([ids == anchors[1], jnp.zeros_like(ids, bool)], -1)
    fixed = fixed if second_entry(coordinates) == 1 else fixed[:, ::-1]
    return active[:, None] & not_first[:, None] & ~fixed


def init(params: DSLAMParams, prior: Gaussian, config: DSLAMConfig) -> DSLAMState:
    """An empty map (no frame yet), no scans kept, and the pose ~ prior (mean (3,), cov (3, 3)) in the prior's frame."""
    del params
    n = 2 * config.num_landmarks
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    return DSLAMState(
        info_matrix=jnp.zeros((n, n), dtype),
        info_vector=jnp.zeros(n, dtype),
        rel=jnp.zeros((config.num_landmarks, 2), dtype),
        chol=jnp.eye(n, dtype=dtype),
        active=jnp.zeros(config.num_landmarks, bool),
        anchors=jnp.full(2, -1, jnp.int32),
        pose_mean=jnp.asarray(prior.mean, dtype),
        pose_cov=jnp.asarray(prior.cov, dtype),
        frame=jnp.zeros(3, dtype),
        overflow=jnp.zeros((), jnp.int32),
        scans=empty_buffer(config.scan_buffer, config.slots or 0, dtype),
    )


# -- covariance intersection ---------------------------------------------------------------


def _inverse_spd(p: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    return symmetrize(inverse_3x3(p)[0])


def ci_cost(info1: Float[Array, "3 3"], info2: Float[Array, "3 3"], weight: Float[ArrayLike, ""], criterion: str) -> Float[Array, ""]:
    """log det P ("det") or trace P ("trace") of the CI covariance P = (w I1 + (1 - w) I2)^-1 for
    information matrices info1, info2 (3, 3) and weight w (closed forms: trace P = trace adj / det)."""
    adj, det = adjugate_3x3(weight * info1 + (1.0 - weight) * info2)
    if criterion == "det":
        return -jnp.log(det)
    return jnp.trace(adj) / det


GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


def golden_section(cost: Callable[[Float[Array, ""]], Float[Array, ""]], iterations: int, dtype: DTypeLike) -> Float[Array, ""]:
    """The minimiser in [0, 1] of a unimodal scalar function `cost`, by `iterations` golden-section
    steps (the bracket shrinks by GOLDEN each step): the midpoint of the final bracket, or an end
    of [0, 1] where that costs less (the optimum of CI often is an end: one estimate alone)."""
    lo, hi = jnp.zeros((), dtype), jnp.ones((), dtype)
    c, d = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)

    def body(_, s):
        lo, hi, c, d, fc, fd = s
        left = fc < fd
        lo, hi = jnp.where(left, lo, c), jnp.where(left, d, hi)
        new = jnp.where(left, hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo))
        f_new = cost(new)
        return lo, hi, jnp.where(left, new, d), jnp.where(left, c, new), jnp.where(left, f_new, fd), jnp.where(left, fc, f_new)

    lo, hi, *_ = jax.lax.fori_loop(0, iterations, body, (lo, hi, c, d, cost(c), cost(d)))
    candidates = jnp.stack([0.5 * (lo + hi), jnp.zeros((), dtype), jnp.ones((), dtype)])
    return candidates[jnp.argmin(jnp.stack([cost(w) for w in candidates]))]


def covariance_intersection(
    x1: Float[ArrayLike, " 3"], p1: Float[ArrayLike, "3 3"], x2: Float[ArrayLike, " 3"], p2: Float[ArrayLike, "3 3"], criterion: str = "det", iterations: int = 40
) -> tuple[Float[Array, " 3"], Float[Array, "3 3"], Float[Array, ""]]:
    """Covariance intersection of two pose estimates (x1, p1), (x2, p2) with unknown correlation.

    P^-1 = w P1^-1 + (1 - w) P2^-1, x = P (w P1^-1 x1 + (1 - w) P2^-1 x2) (headings fused through
    the wrapped difference x1 - x2), with w in [0, 1] minimising log det P or trace P
    (`criterion`) by golden-section search. For any correlation of the two errors, P bounds the
    covariance of the fused error. Returns (x (3,), P (3, 3), w ()).
    """
    x1, p1, x2, p2 = (jnp.asarray(a) for a in (x1, p1, x2, p2))
    info1, info2 = _inverse_spd(p1), _inverse_spd(p2)
    w = golden_section(lambda w: ci_cost(info1, info2, w, criterion), iterations, p1.dtype)
    cov = _inverse_spd(w * info1 + (1.0 - w) * info2)
    diff = (x1 - x2).at[2].set(wrap_angle(x1[2] - x2[2]))
    return x2 + cov @ (w * info1 @ diff), cov, w


# -- one step ------------------------------------------------------------------------------


class _Scan(NamedTuple):
    """A scan ordered for D-SLAM: z (K, 2), labels (K,) (0 where unusable), valid (K,) usable,
    old (K,) of features mapped before the step, z_new (K, 2) recast, cov (2K, 2K) its covariance."""

    z: jax.Array
    labels: jax.Array
    valid: jax.Array
    old: jax.Array
    z_new: jax.Array
    cov: jax.Array


def _ordered_scan(params: DSLAMParams, state: DSLAMState, obs: Observations, config: DSLAMConfig) -> tuple[_Scan, jax.Array]:
    """The scan with mapped features first, then new ones, then the unusable slots (each in slot
    order), recast; and its overflow () (valid observations with labels beyond the capacity)."""
    L, K = config.num_landmarks, obs.z.shape[0]
    usable = obs.valid & (obs.label >= 0) & (obs.label < L)
    overflow = jnp.sum(obs.valid & (obs.label >= L)).astype(jnp.int32)
    labels = jnp.where(usable, obs.label, 0).astype(jnp.int32)
    old = usable & state.active[labels]
    order = jnp.argsort(jnp.where(old, 0, jnp.where(usable, 1, 2)) * K + jnp.arange(K))
    z, labels, valid, old = obs.z[order], labels[order], usable[order], old[order]
    z_new, cov = recast_scan(config.sensor, z, valid, params.meas_cov)
    return _Scan(z, labels, valid, old, z_new, cov), overflow


def _predict(params: DSLAMParams, state: DSLAMState, control, config: DSLAMConfig):
    """Estimate 2: the previous pose through the process model (Eq. 14), (mean (3,), cov (3, 3))."""
    f, g = config.motion.jacobians(state.pose_mean, control, config.dt)
    mean = config.motion(state.pose_mean, control, config.dt)
    return mean, symmetrize(f @ state.pose_cov @ f.T + g @ params.control_cov @ g.T)


def _map_block(state: DSLAMState, labels: Int[Array, " K"], used: Bool[Array, " K"], L: int, coordinates: str) -> Float[Array, "2K 2K"]:
    """The covariance (2K, 2K) of the relative-map entries of the features `labels` (K,) from the
    state's Cholesky factor (a solve with 2K right-hand sides); zero for the slots not `used` and
    for the entries the frame fixes."""
    idx = (2 * labels[:, None] + jnp.arange(2)).reshape(-1)
    keep = (entry_mask(state.active, state.anchors, coordinates)[labels] & used[:, None]).reshape(-1)
    white = solve_lower(state.chol, jax.nn.one_hot(idx, 2 * L, dtype=state.chol.dtype).T)  # Y^-1 = L^-T L^-1
    return jnp.where(keep[:, None] & keep[None, :], white.T @ white, 0.0)


def _observed_pose(params: DSLAMParams, state: DSLAMState, scan: _Scan, config: DSLAMConfig, usable: Bool[Array, ""]):
    """Estimate 1 (Eq. 13): the pose in the map frame from the range-bearing measurements of the
    scan's mapped features and the previous map with its covariance; (mean (3,), cov (3, 3)).

    `usable` () says whether the scan has two mapped features; without, the result is a finite
    placeholder (identity covariance)."""
    sensor, L, K = config.sensor, config.num_landmarks, scan.z.shape[0]
    dtype = state.pose_mean.dtype
    rel = state.rel[scan.labels]
    points = coordinates_to_point(rel, config.coordinates)
    map_cov = _map_block(state, scan.labels, scan.old, L, config.coordinates)
    z_rob = jnp.stack([scan.z_new[0, 0], scan.z_new[0, 1], scan.z_new[1, 0]])
    pose = robot_from_recast(z_rob, points[0], points[1])
    rows = jnp.repeat(scan.old, 2)
    noise = jnp.kron(jnp.eye(K, dtype=dtype), params.meas_cov)
    spread = block_diagonal(coordinates_jacobian(rel, config.coordinates))
    eye3 = jnp.eye(3, dtype=dtype)

    def gauss_newton(_, carry):
        pose, _ = carry
        hx, hm = jax.vmap(sensor.jacobians, (None, 0))(pose, points)
        hs = block_diagonal(hm) @ spread
        s = jnp.where(rows[:, None] & rows[None, :], noise + hs @ map_cov @ hs.T, jnp.eye(2 * K, dtype=dtype))
        residual = jax.vmap(lambda zk, m: sensor.residual(zk, sensor.h(pose, m)))(scan.z, points).reshape(-1)
        rhs = jnp.where(rows[:, None], jnp.concatenate([hx.reshape(2 * K, 3), residual[:, None]], 1), 0.0)
        whitened = solve_lower(cholesky(s), rhs)
        a, b = whitened[:, :3], whitened[:, 3]
        cov = _inverse_spd(a.T @ a + jnp.where(usable, 0.0, eye3))
        return pose + cov @ (a.T @ b), cov

    pose, cov = jax.lax.fori_loop(0, config.localisation_iterations, gauss_newton, (pose, eye3))
    return pose, cov


def _first_pose(scan: _Scan):
    """The pose in the frame the scan fixes (its slots 0, 1 are f1, f2): z_rob converted, with the
    covariance of z_rob from the recast; (mean (3,), cov (3, 3))."""
    z_rob = jnp.stack([scan.z_new[0, 0], scan.z_new[0, 1], scan.z_new[1, 0]])
    jac = jnp.zeros((3, 3), z_rob.dtype).at[:2, :2].set(polar_jacobian(z_rob[:2])).at[2, 2].set(1.0)
    pose = jnp.concatenate([polar_to_point(z_rob[:2]), z_rob[2:]])  # robot_from_recast with f1 at the origin, f2 on +x
    return pose, symmetrize(jac @ scan.cov[:3, :3] @ jac.T)


def _localise(params, state: DSLAMState, control, scan: _Scan, first, config: DSLAMConfig):
    """The fused pose (Eqs. 11-14): (mean (3,), cov (3, 3)) in the map frame."""
    pred_mean, pred_cov = _predict(params, state, control, config)
    observed = (state.anchors[0] >= 0) & (jnp.sum(scan.old) >= 2)
    obs_mean, obs_cov = _observed_pose(params, state, scan, config, observed)
    # the CI inputs are kept finite where they are not used
    fused_mean, fused_cov, _ = covariance_intersection(
        jnp.where(observed, obs_mean, pred_mean), jnp.where(observed, obs_cov, pred_cov + jnp.eye(3, dtype=pred_cov.dtype)),
        pred_mean, jnp.where(observed, pred_cov, pred_cov + jnp.eye(3, dtype=pred_cov.dtype)),
        config.ci_criterion, config.ci_iterations,
    )  # fmt: skip
    first_mean, first_cov = _first_pose(scan)
    mean = jnp.where(first, first_mean, jnp.where(observed, fused_mean, pred_mean))
    cov = jnp.where(first, first_cov, jnp.where(observed, fused_cov, pred_cov))
    return mean, cov


def _new_features(state: DSLAMState, scan: _Scan, first, mapping, L: int, coordinates: str):
    """The frame (anchors) and the features the scan initialises: (rel (L, 2), active (L,), anchors (2,))."""
    anchors = jnp.where(first, scan.labels[:2], state.anchors)
    second = point_to_coordinates(jnp.stack([scan.z_new[1, 1], 0.0]).astype(state.rel.dtype), coordinates)  # f2 at (d_12, 0)
    rel = jnp.where(first, state.rel.at[scan.labels[1]].set(second), state.rel)
    points = coordinates_to_point(rel[scan.labels], coordinates)
    beta = jnp.arctan2(points[1, 1] - points[0, 1], points[1, 0] - points[0, 0])
    angle = beta + scan.z_new[:, 0]
    placed = points[0] + scan.z_new[:, 1:2] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    new = mapping & scan.valid & ~scan.old & (jnp.arange(scan.valid.shape[0]) >= 2)
    rel = rel.at[jnp.where(new, scan.labels, L)].set(point_to_coordinates(placed, coordinates), mode="drop")
    active = state.active.at[jnp.where(mapping & scan.valid, scan.labels, L)].set(True, mode="drop")
    return rel, active, anchors


def _recover(info_matrix, info_vector, estimated, L: int):
    """The Cholesky factor of Y on its estimated entries (identity elsewhere) and the mean
    Y^-1 y (L, 2) (zero on the entries not estimated)."""
    keep = estimated.reshape(-1)
    masked = jnp.where(keep[:, None] & keep[None, :], symmetrize(info_matrix), 0.0) + jnp.diag((~keep).astype(info_matrix.dtype))
    chol = cholesky(masked)
    mean = cho_solve(chol, jnp.where(keep, info_vector, 0.0)[:, None])[:, 0]
    return chol, jnp.where(keep, mean, 0.0).reshape(L, 2)


def _map_update(state: DSLAMState, scan: _Scan, rel, active, anchors, mapping, config: DSLAMConfig):
    """The EIF update with z_map (Eq. 10), the scan kept, the relinearisation passes and the mean
    recovery: (Y, y, chol, rel, scans)."""
    L, coordinates = config.num_landmarks, config.coordinates
    estimated = entry_mask(active, anchors, coordinates)
    used = scan.valid & mapping
    whitener = map_whitener(scan.cov, used)
    slots = rel[scan.labels]
    matrix, vector = scan_information(scan.z_new, whitener, scan.labels, used, slots, estimated, coordinates)
    info_matrix, info_vector = add_information(state.info_matrix, state.info_vector, entry_index(scan.labels, used, estimated), matrix, vector)
    relinearising = config.scan_buffer > 0
    if relinearising:
        scans = push(state.scans, ScanBuffer(scan.z_new, whitener, scan.labels, used, slots, matrix, vector, None, None), mapping)
    else:
        scans = state.scans
    for _ in range(config.relinearise_iterations if relinearising else 1):
        if relinearising:
            moved = moved_scans(scans, rel, config.relinearise_threshold, coordinates)
            info_matrix, info_vector, scans = relinearise(info_matrix, info_vector, scans, rel, estimated, moved, coordinates)
        chol, rel = _recover(info_matrix, info_vector, estimated, L)
    return info_matrix, info_vector, chol, rel, scans


def step(
    params: DSLAMParams,
    state: DSLAMState,
    control: Float[ArrayLike, " m"],
    obs: Observations,
    key: PRNGKeyArray | None = None,
    *,
    config: DSLAMConfig,
    landmarks: Float[ArrayLike, "L 2"] | None = None,
) -> tuple[DSLAMState, DSLAMOutput]:
    """One D-SLAM step (module docstring) with control (m,) and the scan obs (z (K, 2), valid (K,),
    label (K,)); landmarks (L, 2): the true landmarks, read when the frame is fixed to place it in
    the world (frame="truth"; ignored with "map"). `key` is unused."""
    del key
    if config.frame == "truth" and landmarks is None:
        raise ValueError("D-SLAM with frame='truth' places its map frame at its true pose: give the true landmarks (L, 2)")
    L = config.num_landmarks
    scan, overflow = _ordered_scan(params, state, obs, config)
    framed = state.anchors[0] >= 0
    first = ~framed & (jnp.sum(scan.valid) >= 2)
    mapping = first | (framed & (jnp.sum(scan.old) >= 2))
    pose_mean, pose_cov = _localise(params, state, control, scan, first, config)
    rel, active, anchors = _new_features(state, scan, first, mapping, L, config.coordinates)
    info_matrix, info_vector, chol, rel, scans = _map_update(state, scan, rel, active, anchors, mapping, config)
    frame = state.frame
    if config.frame == "truth":
        true = jnp.asarray(landmarks, frame.dtype)
        frame = jnp.where(first, frame_of(true[scan.labels[0]], true[scan.labels[1]]), frame)
    state = DSLAMState(info_matrix, info_vector, rel, chol, active, anchors, pose_mean, pose_cov, frame, state.overflow + overflow, scans)
    return state, _output(state, overflow, config)


def _output(state: DSLAMState, overflow, config: DSLAMConfig) -> DSLAMOutput:
    mean, cov = pose_from_frame(state.frame, state.pose_mean, state.pose_cov)
    core = StepOutput(mean, cov, jnp.zeros((), mean.dtype), overflow)
    landmarks = None
    if config.landmark_outputs:
        m = absolute_map(state, config)
        landmarks = LandmarkMarginals(m.means, m.covs, m.active)
    return DSLAMOutput(core, information_sparsity(state, config.coordinates), landmarks)


def information_sparsity(state: DSLAMState, coordinates: str = "cartesian") -> InformationSparsity:
    """The non-zeros of Y over its estimated rows and columns (magnitude above SPARSITY_THRESHOLD of
    its largest diagonal entry) and the count of those entries, (2n - 3)^2; `coordinates` those of
    the state (DSLAMConfig.coordinates)."""
    keep = entry_mask(state.active, state.anchors, coordinates).reshape(-1)
    both = keep[:, None] & keep[None, :]
    y = jnp.where(both, state.info_matrix, 0.0)
    scale = jnp.max(jnp.diagonal(y))
    nonzeros = jnp.sum(both & (jnp.abs(y) > SPARSITY_THRESHOLD * scale))
    dim = jnp.sum(keep)
    return InformationSparsity(nonzeros.astype(jnp.int32), (dim * dim).astype(jnp.int32))


def relative_map_cov(state: DSLAMState, coordinates: str = "cartesian") -> Float[Array, "2L 2L"]:
    """The covariance Y^-1 (2L, 2L) of the map's entries (zero where not estimated); `coordinates`
    those of the state (DSLAMConfig.coordinates)."""
    keep = entry_mask(state.active, state.anchors, coordinates).reshape(-1)
    white = solve_lower(state.chol, jnp.eye(keep.shape[0], dtype=state.chol.dtype))  # Y^-1 = L^-T L^-1
    return jnp.where(keep[:, None] & keep[None, :], white.T @ white, 0.0)


def absolute_map(state: DSLAMState, config: DSLAMConfig, *, placed: bool = True, joint: bool = False) -> MapEstimate:
    """The absolute map of the relative map: means (L, 2), marginal covs (L, 2, 2), active (L,), and
    with `joint` the joint covariance (2L, 2L) (rank 2n - 3), all by the Jacobian of the polar
    coordinates at the mean. placed: in the output frame (config.frame; module docstring);
    otherwise in the common frame (f1 at the origin, f2 on +x)."""
    L = config.num_landmarks
    cov = relative_map_cov(state, config.coordinates)
    frame = state.frame if placed else jnp.zeros(3, state.frame.dtype)
    c, s = jnp.cos(frame[2]), jnp.sin(frame[2])
    rotation = jnp.array([[c, -s], [s, c]])
    jac = rotation @ coordinates_jacobian(state.rel, config.coordinates)
    means = points_from_frame(frame, coordinates_to_point(state.rel, config.coordinates))
    blocks = jnp.einsum("iaib->iab", cov.reshape(L, 2, L, 2))
    covs = symmetrize(jac @ blocks @ jnp.swapaxes(jac, -1, -2))
    joint_cov = None
    if joint:
        big = block_diagonal(jac)
        joint_cov = symmetrize(big @ cov @ big.T)
    return MapEstimate(means, covs, state.active, joint_cov)


def final_map(state: DSLAMState, config: DSLAMConfig) -> MapEstimate:
    """The absolute map in the output frame with marginal covariances (no joint covariance: module docstring)."""
    return absolute_map(state, config)


@dataclasses.dataclass(frozen=True)
class DSLAM:
    """D-SLAM with its config bound: the `jaxslam.filters.base.Filter` of this module.

    `run(build(config), params, prior, controls, observations, truth=Truth(poses (T, 3),
    landmarks (L, 2)))`; the truth is needed with frame="truth" only, and only its landmarks
    are read (to place the map frame).
    """

    config: DSLAMConfig
    name: str = "dslam"
    uses_key: ClassVar[bool] = False
    labelled_map: ClassVar[bool] = True
    remat: ClassVar[bool] = False

    @property
    def needs_truth(self) -> bool:
        return self.config.frame == "truth"

    def check(self, params: DSLAMParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        m = self.config.motion.control_dim
        noise = {"control_cov": (params.control_cov, m), "meas_cov": (params.meas_cov, 2)}
        check_filter_inputs(state_dim=3, control_dim=m, covariances=noise, prior=prior, controls=controls, observations=observations)
        slots = np.shape(observations.z)[1]
        if slots < 2:
            raise ValueError(f"D-SLAM recasts scans of at least two features: observations need K >= 2 slots, got {slots}")
        if self.config.scan_buffer > 0 and slots != self.config.slots:
            raise ValueError(f"dslam was built to keep scans of {self.config.slots} observation slots, got {slots}: build it with slots={slots}")

    def init(self, params: DSLAMParams, prior: Gaussian, key: PRNGKeyArray | None = None) -> DSLAMState:
        return init(params, prior, self.config)

    def step(
        self, params: DSLAMParams, state: DSLAMState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray | None = None, truth: Truth | None = None
    ) -> tuple[DSLAMState, DSLAMOutput]:
        return step(params, state, control, observations, config=self.config, landmarks=None if truth is None else truth.landmarks)

    def final_map(self, state: DSLAMState) -> MapEstimate:
        return final_map(state, self.config)


def build(config: DSLAMConfig, name: str = "dslam") -> DSLAM:
    """The filter object of `config` (registry name `name`)."""
    return DSLAM(config, name)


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
    ci_criterion: str = "det",
    frame: str = "truth",
    coordinates: str = "cartesian",
    scan_buffer: int | None = None,
    relinearise_threshold: float = 0.0,
    relinearise_iterations: int = 2,
) -> Built:
    """D-SLAM and its params; the options are those of `OPTIONS` (scan_buffer None: `default_scan_buffer`);
    `slots` (K) is needed with a scan buffer."""
    if name != "dslam":
        raise ValueError(f"unknown D-SLAM variant {name!r}; known: dslam")
    scan_buffer = default_scan_buffer(num_landmarks) if scan_buffer is None else scan_buffer
    config = DSLAMConfig(
        motion, sensor, num_landmarks, float(dt), ci_criterion=ci_criterion, frame=frame, coordinates=coordinates, scan_buffer=scan_buffer,
        relinearise_threshold=float(relinearise_threshold), relinearise_iterations=relinearise_iterations, slots=slots,
    )  # fmt: skip
    return Built(build(config, name), DSLAMParams(jnp.asarray(control_cov), jnp.asarray(meas_cov)))


def default_scan_buffer(num_landmarks: int) -> int:
    """The scans the registry's D-SLAM keeps for relinearisation: 2L, as many as the map has
    coordinates, so that a relinearisation pass, O(L K^2) work, stays below the O(L^3) of the
    mean recovery; on `dslam_grid` (L = 196, 260 scans a lap) every scan is kept."""
    return 2 * num_landmarks


OPTIONS = (
    Option("ci_criterion", str, "det", "dslam: what covariance intersection minimises over its weight, det (the default) or trace of the fused covariance", choices=CI_CRITERIA),
    Option(
        "coordinates", str, "cartesian",
        "dslam: the map's coordinates in the common frame, cartesian (x, y; the default) or polar (alpha_i12, d_1i: the relative map of the paper's Eq. 7, overconfident at loop closures near f1)",
        choices=COORDINATES,
    ),  # fmt: skip
    Option("frame", str, "truth", "dslam: output frame, truth (the map frame placed at its true pose: needs the truth; the default) or map (f1 at the origin, f2 on +x)", choices=FRAMES),
    Option("scan_buffer", int, None, "dslam: scans kept to be relinearised as the map moves (the first used for mapping; default 2L, twice the map capacity; 0: each scan linearised once, the paper's filter, overconfident after loop closures)"),
    Option("relinearise_threshold", float, 0.0, "dslam: a kept scan is relinearised when one of its features has moved farther than this [m] (default 0: whenever it moved)"),
    Option(
        "relinearise_iterations", int, 2,
        "dslam: relinearisation passes per step, each followed by a mean recovery (the first at the previous step's mean, the next at the mean just recovered; default 2)",
    ),  # fmt: skip
)


def _numpy_reference(filt: DSLAM, params: DSLAMParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_dslam` on the first `runs` runs of `data` (SimData), float64, in the map frame."""
    del seed
    c = filt.config
    numpy_dslam.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.label[:runs], data.initial_pose[:runs], initial_cov,
        np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64),
        motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt, ci_criterion=c.ci_criterion,
        localisation_iterations=c.localisation_iterations, ci_iterations=c.ci_iterations, coordinates=c.coordinates, scan_buffer=c.scan_buffer,
        relinearise_threshold=c.relinearise_threshold, relinearise_iterations=c.relinearise_iterations,
    )  # fmt: skip


FAMILY = Family(
    {"dslam": "D-SLAM: relative-map EIF with an exactly sparse information matrix, CI localisation (Wang, Huang, Dissanayake)"},
    make,
    OPTIONS,
    bench=BenchSetup(scenario=bench_scenario, options=lambda particles, landmarks: {"frame": "map"}, reference=_numpy_reference, numpy_runs=10),
)
"""D-SLAM as the registry, the command line and `bench` see it."""
