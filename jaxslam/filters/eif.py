"""EIF-SLAM: EKF-SLAM in information form (Wang, Huang and Dissanayake, ch. 1, Eqs. 1.12, 1.65-1.66).

State: the information vector y = Y x and matrix Y = P^-1 over the EKF's
fixed-capacity layout (vehicle D entries, the pose first, then L landmarks,
n = D + 2L), the recovered mean x (the linearisation point) and the
`active` mask. Inactive landmarks have zero rows and columns in Y and zero
entries in y and x; every solve pads them with an identity block, so they
stay zero.

One step (the EKF's cycle, `jaxslam.filters.ekf`, in information form):
1. predict, marginalising the previous pose (Eq. 1.12). The new pose is
   x_r' = f(x_r, u) + F (x_r - x^_r) + G w with w ~ N(0, Q). With the
   previous pose written through the new one, x_r = F^-1 (x_r' - G w - c),
   the joint information of (x_r', map, w) holds Y~ = A^T Y A, A =
   diag(F^-1, I), and Q^-1 on w; the Schur complement of the w block
   marginalises it:
       Y' = Y~ - Y~[:, r] W (I + W^T Y~_rr W)^-1 W^T Y~[r, :],  W = G chol(Q),
   the same matrix as augmenting with x_r' and marginalising x_r (the
   Woodbury form of [F P F^T + G Q G^T]^-1 of Eq. 1.12), written so that
   G Q G^T may be singular (two controls drive three pose coordinates).
   Only the pose rows change, and a rank-m term over the whole matrix: that
   term is the fill-in, linking every landmark the old pose was linked to.
   y' = Y' x' with x' = (f(x^_r, u), map means) (Eq. 1.12);
2. (with unknown association) nearest neighbour or JCBB through
   `jaxslam.filters.ekf_association`, on the marginal covariances of the pose
   and of the candidate landmarks (those nearest the scan's observations):
   columns of Y'^-1 from Cholesky solves against Y', never an inverse;
3. update with every observation of an active landmark, Jacobians H at the
   prediction x' (Eqs. 1.65-1.66): Y += H^T R^-1 H, y += H^T R^-1 (nu + H x');
4. recover the mean x = Y^-1 y: a Cholesky solve (`mean_recovery="cholesky"`)
   or `cg_iterations` Jacobi-preconditioned conjugate-gradient steps
   warm-started from the prediction x' ("cg"); the pose covariance and the
   covariance of the observed landmarks (for the NIS and likelihood) are
   solved with the same factor in both;
5. add the landmarks seen for the first time, in information form: the
   inverse model m = g(x_r, z) at the updated pose is a pseudo-observation
   m - Gx x_r = g(x^_r, z) - Gx x^_r with noise Gz R Gz^T, whose information
   enters as in 3. (the inverse of the EKF's augmented covariance).
NIS and likelihood: nu^T S^-1 nu with S^-1 = R^-1 - R^-1 H P+ H^T R^-1 on the
observed rows (P+ the updated covariance there, from the solves), and
log det S = log det R + log det Y+ - log det Y- (the determinant lemma), with
log det Y carried through the step: the prediction subtracts 2 log |det F|
and log det (I + W^T Y~_rr W), the update's factor gives log det Y+, a new
landmark adds log det (Gz R Gz^T)^-1.
The fill-in (`InformationSparsity`): entries of Y above 1e-9 of its largest
diagonal entry on the active rows, after the step.

The EKF and the EIF are the same filter in exact arithmetic: same means and
covariances P = Y^-1 on the same data (tests, float64, to 1e-8).

A prior pose covariance that is singular (a pose known exactly) has no
information form: the prior information is (P0 + prior_floor I)^-1
(`EIFConfig.prior_floor`, 1e-6 m^2 and rad^2 by default: 1 mm and 1 mrad,
1 % of one `bench` step's odometry variance). The control covariance must be
positive definite. Landmark management (deleting landmarks) is not part of
this filter.

Shapes below: D vehicle state size, L landmark capacity, K observation
slots, n = D + 2L, t = D + 2K touched rows.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

from jaxslam.baselines import numpy_eif
from jaxslam.filters import ekf
from jaxslam.filters.base import BenchSetup, Built, Family, Option
from jaxslam.filters.ekf import EKFParams, landmark_marginals
from jaxslam.filters.ekf_association import AssociationConfig, assignment, labels_from_assignment
from jaxslam.filters.ekf_initialise import write_rows
from jaxslam.filters.ekf_update import small_gram, small_matmul, small_matmul_t
from jaxslam.linalg import cho_solve, cholesky, conjugate_gradient, inverse_2x2, log_det_chol, solve_lower, symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.sim import bench_scenario
from jaxslam.types import AssociationDecisions, Gaussian, InformationSparsity, MapEstimate, NormalisedInnovation, Observations, StepOutput, Truth
from jaxslam.validation import check_covariance, is_concrete

MEAN_RECOVERY = ("cholesky", "cg")
SPARSITY_THRESHOLD = 1e-9
"""An entry of Y counts as non-zero above this fraction of Y's largest diagonal entry."""
EIFParams = EKFParams
"""The noise parameters (control_cov (m, m), meas_cov (2, 2)): those of EKF-SLAM."""


