"""EKF-SLAM with known data association (Smith, Self and Cheeseman; Dissanayake et al.).

State: the vehicle (D entries, the pose first) stacked with a fixed capacity of
L point landmarks, mean (D + 2L,), cov (D + 2L, D + 2L), and an `active` mask.
Inactive landmarks have zero mean and zero rows/columns in the covariance.

One step:
1. predict with the motion model; the control noise enters through the
   control Jacobian, P_vv <- F P_vv F^T + G Q G^T, P_vm <- F P_vm (the map
   block is untouched);
2. update with every observation of an already active landmark in one batch
   (all innovations stacked, Jacobians at the predicted estimate, as in
   Bailey's ekfslam `batch_update`): S = H P H^T + R = L L^T, and
   P <- P - A^T A, x <- x + A^T e with A = L^-1 H P, e = L^-1 nu;
   innovations use the sensor's residual (bearings wrapped);
3. initialise landmarks seen for the first time from the updated pose through
   the inverse sensor model, with the full cross-covariance
   P_mx = Gx P_vx, P_mm = Gx P_vv Gx^T + Gz R Gz^T.
Observations whose label does not fit the capacity are counted in
`state.overflow` (never silently dropped); labels of -1 (clutter) are ignored.
With `EKFConfig.innovation_gate`, observations of mapped landmarks whose
innovation fails that chi-square gate are left out before 2. (and counted).

Unknown data association (`EKFConfig.association`, see
`jaxslam.filters.ekf_association`): between 1. and 2. the scan's labels are
ignored and replaced by the assignment of nearest neighbour or JCBB against
the predicted map (paired observations -> their landmark, NEW ones -> free
slots, the rest -> -1); after 3. the landmark-management counters are updated
and the landmarks they condemn are deleted (their slots freed).

How a step touches the covariance (what makes it fast under vmap). H P only
involves the rows of P at the vehicle and at the observed landmarks (the
"touched" rows T, t = D + 2K of them), so S is factorised on those rows alone,
observation by observation in a scan over the slots: each slot gets its 2x2
innovation covariance conditioned on the slots before it, which is a block
Cholesky factorisation of S (the sequential form of the same batch update;
no LAPACK call per run). The full covariance is then written once per step:
P - A^T A in one fused pass, with the vehicle rows and the rows of new
landmarks set from small row blocks; the predicted covariance is never
materialised. Small products are written elementwise (`_small_matmul`) so
that XLA fuses them. This update lives in `jaxslam.filters.ekf_update`
with a written derivative: gradients do not go through its slot scan
(`touched_update_reverse`, reverse mode only, by default; `touched_update`
with `EKFConfig.derivative="any"`, forward mode too). The rows of new
landmarks are written by `jaxslam.filters.ekf_initialise`, also with a
written reverse-mode rule by default (plain autodiff with "any"). With `joseph=True`
the update instead forms the gain and the dense Joseph form (costlier;
insensitive to first order to errors in the gain; plain autodiff). Over
10^5 `bench` steps in float32 both forms keep the covariance PSD
(experiments/long_run_stability.py).

Jacobian variants (`EKFConfig.jacobians`, one code path; Huang, Mourikis and
Roumeliotis, "Analysis and improvement of the consistency of extended Kalman
filter based SLAM", ICRA 2008, and IJRR 29(5), 2010):
- "ekf": every Jacobian at the current estimate (above).
- "fej", first-estimates Jacobians. The state keeps the first estimate of
  every landmark (`lin_landmarks`, its value when initialised) and of the
  current pose (`lin_pose` = x_{k|k-1}, the prediction, before any update).
  Motion: F is evaluated at x_{k|k-1} and its heading column of the position
  rows is J (p_{k+1|k} - p_{k|k-1}), J = [[0, -1], [1, 0]], so that with the
  propagated estimates at both ends Phi_k = [[I, J (p_{k+1|k} - p_{k|k-1})],
  [0, 1]] for the library's vehicles (Huang et al.'s Phi(x_{k+1|k}, x_{k|k-1}));
  G stays at x_{k|k}. Models whose displacement does not turn with the
  heading (a world-frame random walk) keep their F. Update: H at the predicted
  pose x_{k|k-1} and the first landmark estimates; the innovation is still
  z - h(x_{k|k-1}, current landmark estimates). New landmarks: the inverse
  model's Jacobians at the pose x_{k|k-1} and the measurement that pose
  predicts for the new landmark's (first) estimate, which keeps the
  unobservable subspace through the initialisation. Every Jacobian is then
  a function of first estimates only, and the linearised system keeps the
  three unobservable directions (global translation and rotation) of SLAM.
- "ideal": every Jacobian at the true states (true poses per step and true
  landmarks, given to `run` / `step`): F between the true poses before and
  after the step (the prior mean is taken as the true initial pose), H and
  the initialisation at the true pose and landmark. A reference for
  consistency studies; missing truth is a ValueError.
- `iterations` > 1 (with "ekf"): the iterated EKF. The batch update is
  repeated as Gauss-Newton passes from the same prediction, pass i
  linearising at its iterate x_i: x_{i+1} = x^- + K_i (z - h(x_i) - H_i (x^- - x_i));
  the covariance is that of the last pass, NIS and likelihood those of the
  first (the innovation at the prediction).

Shapes below: D vehicle state size, L landmark capacity, K observation slots,
n = D + 2L.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from jaxslam.baselines import numpy_ekf
from jaxslam.filters.base import BenchSetup, Built, Family, Option
from jaxslam.filters.base import check_truth as check_truth_arrays
from jaxslam.filters.ekf_association import AssociationConfig, assignment, labels_from_assignment, landmark_bookkeeping, own_innovation_covariances
from jaxslam.filters.ekf_initialise import write_new_rows, write_new_rows_reverse, write_rows
from jaxslam.filters.ekf_update import small_matmul as _small_matmul
from jaxslam.filters.ekf_update import small_matmul_t as _small_matmul_t
from jaxslam.filters.ekf_update import touched_update, touched_update_reverse
from jaxslam.linalg import cho_solve, cholesky, joseph_update, log_det_chol, symmetrize, whiten
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.sim import bench_scenario
from jaxslam.types import AssociationDecisions, GateCount, Gaussian, NormalisedInnovation, LandmarkMarginals, MapEstimate, Observations, StepOutput, Truth
from jaxslam.validation import check_filter_inputs, check_positive_number

JACOBIANS = ("ekf", "fej", "ideal")
DERIVATIVES = ("reverse", "any")


@dataclasses.dataclass(frozen=True)
class EKFConfig:
    """Static choices of EKF-SLAM (hashable; changing them recompiles).

    motion, sensor: the models; num_landmarks: map capacity L; dt: step [s];
    joseph: use the Joseph-form covariance update (costlier, insensitive to
    gain errors to first order); landmark_outputs: return landmark means and marginal covariances
    at every step (O(L) per step; switch off for large studies);
    jacobians: where the Jacobians are evaluated, "ekf" (current estimates),
    "fej" (first estimates) or "ideal" (true states; `run` then needs the
    truth); iterations: Gauss-Newton passes of the update (1 = EKF, more =
    iterated EKF, with jacobians="ekf"); association: None (the scans'
    labels are the truth) or an `AssociationConfig` (nearest neighbour / JCBB
    with landmark management); innovation_gate: with known association
    (association=None), an observation of a mapped landmark whose squared
    Mahalanobis innovation, with its own S = H P H^T + R at the prediction,
    exceeds this threshold is left out of the step (outlier rejection, e.g.
    of misread landmark labels; `EKFOutput.gated` counts them); None uses
    every observation; derivative: how the batch update and the new
    landmarks' write are differentiated, "reverse" (reverse mode only:
    jax.grad, jax.value_and_grad; the fastest gradients, nothing
    recomputed) or "any" (forward mode too: jax.jvp,
    jax.jacfwd, `fit(mode="forward")`; each step is recomputed in the
    backward pass, which keeps the least memory). See the module docstring.
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    joseph: bool = False
    landmark_outputs: bool = True
    jacobians: str = "ekf"
    iterations: int = 1
    association: AssociationConfig | None = None
    innovation_gate: float | None = None
    derivative: str = "reverse"

    def __post_init__(self):
        if self.jacobians not in JACOBIANS:
            raise ValueError(f"jacobians must be one of {', '.join(map(repr, JACOBIANS))}, got {self.jacobians!r}")
        if not (isinstance(self.iterations, int) and self.iterations >= 1):
            raise ValueError(f"iterations must be a positive integer, got {self.iterations!r}")
        if self.derivative not in DERIVATIVES:
            raise ValueError(f"derivative must be one of {', '.join(map(repr, DERIVATIVES))}, got {self.derivative!r}")
        if self.iterations > 1 and self.jacobians != "ekf":
            raise ValueError(f"the iterated update relinearises at its iterates: iterations > 1 needs jacobians='ekf', got {self.jacobians!r}")
        if self.association is not None and not isinstance(self.association, AssociationConfig):
            raise ValueError(f"association must be None or an AssociationConfig, got {self.association!r}")
        if self.association is not None and self.jacobians == "ideal":
            raise ValueError("jacobians='ideal' linearises at the true landmarks, which needs the true labels: use association=None")
        if self.innovation_gate is not None:
            check_positive_number("innovation_gate", self.innovation_gate, "squared Mahalanobis distance, 2 dof")
            if self.association is not None:
                raise ValueError("innovation_gate applies to known association; with unknown association the pairing gate is AssociationConfig.gate_accept")


