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
   Bailey's ekfslam `batch_update`): S = H P H^T + R, Cholesky of S, and
   P <- P - (P H^T L^-T)(P H^T L^-T)^T, which is one pass over P;
   innovations use the sensor's residual (bearings wrapped);
3. initialise landmarks seen for the first time from the updated pose through
   the inverse sensor model, with the full cross-covariance
   P_mx = Gx P_vx, P_mm = Gx P_vv Gx^T + Gz R Gz^T.
Observations whose label does not fit the capacity are counted in
`state.overflow` (never silently dropped); labels of -1 (clutter) are ignored.

Shapes below: D vehicle state size, L landmark capacity, K observation slots,
n = D + 2L.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from jaxslam.linalg import cholesky, joseph_update, symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.types import Gaussian, Observations
from jaxslam.validation import check_filter_inputs


@dataclasses.dataclass(frozen=True)
class EKFConfig:
    """Static choices of EKF-SLAM (hashable; changing them recompiles).

    motion, sensor: the models; num_landmarks: map capacity L; dt: step [s];
    joseph: use the Joseph-form covariance update (costlier, more robust in
    float32); landmark_outputs: return landmark means and marginal covariances
    at every step (O(L) per step; switch off for large studies).
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    joseph: bool = False
    landmark_outputs: bool = True


class EKFParams(NamedTuple):
    """Differentiable noise parameters: control_cov (m, m), meas_cov (2, 2)."""

    control_cov: jax.Array
    meas_cov: jax.Array


class EKFState(NamedTuple):
    """mean (n,), cov (n, n), active (L,) bool, overflow () int32 (dropped observations)."""

    mean: jax.Array
    cov: jax.Array
    active: jax.Array
    overflow: jax.Array


class EKFOutput(NamedTuple):
    """Per-step summary.

    pose_mean (D,), pose_cov (D, D); landmark_means (L, 2), landmark_covs
    (L, 2, 2) and active (L,) (None when config.landmark_outputs is False);
    nis (): normalised innovation squared of the batch update, nis_dof ():
    its degrees of freedom (2 x updated observations, 0 when none);
    log_likelihood (): log N(innovations; 0, S) of the batch (0 when none).
    """

    pose_mean: jax.Array
    pose_cov: jax.Array
    landmark_means: jax.Array | None
    landmark_covs: jax.Array | None
    active: jax.Array | None
    nis: jax.Array
    nis_dof: jax.Array
    log_likelihood: jax.Array


def init(params: EKFParams, prior: Gaussian, config: EKFConfig) -> EKFState:
    """Empty map, vehicle ~ prior (mean (D,), cov (D, D))."""
    del params
    d, n = config.motion.dim, config.motion.dim + 2 * config.num_landmarks
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    mean = jnp.zeros(n, dtype).at[:d].set(prior.mean)
    cov = jnp.zeros((n, n), dtype).at[:d, :d].set(prior.cov)
    return EKFState(mean, cov, jnp.zeros(config.num_landmarks, bool), jnp.zeros((), jnp.int32))


def predict(params: EKFParams, state: EKFState, control, config: EKFConfig) -> EKFState:
    """Motion update of the vehicle block and its cross-covariances."""
    d = config.motion.dim
    x = state.mean[:d]
    f, g = config.motion.jacobians(x, control, config.dt)
    mean = state.mean.at[:d].set(config.motion(x, control, config.dt))
    p = state.cov
    rows = f @ p[:d, :]  # (D, n): F [P_vv P_vm]
    p_vv = rows[:, :d] @ f.T + g @ params.control_cov @ g.T
    p = p.at[:d, :].set(rows).at[:, :d].set(rows.T).at[:d, :d].set(symmetrize(p_vv))
    return state._replace(mean=mean, cov=p)


def _landmark_index(config: EKFConfig, label):
    """Mean/cov indices (K, 2) of the landmarks named by `label` (clipped into range)."""
    l = jnp.clip(label, 0, config.num_landmarks - 1)
    d = config.motion.dim
    return d + 2 * l[:, None] + jnp.arange(2)


def update(params: EKFParams, state: EKFState, obs: Observations, config: EKFConfig):
    """Batch EKF update with the observations of active landmarks.

    Returns (state, nis, nis_dof, log_likelihood).
    """
    d, k_slots = config.motion.dim, obs.z.shape[0]
    in_map = obs.valid & (obs.label >= 0) & (obs.label < config.num_landmarks)
    upd = in_map & state.active[jnp.clip(obs.label, 0, config.num_landmarks - 1)]
    idx = _landmark_index(config, obs.label)  # (K, 2)
    x, p = state.mean[:d], state.cov
    m = state.mean[idx]  # (K, 2)

    zhat = jax.vmap(config.sensor.h, (None, 0))(x, m)
    hx, hm = jax.vmap(config.sensor.jacobians, (None, 0))(x, m)  # (K,2,D), (K,2,2)
    w = upd.astype(p.dtype)
    hx, hm = hx * w[:, None, None], hm * w[:, None, None]
    nu = jax.vmap(config.sensor.residual)(obs.z, zhat) * w[:, None]  # (K, 2)

    # P H^T without forming H: (n, K, 2)
    pht = jnp.einsum("nd,kad->nka", p[:, :d], hx) + jnp.einsum("nkb,kab->nka", p[:, idx], hm)
    # S = H P H^T + R (2K, 2K); slots without an update get an identity block
    s = jnp.einsum("kad,djb->kajb", hx, pht[:d]) + jnp.einsum("kac,kcjb->kajb", hm, pht[idx])
    eye_k = jnp.eye(k_slots, dtype=p.dtype)
    r_blocks = w[:, None, None] * params.meas_cov + (1.0 - w)[:, None, None] * jnp.eye(2, dtype=p.dtype)
    s = s + eye_k[:, None, :, None] * r_blocks[:, :, None, :]
    s = s.reshape(2 * k_slots, 2 * k_slots)
    pht = pht.reshape(-1, 2 * k_slots)
    nu = nu.reshape(-1)

    chol = cholesky(s)
    a = jsl.solve_triangular(chol, pht.T, lower=True)  # (2K, n) = L^-1 H P
    e = jsl.solve_triangular(chol, nu, lower=True)  # whitened innovation
    mean = state.mean + a.T @ e
    if config.joseph:
        h = _dense_jacobian(hx, hm, idx, p.shape[0])
        gain = jsl.solve_triangular(chol, a, lower=True, trans=1).T  # P H^T S^-1
        r_full = jnp.kron(jnp.diag(w), params.meas_cov)
        cov = joseph_update(p, gain, h, r_full)
    else:
        cov = symmetrize(p - a.T @ a)

    dof = 2.0 * jnp.sum(w)
    nis = jnp.sum(e * e)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol)))
    loglik = -0.5 * (nis + log_det + dof * jnp.log(2.0 * jnp.pi))
    return state._replace(mean=mean, cov=cov), nis, dof, loglik


def _dense_jacobian(hx, hm, idx, n):
    """Stack per-observation Jacobians into the dense (2K, n) H (Joseph form only)."""
    k_slots, _, d = hx.shape
    h = jnp.zeros((k_slots, 2, n), hx.dtype).at[:, :, :d].set(hx)
    h = h.at[jnp.arange(k_slots)[:, None, None], jnp.arange(2)[None, :, None], idx[:, None, :]].add(hm)
    return h.reshape(2 * k_slots, n)


def augment(params: EKFParams, state: EKFState, obs: Observations, config: EKFConfig) -> EKFState:
    """Initialise the landmarks observed for the first time (labels unique per scan)."""
    d, n = config.motion.dim, state.mean.shape[0]
    in_map = obs.valid & (obs.label >= 0) & (obs.label < config.num_landmarks)
    new = in_map & ~state.active[jnp.clip(obs.label, 0, config.num_landmarks - 1)]
    x, p = state.mean[:d], state.cov
    m_new = jax.vmap(config.sensor.inverse, (None, 0))(x, obs.z)  # (K, 2)
    gx, gz = jax.vmap(config.sensor.inverse_jacobians, (None, 0))(x, obs.z)  # (K,2,D), (K,2,2)

    rows = jnp.einsum("kad,dn->kan", gx, p[:d])  # (K, 2, n): Gx [P_vv P_vm]
    block = jnp.einsum("kad,de,jbe->kajb", gx, p[:d, :d], gx)  # new-new cross blocks
    meas = jnp.einsum("kab,bc,kdc->kad", gz, params.meas_cov, gz)
    block = block + jnp.eye(obs.z.shape[0], dtype=p.dtype)[:, None, :, None] * meas[:, :, None, :]

    # slots that create nothing write out of bounds and are dropped
    target = jnp.where(new[:, None], _landmark_index(config, obs.label), n).reshape(-1)
    rows = rows.reshape(-1, n)
    k2 = target.shape[0]
    p = p.at[target].set(rows, mode="drop").at[:, target].set(rows.T, mode="drop")
    p = p.at[target[:, None], target[None, :]].set(block.reshape(k2, k2), mode="drop")
    mean = state.mean.at[target].set(m_new.reshape(-1), mode="drop")
    lm = jnp.where(new, obs.label, config.num_landmarks)
    active = state.active.at[lm].set(True, mode="drop")
    return state._replace(mean=mean, cov=p, active=active)


def step(params: EKFParams, state: EKFState, control, obs: Observations, key=None, *, config: EKFConfig):
    """One predict / update / augment cycle. `key` is unused (deterministic filter)."""
    del key
    overflow = jnp.sum(obs.valid & (obs.label >= config.num_landmarks)).astype(jnp.int32)
    state = predict(params, state, control, config)
    state, nis, dof, loglik = update(params, state, obs, config)
    state = augment(params, state, obs, config)
    state = state._replace(overflow=state.overflow + overflow)
    return state, _output(state, nis, dof, loglik, config)


def _output(state: EKFState, nis, dof, loglik, config: EKFConfig) -> EKFOutput:
    d, L = config.motion.dim, config.num_landmarks
    lm_means = lm_covs = active = None
    if config.landmark_outputs:
        lm_means = state.mean[d:].reshape(L, 2)
        lm_covs = landmark_marginals(state.cov, d, L)
        active = state.active
    return EKFOutput(state.mean[:d], state.cov[:d, :d], lm_means, lm_covs, active, nis, dof, loglik)


def landmark_marginals(cov, d: int, num_landmarks: int):
    """The (L, 2, 2) diagonal blocks of the map part of `cov` (n, n)."""
    blocks = cov[d:, d:].reshape(num_landmarks, 2, num_landmarks, 2)
    return jnp.einsum("iaib->iab", blocks)


def run(params: EKFParams, prior: Gaussian, controls, observations: Observations, key=None, *, config: EKFConfig):
    """Filter a whole sequence: controls (T, m), observations with leading axis T.

    Returns (final state, EKFOutput stacked over T). Invalid slots of z are
    ignored (they may hold any finite value). Shapes are checked always,
    values (NaN, positive-definite noise) whenever the inputs are concrete.
    """
    check_filter_inputs(
        state_dim=config.motion.dim,
        control_dim=config.motion.control_dim,
        covariances={"control_cov": (params.control_cov, config.motion.control_dim), "meas_cov": (params.meas_cov, 2)},
        prior=prior,
        controls=controls,
        observations=observations,
    )
    state = init(params, prior, config)

    def body(state, inputs):
        u, obs = inputs
        return step(params, state, u, obs, config=config)

    return jax.lax.scan(body, state, (controls, observations))


def final_map(state: EKFState, config: EKFConfig):
    """(means (L, 2), marginal covs (L, 2, 2), active (L,), joint map cov (2L, 2L)) of a state."""
    d, L = config.motion.dim, config.num_landmarks
    return state.mean[d:].reshape(L, 2), landmark_marginals(state.cov, d, L), state.active, state.cov[d:, d:]