@dataclasses.dataclass(frozen=True)
class EIFConfig:
    """Static choices of EIF-SLAM (hashable; changing them recompiles).

    motion, sensor: the models; num_landmarks: map capacity L; dt: step [s];
    association: None (the scans' labels) or an `AssociationConfig` (nearest
    neighbour / JCBB; its landmark management must be off); candidates: with
    association, the landmarks whose marginal covariances are recovered for
    gating, those nearest the scan's observations (all when L <= candidates;
    a landmark outside them cannot be paired, so keep it at least the K
    observation slots); mean_recovery: "cholesky" or
    "cg"; cg_iterations: the conjugate-gradient steps of "cg"; prior_floor:
    added to the prior pose covariance's diagonal [m^2, rad^2] (module docstring).
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    association: AssociationConfig | None = None
    candidates: int = 16
    mean_recovery: str = "cholesky"
    cg_iterations: int = 10
    prior_floor: float = 1e-6

    def __post_init__(self):
        if self.mean_recovery not in MEAN_RECOVERY:
            raise ValueError(f"mean_recovery must be one of {', '.join(map(repr, MEAN_RECOVERY))}, got {self.mean_recovery!r}")
        for name in ("cg_iterations", "candidates"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not (isinstance(self.prior_floor, (int, float)) and np.isfinite(self.prior_floor) and self.prior_floor >= 0):
            raise ValueError(f"prior_floor must be a finite number >= 0 [m^2, rad^2], got {self.prior_floor!r}")
        if self.association is not None and not isinstance(self.association, AssociationConfig):
            raise ValueError(f"association must be None or an AssociationConfig, got {self.association!r}")
        if self.association is not None and (self.association.max_misses or self.association.confirm_after):
            raise ValueError("EIF-SLAM has no landmark management: use max_misses=0 and confirm_after=0")


class EIFState(NamedTuple):
    """info_vector (n,) y, info_matrix (n, n) Y, mean (n,) the recovered mean,
    active (L,) bool, overflow () int32 (observations that found no slot),
    log_det () log det Y on the active rows."""

    info_vector: jax.Array
    info_matrix: jax.Array
    mean: jax.Array
    active: jax.Array
    overflow: jax.Array
    log_det: jax.Array


class EIFOutput(NamedTuple):
    """Per-step summary.

    core: pose_mean (D,), pose_cov (D, D) (by solves against Y),
    log_likelihood () = log N(innovations; 0, S) of the batch (0 when none),
    overflow (); innovation: nis () and nis_dof (); sparsity: the fill-in of
    Y after the step; association: with unknown association (else None) the
    slot each observation was given, whether it created its landmark, and
    whether JCBB's search was cut short.
    """

    core: StepOutput
    innovation: NormalisedInnovation
    sparsity: InformationSparsity
    association: AssociationDecisions | None = None


def init(params: EIFParams, prior: Gaussian, config: EIFConfig) -> EIFState:
    """Empty map, vehicle ~ prior (mean (D,), cov (D, D)): Y = (cov + prior_floor I)^-1 on the pose."""
    del params
    d, n = config.motion.dim, config.motion.dim + 2 * config.num_landmarks
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    eye = jnp.eye(d, dtype=dtype)
    factor = cholesky(jnp.asarray(prior.cov, dtype) + config.prior_floor * eye)
    mean = jnp.zeros(n, dtype).at[:d].set(prior.mean)
    info = jnp.zeros((n, n), dtype).at[:d, :d].set(symmetrize(cho_solve(factor, eye)))
    return EIFState(info @ mean, info, mean, jnp.zeros(config.num_landmarks, bool), jnp.zeros((), jnp.int32), -log_det_chol(factor))


def _padded(info: Float[Array, "n n"], active: Bool[Array, " L"], d: int) -> Float[Array, "n n"]:
    """Y with an identity block on the inactive landmarks' rows (positive definite)."""
    inactive = jnp.concatenate([jnp.zeros(d, bool), jnp.repeat(~active, 2)])
    return info + jnp.diag(inactive.astype(info.dtype))