class EKFParams(NamedTuple):
    """Differentiable noise parameters: control_cov (m, m), meas_cov (2, 2)."""

    control_cov: jax.Array
    meas_cov: jax.Array


class EKFState(NamedTuple):
    """mean (n,), cov (n, n), active (L,) bool, overflow () int32 (dropped observations).

    Linearisation points of the variants (None for "ekf"): lin_pose (D,) the
    pose the next motion Jacobian starts from ("fej": x_{k|k-1}; "ideal": the
    true pose); lin_landmarks (L, 2) the first landmark estimates ("fej").
    Landmark management (None without association): matches (L,) int32 scans
    matched, misses (L,) int32 consecutive predicted-in-view-but-unmatched scans.
    """

    mean: jax.Array
    cov: jax.Array
    active: jax.Array
    overflow: jax.Array
    lin_pose: jax.Array | None = None
    lin_landmarks: jax.Array | None = None
    matches: jax.Array | None = None
    misses: jax.Array | None = None


class EKFOutput(NamedTuple):
    """Per-step summary.

    core: pose_mean (D,), pose_cov (D, D), log_likelihood () = log N(innovations;
    0, S) of the batch (0 when none), overflow () observations whose label does
    not fit the capacity (or, with unknown association, that found no room);
    innovation: nis () of the batch update and nis_dof () (2 x updated
    observations, 0 when none); landmarks: the map at the step
    (config.landmark_outputs, else None); association: with unknown
    association (else None) the slot each observation was given (-1: rejected
    or no room), whether it created its landmark, and whether JCBB's effort
    bound stopped its search early or more landmarks were compatible than it
    searches; gating: with config.innovation_gate (else None) the
    observations the gate left out.
    """

    core: StepOutput
    innovation: NormalisedInnovation
    landmarks: LandmarkMarginals | None = None
    association: AssociationDecisions | None = None
    gating: GateCount | None = None