def predict(params: EIFParams, state: EIFState, control: Float[ArrayLike, " m"], config: EIFConfig) -> EIFState:
    """The motion step with the previous pose marginalised (module docstring, 1.)."""
    d, motion = config.motion.dim, config.motion
    x = state.mean[:d]
    f, g = motion.jacobians(x, control, config.dt)
    gram = cholesky(f.T @ f)
    phi = cho_solve(gram, f.T)  # F^-1
    rows = small_matmul(phi.T, state.info_matrix[:d])  # F^-T [Y_rr Y_rm]
    rows = rows.at[:, :d].set(symmetrize(small_matmul(rows[:, :d], phi)))
    w = g @ cholesky(params.control_cov)  # G Q G^T = W W^T
    inner = cholesky(jnp.eye(w.shape[1], dtype=w.dtype) + w.T @ rows[:, :d] @ w)
    v = solve_lower(inner, small_matmul(w.T, rows))  # (m, n): Y~[:, r] W inner^-T, transposed
    info = write_rows(state.info_matrix, slice(0, d), rows) - small_gram(v, v)
    mean = state.mean.at[:d].set(motion(x, control, config.dt))
    log_det = state.log_det - log_det_chol(gram) - log_det_chol(inner)
    return state._replace(info_vector=info @ mean, info_matrix=info, mean=mean, log_det=log_det)


def _add_information(info, vector, jac, noise_info, target, index):
    """Y += sum_k J_k^T N_k J_k, y += sum_k J_k^T N_k target_k at the entries index_k.

    jac (K, 2, p), noise_info (K, 2, 2), target (K, 2), index (K, p) int.
    """
    jn = jnp.einsum("kai,kab->kib", jac, noise_info)  # J^T N (K, p, 2)
    info = info.at[index[:, :, None], index[:, None, :]].add(jnp.einsum("kib,kbj->kij", jn, jac))
    return info, vector.at[index].add(jnp.einsum("kib,kb->ki", jn, target))


def _slot_entries(config: EIFConfig, label: Int[Array, " K"]) -> Int[Array, "K p"]:
    """The entries (K, D + 2) an observation of landmark `label` touches: the pose, then the landmark."""
    d, k = config.motion.dim, label.shape[0]
    return jnp.concatenate([jnp.broadcast_to(jnp.arange(d), (k, d)), ekf._landmark_index(config, label)], axis=1)


def _candidates(mean: Float[Array, " n"], active: Bool[Array, " L"], obs: Observations, config: EIFConfig) -> Int[Array, " M"]:
    """The M = min(candidates, L) map slots nearest to the scan's valid observations (in the world frame).

    A landmark ranks by its best place in an observation's list of nearest
    landmarks (then by distance), so that with M >= K every observation's
    nearest landmark is a candidate.
    """
    d, L = config.motion.dim, config.num_landmarks
    if config.candidates >= L:
        return jnp.arange(L)
    seen = jax.vmap(config.sensor.inverse, (None, 0))(mean[:d], obs.z)  # (K, 2)
    d2 = jnp.sum((seen[:, None] - mean[d:].reshape(L, 2)[None]) ** 2, axis=-1)
    d2 = jnp.where(obs.valid[:, None] & active[None], d2, jnp.inf)
    place = jnp.argsort(jnp.argsort(d2, axis=1), axis=1)  # (K, L): 0 for each observation's nearest
    score = jnp.where(jnp.isfinite(d2), place + d2 / (1.0 + jnp.max(jnp.where(jnp.isfinite(d2), d2, 0.0))), jnp.inf)
    return jax.lax.top_k(-jnp.min(score, axis=0), config.candidates)[1]


def _associate(params: EIFParams, state: EIFState, obs: Observations, config: EIFConfig):
    """The scan with its labels replaced by NN / JCBB against the predicted `state`;
    returns (obs, created (K,), overflow (), truncated ())."""
    d, n, L = config.motion.dim, state.mean.shape[0], config.num_landmarks
    cand = _candidates(state.mean, state.active, obs, config)
    entries = jnp.concatenate([jnp.arange(d), (d + 2 * cand[:, None] + jnp.arange(2)).reshape(-1)])
    columns = cho_solve(cholesky(_padded(state.info_matrix, state.active, d)), jnp.eye(n, dtype=state.mean.dtype)[:, entries])
    cov = symmetrize(columns[entries])  # the predicted covariance of the pose and the candidates
    assoc, truncated = assignment(params, state.mean[entries], cov, state.active[cand], obs, config.sensor, d, cand.shape[0], config.association)
    labels, overflow = labels_from_assignment(jnp.where(assoc >= 0, cand[jnp.maximum(assoc, 0)], assoc), state.active)
    created = obs.valid & (labels >= 0) & ~state.active[jnp.clip(labels, 0, L - 1)]
    return obs._replace(label=labels), created, overflow, truncated


def _recover(info, vector, active, x0, touched, config: EIFConfig):
    """(mean (n,), covariance on the rows `touched` (t, t), log det Y) of Y, y
    (module docstring, 4.); x0 (n,) the warm start of "cg"."""
    d, n = config.motion.dim, vector.shape[0]
    padded = _padded(info, active, d)
    factor = cholesky(padded)
    columns = (jnp.arange(n)[:, None] == touched[None, :]).astype(info.dtype)
    if config.mean_recovery == "cholesky":
        solved = cho_solve(factor, jnp.concatenate([vector[:, None], columns], axis=1))
        mean, cov = solved[:, 0], solved[:, 1:]
    else:
        mean = conjugate_gradient(padded, vector, x0, config.cg_iterations)
        cov = cho_solve(factor, columns)
    return mean, symmetrize(cov[touched]), log_det_chol(factor)


def _innovation_nis(lin, noise_info, cov_touched):
    """nu^T S^-1 nu of the batch, S^-1 = R^-1 - R^-1 H P+ H^T R^-1, from the updated covariance on the touched rows (t, t)."""
    white = jnp.einsum("kab,kb->ka", noise_info, lin.nu)  # R^-1 nu
    b = jnp.concatenate([jnp.einsum("kad,ka->d", lin.hx, white), jnp.einsum("kab,ka->kb", lin.hm, white).reshape(-1)])  # H^T R^-1 nu on T
    return jnp.sum(white * lin.nu) - b @ cov_touched @ b


def _new_landmarks(params: EIFParams, info, vector, mean, active, obs: Observations, config: EIFConfig):
    """Add the landmarks observed for the first time (labels unique per scan) from the updated
    mean (n,) (module docstring, 5.); returns (info, vector, mean, active, change of log det Y)."""
    d, n, L = config.motion.dim, mean.shape[0], config.num_landmarks
    k = obs.z.shape[0]
    new = obs.valid & (obs.label >= 0) & (obs.label < L) & ~active[jnp.clip(obs.label, 0, L - 1)]
    x = mean[:d]
    m_new = jax.vmap(config.sensor.inverse, (None, 0))(x, obs.z)  # (K, 2)
    gx, gz = jax.vmap(config.sensor.inverse_jacobians, (None, 0))(x, obs.z)  # (K, 2, D), (K, 2, 2)
    eye = jnp.eye(2, dtype=mean.dtype)
    noise = jnp.where(new[:, None, None], small_matmul_t(small_matmul(gz, params.meas_cov), gz), eye)  # Gz R Gz^T
    w = new.astype(mean.dtype)
    jac = jnp.concatenate([-gx, jnp.broadcast_to(eye, (k, 2, 2))], axis=2) * w[:, None, None]
    target = (m_new - jnp.einsum("kad,d->ka", gx, x)) * w[:, None]
    noise_info, det = inverse_2x2(noise)
    info, vector = _add_information(info, vector, jac, noise_info, target, _slot_entries(config, obs.label))
    index = jnp.where(new[:, None], ekf._landmark_index(config, obs.label), n + jnp.arange(2 * k).reshape(k, 2)).reshape(-1)
    mean = mean.at[index].set(m_new.reshape(-1), mode="drop", unique_indices=True)
    return info, vector, mean, active.at[jnp.where(new, obs.label, L)].set(True, mode="drop"), -jnp.sum(jnp.log(det))