def init(params: EKFParams, prior: Gaussian, config: EKFConfig) -> EKFState:
    """Empty map, vehicle ~ prior (mean (D,), cov (D, D))."""
    del params
    d, n = config.motion.dim, config.motion.dim + 2 * config.num_landmarks
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    mean = jnp.zeros(n, dtype).at[:d].set(prior.mean)
    cov = jnp.zeros((n, n), dtype).at[:d, :d].set(prior.cov)
    lin_pose = None if config.jacobians == "ekf" else mean[:d]
    lin_landmarks = jnp.zeros((config.num_landmarks, 2), dtype) if config.jacobians == "fej" else None
    counters = (None, None) if config.association is None else (jnp.zeros(config.num_landmarks, jnp.int32),) * 2
    return EKFState(mean, cov, jnp.zeros(config.num_landmarks, bool), jnp.zeros((), jnp.int32), lin_pose, lin_landmarks, *counters)


def check_truth(
    config: EKFConfig, controls: Float[ArrayLike, "T m"], truth_pose: Float[ArrayLike, "T 3"] | None, landmarks: Float[ArrayLike, "L 2"] | None
) -> tuple[Float[Array, "T 3"], Float[Array, "L 2"]] | tuple[None, None]:
    """(truth_pose (T, 3), landmarks (L, 2)) for the "ideal" variant, (None, None)
    for the others (which ignore the truth); as `jaxslam.filters.base.check_truth`."""
    if config.jacobians != "ideal":
        return None, None
    given = None if truth_pose is None or landmarks is None else Truth(truth_pose, landmarks)
    return tuple(check_truth_arrays(given, np.shape(controls)[0], config.num_landmarks, "ideal"))


def _check_step_truth(config: EKFConfig, truth_pose, landmarks, need_landmarks=True):
    if config.jacobians == "ideal" and (truth_pose is None or (need_landmarks and landmarks is None)):
        raise ValueError("jacobians='ideal' needs the true poses and landmarks: pass truth_pose (3,) and landmarks (L, 2)")


@functools.lru_cache(maxsize=None)
def _displacement_turns_with_heading(motion: MotionModel) -> bool:
    """Whether the model's position displacement turns with the heading,
    d p'/d th = J (p' - p) (every body-frame vehicle; not a world-frame random
    walk). Probed once per model at a generic state and control."""
    with jax.ensure_compile_time_eval():
        x = jnp.concatenate([jnp.array([0.3, -0.2, 0.7]), jnp.full(motion.dim - 3, 0.4)])
        u = jnp.linspace(0.8, 1.1, motion.control_dim)
        f, _ = motion.jacobians(x, u, 0.5)
        dp = motion(x, u, 0.5)[:2] - x[:2]
        return bool(jnp.allclose(f[:2, 2], jnp.stack([-dp[1], dp[0]]), rtol=1e-5, atol=1e-6))


def motion_jacobians(
    state: EKFState, control: Float[ArrayLike, " m"], config: EKFConfig, truth_pose: Float[Array, " 3"] | None = None
) -> tuple[Float[Array, "D D"], Float[Array, "D m"]]:
    """(F (D, D), G (D, m)) of the prediction from `state` with `control`, at the
    variant's linearisation points (module docstring); truth_pose (3,) the true
    pose after the step ("ideal")."""
    _check_step_truth(config, truth_pose, None, need_landmarks=False)
    d, motion = config.motion.dim, config.motion
    x = state.mean[:d]
    if config.jacobians == "ekf":
        return motion.jacobians(x, control, config.dt)
    start = state.lin_pose
    f, g = motion.jacobians(start, control, config.dt)
    if config.jacobians == "fej":
        end = motion(x, control, config.dt)[:2]
        g = motion.jacobians(x, control, config.dt)[1]
    else:
        end = truth_pose[:2].astype(start.dtype)
    if _displacement_turns_with_heading(motion):
        dp = end - start[:2]
        f = f.at[:2, 2].set(jnp.stack([-dp[1], dp[0]]))
    return f, g


def _next_lin_pose(config: EKFConfig, predicted_mean, truth_pose):
    """lin_pose after the prediction: x_{k+1|k} ("fej"), the true pose ("ideal")."""
    d = config.motion.dim
    if config.jacobians == "fej":
        return predicted_mean[:d]
    if config.jacobians == "ideal":
        return predicted_mean[:d].at[:3].set(truth_pose.astype(predicted_mean.dtype))
    return None


def _predicted_vehicle(params: EKFParams, mean, cov, control, f, g, config: EKFConfig):
    """Predicted mean (n,) and predicted vehicle rows [P_vv P_vm] (D, n) of the covariance, with Jacobians F, G."""
    d = config.motion.dim
    x = mean[:d]
    rows = _small_matmul(f, cov[:d])  # F [P_vv P_vm]
    p_vv = _small_matmul_t(rows[:, :d], f) + _small_matmul_t(_small_matmul(g, params.control_cov), g)
    return mean.at[:d].set(config.motion(x, control, config.dt)), rows.at[:, :d].set(symmetrize(p_vv))