def information_sparsity(info: Float[Array, "n n"], active: Bool[Array, " L"], d: int) -> InformationSparsity:
    """The fill-in of Y (n, n) on the active rows: entries above SPARSITY_THRESHOLD of its largest diagonal entry."""
    rows = jnp.concatenate([jnp.ones(d, bool), jnp.repeat(active, 2)])
    scale = jnp.max(jnp.where(rows, jnp.diagonal(info), 0.0))
    count = jnp.sum((jnp.abs(info) > SPARSITY_THRESHOLD * scale) & rows[:, None] & rows[None, :])
    return InformationSparsity(count.astype(jnp.int32), (jnp.sum(rows) ** 2).astype(jnp.int32))


def step(
    params: EIFParams, state: EIFState, control: Float[ArrayLike, " m"], obs: Observations, key: PRNGKeyArray | None = None, *, config: EIFConfig
) -> tuple[EIFState, EIFOutput]:
    """One predict / (associate) / update / recover / add cycle (module docstring); `key` is unused."""
    del key
    d, L = config.motion.dim, config.num_landmarks
    state = predict(params, state, control, config)
    association = None
    if config.association is None:
        overflow = jnp.sum(obs.valid & (obs.label >= L)).astype(jnp.int32)
    else:
        obs, created, overflow, truncated = _associate(params, state, obs, config)
        association = AssociationDecisions(obs.label, created, truncated)
    lin = ekf._linearise(params, state.mean, state.active, obs, config)
    jac = jnp.concatenate([lin.hx, lin.hm], axis=2)  # (K, 2, D + 2)
    entries = _slot_entries(config, obs.label)
    noise_info, noise_det = inverse_2x2(lin.r)
    target = lin.nu + jnp.einsum("kap,kp->ka", jac, state.mean[entries])
    info, vector = _add_information(state.info_matrix, state.info_vector, jac, noise_info, target, entries)
    touched = jnp.concatenate([jnp.arange(d), lin.index])
    mean, cov_touched, log_det = _recover(info, vector, state.active, state.mean, touched, config)
    log_det_s = jnp.sum(jnp.log(noise_det)) + log_det - state.log_det
    nis, dof, loglik = ekf._update_statistics(_innovation_nis(lin, noise_info, cov_touched), log_det_s, lin.w)
    info, vector, mean, active, added = _new_landmarks(params, info, vector, mean, state.active, obs, config)
    state = EIFState(vector, info, mean, active, state.overflow + overflow, log_det + added)
    core = StepOutput(mean[:d], cov_touched[:d, :d], loglik, overflow)
    return state, EIFOutput(core, NormalisedInnovation(nis, dof), information_sparsity(info, active, d), association)


def final_map(state: EIFState, config: EIFConfig) -> MapEstimate:
    """The map of a state: means (L, 2), marginal covs (L, 2, 2) and the joint map cov (2L, 2L)
    by solves against Y (zero for inactive slots), active (L,)."""
    d, n, L = config.motion.dim, state.mean.shape[0], config.num_landmarks
    solved = cho_solve(cholesky(_padded(state.info_matrix, state.active, d)), jnp.eye(n, dtype=state.mean.dtype)[:, d:])
    rows = jnp.repeat(state.active, 2)
    joint = jnp.where(rows[:, None] & rows[None, :], symmetrize(solved[d:]), 0.0)
    return MapEstimate(state.mean[d:].reshape(L, 2), landmark_marginals(joint, 0, L), state.active, joint)