def predict(params: EKFParams, state: EKFState, control: Float[ArrayLike, " m"], config: EKFConfig, truth_pose: Float[Array, " 3"] | None = None) -> EKFState:
    """Motion update of the vehicle block and its cross-covariances (truth_pose (3,): the true pose after it, "ideal")."""
    f, g = motion_jacobians(state, control, config, truth_pose)
    mean, rows = _predicted_vehicle(params, state.mean, state.cov, control, f, g, config)
    cov = write_rows(state.cov, slice(0, config.motion.dim), rows)
    return state._replace(mean=mean, cov=cov, lin_pose=_next_lin_pose(config, mean, truth_pose))


def _landmark_index(config: EKFConfig, label):
    """Mean/cov indices (K, 2) of the landmarks named by `label` (clipped into range)."""
    l = jnp.clip(label, 0, config.num_landmarks - 1)
    d = config.motion.dim
    return d + 2 * l[:, None] + jnp.arange(2)


class _Linearisation(NamedTuple):
    """The observations of mapped landmarks, linearised, K slots.

    hx (K, 2, D), hm (K, 2, 2): Jacobians; nu (K, 2): residuals; r (K, 2, 2):
    noise covariances; index (2K,): mean/cov indices of the observed
    landmarks; w (K,): 1 where the slot updates. Slots that do not update have
    zero Jacobians and residual and an identity noise block (a no-op).
    """

    hx: jax.Array
    hm: jax.Array
    nu: jax.Array
    r: jax.Array
    index: jax.Array
    w: jax.Array


def _updating(active, obs: Observations, config: EKFConfig):
    """(K,) True for the slots that update (a valid observation of an active landmark)."""
    L = config.num_landmarks
    return obs.valid & (obs.label >= 0) & (obs.label < L) & active[jnp.clip(obs.label, 0, L - 1)]


def _observation_jacobians(at, obs: Observations, config: EKFConfig):
    """(Hx (K, 2, D), Hm (K, 2, 2)) of every slot at `at`: a state vector (n,) or (pose (D,), landmarks (L, 2))."""
    d, L = config.motion.dim, config.num_landmarks
    pose, lms = (at[:d], at[d:].reshape(L, 2)) if not isinstance(at, tuple) else at
    return jax.vmap(config.sensor.jacobians, (None, 0))(pose, lms[jnp.clip(obs.label, 0, L - 1)])


def _linearise(params: EKFParams, mean, active, obs: Observations, config: EKFConfig, at=None, iterate=None) -> _Linearisation:
    """Residuals of `obs` against the prediction at `mean` (n,), Jacobians at
    at = (pose (D,), landmarks (L, 2)) (None: at `mean`); with `iterate` (n,)
    the Gauss-Newton form at that point: Jacobians there and residual
    z - h(iterate) - H (mean - iterate)."""
    d = config.motion.dim
    w = _updating(active, obs, config).astype(mean.dtype)
    idx = _landmark_index(config, obs.label)  # (K, 2)
    point = mean if iterate is None else iterate
    x, m = point[:d], point[idx]
    zhat = jax.vmap(config.sensor.h, (None, 0))(x, m)
    hx, hm = _observation_jacobians(point if at is None else at, obs, config)
    nu = jax.vmap(config.sensor.residual)(obs.z, zhat)
    if iterate is not None:
        dx = mean - iterate
        nu = nu - jnp.einsum("kad,d->ka", hx, dx[:d]) - jnp.einsum("kab,kb->ka", hm, dx[idx])
    r = w[:, None, None] * params.meas_cov + (1.0 - w)[:, None, None] * jnp.eye(2, dtype=mean.dtype)
    return _Linearisation(hx * w[:, None, None], hm * w[:, None, None], nu * w[:, None], r, idx.reshape(-1), w)


def _dense_jacobian(hx, hm, idx, n):
    """Stack per-observation Jacobians into the dense (2K, n) H (Joseph form only)."""
    k_slots, _, d = hx.shape
    h = jnp.zeros((k_slots, 2, n), hx.dtype).at[:, :, :d].set(hx)
    h = h.at[jnp.arange(k_slots)[:, None, None], jnp.arange(2)[None, :, None], idx[:, None, :]].add(hm)
    return h.reshape(2 * k_slots, n)