@dataclasses.dataclass(frozen=True)
class EIF:
    """EIF-SLAM with its config bound: the `jaxslam.filters.base.Filter` of this module."""

    config: EIFConfig
    name: str = "eif"
    uses_key: ClassVar[bool] = False
    needs_truth: ClassVar[bool] = False
    remat: ClassVar[bool] = False

    @property
    def labelled_map(self) -> bool:
        return self.config.association is None

    def check(self, params: EIFParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        ekf.check_inputs(self.config.motion, params, prior, controls, observations)
        if is_concrete(params.control_cov):
            check_covariance("control_cov (the information-form prediction needs it positive definite)", params.control_cov)
        if is_concrete(prior.cov) and self.config.prior_floor == 0:
            check_covariance("prior cov (with prior_floor=0 it must be positive definite)", prior.cov)

    def init(self, params: EIFParams, prior: Gaussian, key: PRNGKeyArray | None = None) -> EIFState:
        return init(params, prior, self.config)

    def step(
        self, params: EIFParams, state: EIFState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray | None = None, truth: Truth | None = None
    ) -> tuple[EIFState, EIFOutput]:
        return step(params, state, control, observations, config=self.config)

    def final_map(self, state: EIFState) -> MapEstimate:
        return final_map(state, self.config)


def build(config: EIFConfig, name: str = "eif") -> EIF:
    """The filter object of `config` (registry name `name`)."""
    return EIF(config, name)


VARIANTS = {"eif": "EIF-SLAM, EKF-SLAM in information form (the pose marginalised at every prediction)"}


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
    association: str | AssociationConfig = "known",
    gate_accept: float | None = None,
    gate_new: float | None = None,
    candidates: int = 16,
    mean_recovery: str = "cholesky",
    cg_iterations: int = 10,
    prior_floor: float = 1e-6,
) -> Built:
    """The EIF-SLAM filter `name` and its params; the options are those of `OPTIONS`."""
    del slots
    if name not in VARIANTS:
        raise ValueError(f"unknown EIF variant {name!r}; known: {', '.join(VARIANTS)}")
    config = EIFConfig(
        motion,
        sensor,
        num_landmarks,
        float(dt),
        association=ekf.association_config(association, gate_accept, gate_new),
        candidates=candidates,
        mean_recovery=mean_recovery,
        cg_iterations=cg_iterations,
        prior_floor=float(prior_floor),
    )
    return Built(build(config, name), EIFParams(jnp.asarray(control_cov), jnp.asarray(meas_cov)))


def _for_eif(option: Option, help: str) -> Option:
    """An EKF option declaration, applying to the EIF too (as the EIF says it)."""
    return dataclasses.replace(option, help=help, variants=None)


_EKF_OPTIONS = {option.name: option for option in ekf.OPTIONS}
OPTIONS = (
    _for_eif(_EKF_OPTIONS["association"], "known (the labels; the default), nn (nearest neighbour) or jcbb"),
    _for_eif(_EKF_OPTIONS["gate_accept"], "nn/jcbb: pairing gate on the squared Mahalanobis distance [chi-square, 2 dof] (default: the scenario's, else 9.21)"),
    _for_eif(_EKF_OPTIONS["gate_new"], "nn/jcbb: an unpaired observation beyond this squared Mahalanobis distance creates a landmark (default: the scenario's, else 25)"),
    Option("candidates", int, 16, "eif with nn/jcbb: landmarks nearest the scan whose marginal covariances are solved for gating (default 16)", flag="gating-candidates"),
    Option("mean_recovery", str, "cholesky", "eif: mean recovery, cholesky (exact; the default) or cg (conjugate gradients from the previous mean)", choices=MEAN_RECOVERY),
    Option("cg_iterations", int, 10, "eif with cg mean recovery: conjugate-gradient steps per update (default 10)"),
    Option("prior_floor", float, 1e-6, "eif: added to the prior pose covariance's diagonal [m^2, rad^2] so that it has an information form (default 1e-6)"),
)


def _numpy_reference(filt: EIF, params: EIFParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_eif` on the first `runs` runs of `data` (SimData), float64."""
    del seed
    c = filt.config
    numpy_eif.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.label[:runs], data.initial_pose[:runs],
        initial_cov, np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64),
        motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt, prior_floor=c.prior_floor,
    )  # fmt: skip


FAMILY = Family(
    VARIANTS,
    make,
    OPTIONS,
    default_capacity=ekf.default_capacity,
    bench=BenchSetup(scenario=bench_scenario, options=lambda particles, landmarks: {}, reference=_numpy_reference, numpy_runs=10),
)
"""EIF-SLAM as the registry, the command line and `bench` see it."""