def _joseph_covariance(params: EKFParams, lin: _Linearisation, p):
    """(cov, mean change (n,), NIS, log det S) of the batch update in Joseph form, p the prior cov (n, n)."""
    k2, n = lin.index.shape[0], p.shape[0]
    h = _dense_jacobian(lin.hx, lin.hm, lin.index.reshape(-1, 2), n)
    pht = p @ h.T
    r_blocks = (jnp.eye(k2 // 2, dtype=p.dtype)[:, None, :, None] * lin.r[:, :, None, :]).reshape(k2, k2)
    chol = cholesky(h @ pht + r_blocks)
    gain = cho_solve(chol, pht.T).T  # P H^T S^-1
    e = whiten(chol, lin.nu.reshape(-1))
    cov = joseph_update(p, gain, h, jnp.kron(jnp.diag(lin.w), params.meas_cov))
    return cov, gain @ lin.nu.reshape(-1), jnp.sum(e * e), log_det_chol(chol)


def _batch_update(params: EKFParams, lin: _Linearisation, cov, vehicle_rows, config: EKFConfig):
    """The update of a covariance whose vehicle rows are `vehicle_rows` (D, n) (cov's own, or predicted ones).

    Returns (cov, updated vehicle rows (D, n), mean change (n,), NIS, log det S).
    """
    d = config.motion.dim
    if config.joseph:
        p = write_rows(cov, slice(0, d), vehicle_rows)
        p, dmean, nis, log_det = _joseph_covariance(params, lin, p)
        return p, p[:d], dmean, nis, log_det
    update = touched_update_reverse if config.derivative == "reverse" else touched_update
    return update(cov, vehicle_rows, lin.hx, lin.hm, lin.nu, lin.r, lin.index)


def _update_statistics(nis, log_det, w):
    """(nis, nis_dof, log_likelihood) of the batch innovation from its NIS and log det S, w (K,) the updating slots."""
    dof = 2.0 * jnp.sum(w)
    return nis, dof, -0.5 * (nis + log_det + dof * jnp.log(2.0 * jnp.pi))


def _update_points(config: EKFConfig, state: EKFState, mean, truth_pose, landmarks):
    """(pose (D,), landmarks (L, 2)) where the update's Jacobians are evaluated (None: at `mean`)."""
    if config.jacobians == "fej":
        return mean[: config.motion.dim], state.lin_landmarks
    if config.jacobians == "ideal":
        return mean[: config.motion.dim].at[:3].set(truth_pose.astype(mean.dtype)), landmarks.astype(mean.dtype)
    return None


def measurement_jacobians(
    state: EKFState, obs: Observations, config: EKFConfig, truth_pose: Float[Array, " 3"] | None = None, landmarks: Float[Array, "L 2"] | None = None
) -> tuple[Float[Array, "K 2 D"], Float[Array, "K 2 2"]]:
    """(Hx (K, 2, D), Hm (K, 2, 2)) of the update of the predicted `state` with `obs`
    at the variant's linearisation points (the first pass for the iterated EKF);
    zero for slots that do not update. truth_pose (3,), landmarks (L, 2): the truth ("ideal")."""
    _check_step_truth(config, truth_pose, landmarks)
    at = _update_points(config, state, state.mean, truth_pose, landmarks)
    hx, hm = _observation_jacobians(state.mean if at is None else at, obs, config)
    w = _updating(state.active, obs, config).astype(hx.dtype)
    return hx * w[:, None, None], hm * w[:, None, None]


def _gate_innovations(params: EKFParams, state: EKFState, mean, vehicle_rows, obs: Observations, config: EKFConfig, truth_pose, landmarks):
    """The scan without the observations of mapped landmarks beyond config.innovation_gate
    (valid set False), and their count () int32; the prediction as in `_update`."""
    d, L = config.motion.dim, config.num_landmarks
    lin = _linearise(params, mean, state.active, obs, config, _update_points(config, state, mean, truth_pose, landmarks))
    slots = jnp.clip(obs.label, 0, L - 1)
    s = own_innovation_covariances(lin.hx, lin.hm, slots, state.cov, vehicle_rows, d, L) + lin.r
    white = whiten(cholesky(s), lin.nu)
    outlier = (lin.w > 0) & (jnp.sum(white * white, axis=-1) > config.innovation_gate)
    return obs._replace(valid=obs.valid & ~outlier), jnp.sum(outlier).astype(jnp.int32)


def _update(params: EKFParams, state: EKFState, mean, vehicle_rows, obs: Observations, config: EKFConfig, truth_pose, landmarks):
    """The (iterated) batch update of the prediction (mean (n,), vehicle rows (D, n), the rest of state.cov).

    Returns (cov, updated vehicle rows, mean change (n,), NIS, log det S, w (K,)); NIS and
    log det S are those of the first pass.
    """
    lin = _linearise(params, mean, state.active, obs, config, _update_points(config, state, mean, truth_pose, landmarks))
    out = _batch_update(params, lin, state.cov, vehicle_rows, config)
    if config.iterations > 1:

        def again(_, out):
            x = mean + out[2]
            relin = _linearise(params, mean, state.active, obs, config, iterate=x)
            return _batch_update(params, relin, state.cov, vehicle_rows, config)

        cov, rows, dmean, _, _ = jax.lax.fori_loop(1, config.iterations, again, out)
        out = (cov, rows, dmean, out[3], out[4])
    return (*out, lin.w)


def update(
    params: EKFParams, state: EKFState, obs: Observations, config: EKFConfig, truth_pose: Float[Array, " 3"] | None = None, landmarks: Float[Array, "L 2"] | None = None
) -> tuple[EKFState, Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """Batch EKF update with the observations of active landmarks (those within
    config.innovation_gate when set; truth_pose (3,), landmarks (L, 2): the truth, "ideal").

    Returns (state, nis, nis_dof, log_likelihood).
    """
    _check_step_truth(config, truth_pose, landmarks)
    vehicle_rows = state.cov[: config.motion.dim]
    if config.innovation_gate is not None:
        obs, _ = _gate_innovations(params, state, state.mean, vehicle_rows, obs, config, truth_pose, landmarks)
    cov, _, dmean, nis, log_det, w = _update(params, state, state.mean, vehicle_rows, obs, config, truth_pose, landmarks)
    return (state._replace(mean=state.mean + dmean, cov=cov), *_update_statistics(nis, log_det, w))


def _new_landmarks(params: EKFParams, state: EKFState, cov, mean, vehicle_rows, obs: Observations, config: EKFConfig, truth_pose, landmarks):
    """Landmarks observed for the first time (labels unique per scan), from the
    updated cov (n, n), mean (n,) and vehicle rows (D, n) (cov's own); state:
    active map and linearisation points.

    Returns (mean, cov, active, lin_landmarks) with the new landmarks written
    (`jaxslam.filters.ekf_initialise`).
    """
    d, n, L = config.motion.dim, mean.shape[0], config.num_landmarks
    k_slots = obs.z.shape[0]
    active = state.active
    in_map = obs.valid & (obs.label >= 0) & (obs.label < L)
    new = in_map & ~active[jnp.clip(obs.label, 0, L - 1)]
    x = mean[:d]
    m_new = jax.vmap(config.sensor.inverse, (None, 0))(x, obs.z)  # (K, 2)
    if config.jacobians == "ekf":
        at_pose, at_z = x, obs.z
    else:  # the pose's first estimate (or truth) and the measurement it predicts for the new landmark's first estimate (or truth)
        if config.jacobians == "fej":
            at_pose, at_m = state.lin_pose, m_new
        else:
            at_pose, at_m = x.at[:3].set(truth_pose.astype(x.dtype)), landmarks.astype(x.dtype)[jnp.clip(obs.label, 0, L - 1)]
        at_z = jax.vmap(config.sensor.h, (None, 0))(at_pose, at_m)
    gx, gz = jax.vmap(config.sensor.inverse_jacobians, (None, 0))(at_pose, at_z)  # (K,2,D), (K,2,2)
    meas = _small_matmul_t(_small_matmul(gz, params.meas_cov), gz)  # Gz R Gz^T (K, 2, 2)
    # entries that create nothing point past the end, each to its own index (dropped):
    # unique indices keep the scatters, and their derivatives, on the simple path
    index = jnp.where(new[:, None], _landmark_index(config, obs.label), n + jnp.arange(2 * k_slots).reshape(k_slots, 2)).reshape(-1)
    write = write_new_rows_reverse if config.derivative == "reverse" else write_new_rows
    cov = write(cov, vehicle_rows, gx.reshape(2 * k_slots, d), meas, index)
    mean = mean.at[index].set(m_new.reshape(-1), mode="drop", unique_indices=True)
    slot = jnp.where(new, obs.label, L)
    active = active.at[slot].set(True, mode="drop")
    lin_landmarks = state.lin_landmarks
    if config.jacobians == "fej":
        lin_landmarks = lin_landmarks.at[slot].set(m_new.astype(lin_landmarks.dtype), mode="drop")
    return mean, cov, active, lin_landmarks


def augment(
    params: EKFParams, state: EKFState, obs: Observations, config: EKFConfig, truth_pose: Float[Array, " 3"] | None = None, landmarks: Float[Array, "L 2"] | None = None
) -> EKFState:
    """Initialise the landmarks observed for the first time (labels unique per scan);
    truth_pose (3,), landmarks (L, 2): the truth ("ideal")."""
    _check_step_truth(config, truth_pose, landmarks)
    mean, cov, active, lin_lms = _new_landmarks(params, state, state.cov, state.mean, state.cov[: config.motion.dim], obs, config, truth_pose, landmarks)
    return state._replace(mean=mean, cov=cov, active=active, lin_landmarks=lin_lms)


def _associate(params: EKFParams, state: EKFState, mean, vehicle_rows, obs: Observations, config: EKFConfig):
    """The scan with its labels replaced by the assignment against the prediction
    (mean (n,), vehicle rows (D, n)); returns (obs, created (K,), overflow (), truncated ())."""
    d, L = config.motion.dim, config.num_landmarks
    assoc, truncated = assignment(params, mean, state.cov, state.active, obs, config.sensor, d, L, config.association, vehicle_rows)
    labels, overflow = labels_from_assignment(assoc, state.active)
    created = obs.valid & (labels >= 0) & ~state.active[jnp.clip(labels, 0, L - 1)]
    return obs._replace(label=labels), created, overflow, truncated


def _manage_landmarks(state: EKFState, before: EKFState, predicted_pose, obs: Observations, created, config: EKFConfig) -> EKFState:
    """Landmark-management counters after a step, and the deletions they call for.

    before: the predicted state (its map); predicted_pose (D,); obs: the
    associated scan; created (K,) its observations that created landmarks.
    """
    d, L = config.motion.dim, config.num_landmarks
    slot = jnp.where(obs.valid & (obs.label >= 0), obs.label, L)
    matched = jnp.zeros(L, bool).at[jnp.where(created, L, slot)].set(True, mode="drop")
    in_view = jax.vmap(config.sensor.in_view, (None, 0))(predicted_pose, before.mean[d:].reshape(L, 2))
    matches, misses, delete = landmark_bookkeeping(before.matches, before.misses, before.active, in_view, matched, jnp.any(obs.valid), config.association)
    new = jnp.zeros(L, bool).at[jnp.where(created, slot, L)].set(True, mode="drop")
    matches, misses = jnp.where(new, 1, matches), jnp.where(new, 0, misses)
    gone = jnp.where(jnp.repeat(delete, 2), d, d + 2 * L) + jnp.arange(2 * L)  # kept entries point past the end
    mean = state.mean.at[gone].set(0.0, mode="drop", unique_indices=True)
    cov = state.cov.at[gone].set(0.0, mode="drop", unique_indices=True).at[:, gone].set(0.0, mode="drop", unique_indices=True)
    return state._replace(mean=mean, cov=cov, active=state.active & ~delete, matches=matches, misses=misses)


def step(
    params: EKFParams,
    state: EKFState,
    control: Float[ArrayLike, " m"],
    obs: Observations,
    key: PRNGKeyArray | None = None,
    *,
    config: EKFConfig,
    truth_pose: Float[Array, " 3"] | None = None,
    landmarks: Float[Array, "L 2"] | None = None,
) -> tuple[EKFState, EKFOutput]:
    """One predict / (associate) / update / augment cycle (as `predict`, `update`,
    `augment` in turn, one covariance write).

    truth_pose (3,) the true pose after the step and landmarks (L, 2), for
    jacobians="ideal" (ignored otherwise). `key` is unused. With
    config.association the scan's labels are ignored (module docstring).
    """
    del key
    _check_step_truth(config, truth_pose, landmarks)
    f, g = motion_jacobians(state, control, config, truth_pose)
    mean, vehicle_rows = _predicted_vehicle(params, state.mean, state.cov, control, f, g, config)
    state = state._replace(lin_pose=_next_lin_pose(config, mean, truth_pose))
    association = gated = None
    if config.association is None:
        overflow = jnp.sum(obs.valid & (obs.label >= config.num_landmarks)).astype(jnp.int32)
        if config.innovation_gate is not None:
            obs, gated = _gate_innovations(params, state, mean, vehicle_rows, obs, config, truth_pose, landmarks)
    else:
        obs, created, overflow, truncated = _associate(params, state, mean, vehicle_rows, obs, config)
        association = AssociationDecisions(obs.label, created, truncated)
    predicted = state._replace(mean=mean)
    cov, vehicle_rows, dmean, nis, log_det, w = _update(params, state, mean, vehicle_rows, obs, config, truth_pose, landmarks)
    mean, cov, active, lin_lms = _new_landmarks(params, state, cov, mean + dmean, vehicle_rows, obs, config, truth_pose, landmarks)
    state = state._replace(mean=mean, cov=cov, active=active, overflow=state.overflow + overflow, lin_landmarks=lin_lms)
    if association is not None:
        state = _manage_landmarks(state, predicted, predicted.mean[: config.motion.dim], obs, association.created, config)
    return state, _output(state, *_update_statistics(nis, log_det, w), overflow, config, association, gated)


def _output(state: EKFState, nis, dof, loglik, overflow, config: EKFConfig, association=None, gated=None) -> EKFOutput:
    d, L = config.motion.dim, config.num_landmarks
    core = StepOutput(state.mean[:d], state.cov[:d, :d], loglik, overflow)
    landmarks = LandmarkMarginals(state.mean[d:].reshape(L, 2), landmark_marginals(state.cov, d, L), state.active) if config.landmark_outputs else None
    return EKFOutput(core, NormalisedInnovation(nis, dof), landmarks, association, None if gated is None else GateCount(gated))


def landmark_marginals(cov: Float[Array, "n n"], d: int, num_landmarks: int) -> Float[Array, "L 2 2"]:
    """The (L, 2, 2) diagonal blocks of the map part of `cov` (n, n)."""
    blocks = cov[d:, d:].reshape(num_landmarks, 2, num_landmarks, 2)
    return jnp.einsum("iaib->iab", blocks)


def final_map(state: EKFState, config: EKFConfig) -> MapEstimate:
    """The map of a state: means (L, 2), marginal covs (L, 2, 2), active (L,), joint map cov (2L, 2L)."""
    d, L = config.motion.dim, config.num_landmarks
    return MapEstimate(state.mean[d:].reshape(L, 2), landmark_marginals(state.cov, d, L), state.active, state.cov[d:, d:])


def check_inputs(motion: MotionModel, params: EKFParams, prior: Gaussian, controls: Float[ArrayLike, "T m"], observations: Observations) -> None:
    """ValueError for inputs of the shapes (always) or values (when concrete) that a Gaussian
    filter of `motion` with noise `params` cannot take (`jaxslam.validation.check_filter_inputs`)."""
    check_filter_inputs(
        state_dim=motion.dim,
        control_dim=motion.control_dim,
        covariances={"control_cov": (params.control_cov, motion.control_dim), "meas_cov": (params.meas_cov, 2)},
        prior=prior,
        controls=controls,
        observations=observations,
    )


@dataclasses.dataclass(frozen=True)
class EKF:
    """EKF-SLAM with its config bound: the `jaxslam.filters.base.Filter` of this module.

    `jaxslam.filters.base.run(build(config), params, prior, controls,
    observations, truth=Truth(poses (T, 3), landmarks (L, 2)))` filters a
    sequence; the truth is needed by jacobians="ideal" only. Invalid slots of
    z are ignored (they may hold any finite value). With
    derivative="any" each step is recomputed in the backward pass from its
    carried state rather than storing the update's linearisation (bench:
    16 kB per run and step, against 44 kB stored).
    """

    config: EKFConfig
    name: str = "ekf"
    uses_key: ClassVar[bool] = False

    @property
    def needs_truth(self) -> bool:
        return self.config.jacobians == "ideal"

    @property
    def labelled_map(self) -> bool:
        return self.config.association is None

    @property
    def remat(self) -> bool:
        return self.config.derivative == "any"

    def check(self, params: EKFParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        check_inputs(self.config.motion, params, prior, controls, observations)

    def init(self, params: EKFParams, prior: Gaussian, key: PRNGKeyArray | None = None) -> EKFState:
        return init(params, prior, self.config)

    def step(
        self, params: EKFParams, state: EKFState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray | None = None, truth: Truth | None = None
    ) -> tuple[EKFState, EKFOutput]:
        truth_pose, landmarks = (None, None) if truth is None else truth
        return step(params, state, control, observations, config=self.config, truth_pose=truth_pose, landmarks=landmarks)

    def final_map(self, state: EKFState) -> MapEstimate:
        return final_map(state, self.config)


def build(config: EKFConfig, name: str = "ekf") -> EKF:
    """The filter object of `config` (registry name `name`)."""
    return EKF(config, name)


ASSOCIATIONS = ("known", "nn", "jcbb")
"""Values of the `association` option: the scans' labels, nearest neighbour, JCBB."""
VARIANTS = {
    "ekf": "EKF-SLAM, Jacobians at the current estimates",
    "fej": "first-estimates Jacobians (Huang, Mourikis and Roumeliotis 2008)",
    "ideal": "Jacobians at the true states (a reference; needs the truth)",
    "iekf": "iterated EKF update (Gauss-Newton passes, Bell and Cathey 1993)",
}
_UNKNOWN_ASSOCIATION = ("ekf", "fej", "iekf")
IEKF_ITERATIONS = 3
"""Gauss-Newton passes of "iekf" unless `iterations` is given."""


def association_config(
    association: str | AssociationConfig | None, gate_accept: float | None = None, gate_new: float | None = None, max_misses: int = 0, confirm_after: int = 0
) -> AssociationConfig | None:
    """None for "known" (or None); an AssociationConfig for "nn" / "jcbb" with the given gates
    (None: AssociationConfig's defaults) and landmark management; an AssociationConfig as given."""
    if association is None or association == "known":
        return None
    if isinstance(association, AssociationConfig):
        return association
    if association not in ASSOCIATIONS:
        raise ValueError(f"EKF association must be one of {', '.join(ASSOCIATIONS)} or an AssociationConfig, got {association!r}")
    gates = {k: v for k, v in (("gate_accept", gate_accept), ("gate_new", gate_new)) if v is not None}
    return AssociationConfig(method=association, max_misses=max_misses, confirm_after=confirm_after, **gates)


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
    joseph: bool = False,
    iterations: int | None = None,
    association: str | AssociationConfig = "known",
    gate_accept: float | None = None,
    gate_new: float | None = None,
    max_misses: int = 0,
    confirm_after: int = 0,
    innovation_gate: float | None = None,
    derivative: str = "reverse",
) -> Built:
    """The EKF-family filter `name` (VARIANTS) and its params; the options are those of `OPTIONS`
    (`association` may also be a full `AssociationConfig`); `slots` is not needed."""
    del slots
    if name not in VARIANTS:
        raise ValueError(f"unknown EKF variant {name!r}; known: {', '.join(VARIANTS)}")
    if iterations is not None and name != "iekf":
        raise ValueError("iterations applies to iekf only")
    config = EKFConfig(
        motion,
        sensor,
        num_landmarks,
        float(dt),
        joseph=joseph,
        landmark_outputs=False,
        jacobians={"fej": "fej", "ideal": "ideal"}.get(name, "ekf"),
        iterations=(IEKF_ITERATIONS if iterations is None else iterations) if name == "iekf" else 1,
        association=association_config(association, gate_accept, gate_new, max_misses, confirm_after),
        innovation_gate=innovation_gate,
        derivative=derivative,
    )
    return Built(build(config, name), EKFParams(jnp.asarray(control_cov), jnp.asarray(meas_cov)))


def _scenario_gates(index: int):
    return lambda sensing: None if sensing.get("gates") is None else sensing["gates"][index]


OPTIONS = (
    Option("joseph", bool, False, "Joseph-form covariance update (default: the standard form)"),
    Option("iterations", int, None, f"iekf: Gauss-Newton passes of the iterated update (default {IEKF_ITERATIONS})", variants=("iekf",), flag="iekf-iterations"),
    Option("association", str, "known", "known (the labels; the default), nn (nearest neighbour) or jcbb (with landmark management)", choices=ASSOCIATIONS, variants=_UNKNOWN_ASSOCIATION),
    Option("gate_accept", float, None, "nn/jcbb: pairing gate on the squared Mahalanobis distance [chi-square, 2 dof] (default: the scenario's, else 9.21)", variants=_UNKNOWN_ASSOCIATION, from_scenario=_scenario_gates(0)),
    Option("gate_new", float, None, "nn/jcbb: an unpaired observation beyond this squared Mahalanobis distance creates a landmark (default: the scenario's, else 25)", variants=_UNKNOWN_ASSOCIATION, from_scenario=_scenario_gates(1)),
    Option("max_misses", int, 0, "nn/jcbb: delete a landmark after this many in-view scans unmatched (default 0: never)", variants=_UNKNOWN_ASSOCIATION),
    Option("confirm_after", int, 0, "nn/jcbb: a landmark is tentative until matched this many times (default 0: off)", variants=_UNKNOWN_ASSOCIATION),
    Option("innovation_gate", float, None, "known association: leave out observations of mapped landmarks whose squared Mahalanobis innovation exceeds this (2 dof; e.g. 13.82, the 99.9 %% quantile; default: use every observation)"),
    Option("derivative", str, "reverse", "how gradients are taken: reverse (reverse mode only, fastest; the default) or any (forward mode too)", choices=DERIVATIVES),
)


def default_capacity(true_count: int, options: dict) -> int:
    """The map capacity for `true_count` landmarks: twice it with unknown association (room for false ones)."""
    return 2 * true_count if options.get("association", "known") != "known" else true_count


def _numpy_reference(filt: EKF, params: EKFParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_ekf` on the first `runs` runs of `data` (SimData), float64."""
    del seed
    c = filt.config
    numpy_ekf.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.label[:runs], data.initial_pose[:runs],
        initial_cov, np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64),
        motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt,
    )  # fmt: skip


FAMILY = Family(
    VARIANTS,
    make,
    OPTIONS,
    default_capacity=default_capacity,
    bench=BenchSetup(scenario=bench_scenario, options=lambda particles, landmarks: {}, reference=_numpy_reference, numpy_runs=10),
)
"""EKF-SLAM as the registry, the command line and `bench` see it."""
