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
that XLA fuses them. With `joseph=True` the update instead forms the gain and
the dense Joseph form (costlier, more robust in float32).

Shapes below: D vehicle state size, L landmark capacity, K observation slots,
n = D + 2L.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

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


def _small_matmul(a, b):
    """a (..., i, k) @ b (..., k, j) for a small k, as a sum of k broadcast products.

    Elementwise, so XLA fuses it with its neighbours; as a dot, every one of
    the many tiny products of a step would be a batched kernel of its own.
    """
    return sum(a[..., :, i, None] * b[..., None, i, :] for i in range(a.shape[-1]))


def _small_matmul_t(a, b):
    """a (..., i, k) @ b (..., j, k)^T for a small k, like `_small_matmul` (no transposed copy of b)."""
    return sum(a[..., :, i, None] * b[..., None, :, i] for i in range(a.shape[-1]))


def _small_gram(a, b):
    """a^T b for a (..., i), b (..., j) sharing their (few) leading entries: the sum of their outer products.

    As `_small_gram(a, a)` in `p - _small_gram(a, a)` this is one fused pass
    over p, and exactly symmetric.
    """
    return sum(a[k][:, None] * b[k][None, :] for k in np.ndindex(*a.shape[:-1]))


def _write_rows(p, index, rows):
    """p with its rows and columns `index` (a slice or (r,) indices, n or more = skip) set to rows (r, n) and rows^T."""
    return p.at[index].set(rows, mode="drop").at[:, index].set(rows.T, mode="drop")


def _predicted_vehicle(params: EKFParams, mean, cov, control, config: EKFConfig):
    """Predicted mean (n,) and predicted vehicle rows [P_vv P_vm] (D, n) of the covariance."""
    d = config.motion.dim
    x = mean[:d]
    f, g = config.motion.jacobians(x, control, config.dt)
    rows = _small_matmul(f, cov[:d])  # F [P_vv P_vm]
    p_vv = _small_matmul_t(rows[:, :d], f) + _small_matmul_t(_small_matmul(g, params.control_cov), g)
    return mean.at[:d].set(config.motion(x, control, config.dt)), rows.at[:, :d].set(symmetrize(p_vv))


def predict(params: EKFParams, state: EKFState, control, config: EKFConfig) -> EKFState:
    """Motion update of the vehicle block and its cross-covariances."""
    mean, rows = _predicted_vehicle(params, state.mean, state.cov, control, config)
    return state._replace(mean=mean, cov=_write_rows(state.cov, slice(0, config.motion.dim), rows))


def _landmark_index(config: EKFConfig, label):
    """Mean/cov indices (K, 2) of the landmarks named by `label` (clipped into range)."""
    l = jnp.clip(label, 0, config.num_landmarks - 1)
    d = config.motion.dim
    return d + 2 * l[:, None] + jnp.arange(2)


class _Linearisation(NamedTuple):
    """The observations of mapped landmarks at the current estimate, K slots.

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


def _linearise(params: EKFParams, mean, active, obs: Observations, config: EKFConfig) -> _Linearisation:
    """The observation models of the slots that update, at `mean` (n,)."""
    d, L = config.motion.dim, config.num_landmarks
    in_map = obs.valid & (obs.label >= 0) & (obs.label < L)
    w = (in_map & active[jnp.clip(obs.label, 0, L - 1)]).astype(mean.dtype)
    idx = _landmark_index(config, obs.label)  # (K, 2)
    x, m = mean[:d], mean[idx]
    zhat = jax.vmap(config.sensor.h, (None, 0))(x, m)
    hx, hm = jax.vmap(config.sensor.jacobians, (None, 0))(x, m)
    nu = jax.vmap(config.sensor.residual)(obs.z, zhat)
    r = w[:, None, None] * params.meas_cov + (1.0 - w)[:, None, None] * jnp.eye(2, dtype=mean.dtype)
    return _Linearisation(hx * w[:, None, None], hm * w[:, None, None], nu * w[:, None], r, idx.reshape(-1), w)


def _solve_lower_2x2(s, x):
    """(L^-1 x, log det s) for the lower Cholesky factor L of a 2x2 s; x (2, m)."""
    l00 = jnp.sqrt(s[0:1, 0:1])
    l10 = 0.5 * (s[1:2, 0:1] + s[0:1, 1:2]) / l00
    l11 = jnp.sqrt(s[1:2, 1:2] - l10 * l10)
    y0 = x[0:1] / l00
    y1 = (x[1:2] - l10 * y0) / l11
    return jnp.concatenate([y0, y1]), 2.0 * (jnp.log(l00) + jnp.log(l11))[0, 0]


def _sequential_factor(lin: _Linearisation, rows, d: int):
    """The batch update factor, observation by observation, on the touched rows.

    rows (t, n): the covariance rows at T = (vehicle, lin.index). Slot k uses
    its 2x2 innovation covariance given slots 0..k-1 (the k-th diagonal block
    of the block Cholesky factor of S) and its residual corrected by the mean
    change so far (Jacobians stay at the prediction): the batch update, exact
    in exact arithmetic. The scan over slots updates [P_T | dx_T] (t, n + 1);
    its outputs are the rows of A.
    Returns (A (K, 2, n), e (K, 2), log det S, updated rows (t, n)).
    """
    t, n = rows.shape
    touched = jnp.concatenate([jnp.arange(d), lin.index])  # T as covariance columns
    work = jnp.concatenate([rows, jnp.zeros((t, 1), rows.dtype)], axis=1)

    def observe(work, slot):
        k, h, nu, r = slot  # h = [Hx Hm] (2, D + 2)
        own = d + 2 * k
        hw = _small_matmul(h, jnp.concatenate([work[:d], jax.lax.dynamic_slice_in_dim(work, own, 2)]))  # H_k [P_T | dx_T]
        own_cols = jnp.concatenate([jnp.arange(d), jax.lax.dynamic_slice_in_dim(lin.index, 2 * k, 2)])
        s = _small_matmul_t(hw[:, own_cols], h) + r
        u, log_det = _solve_lower_2x2(s, jnp.concatenate([hw, nu[:, None]], axis=1))
        e = u[:, -1] - u[:, -2]  # whitened residual, corrected by the mean change of slots 0..k-1
        u = jnp.concatenate([u[:, :-2], -e[:, None]], axis=1)
        return work - _small_gram(u[:, touched], u), (u[:, :n], e, log_det)

    slots = (jnp.arange(lin.nu.shape[0]), jnp.concatenate([lin.hx, lin.hm], axis=2), lin.nu, lin.r)
    work, (a, e, log_det) = jax.lax.scan(observe, work, slots)
    return a, e, jnp.sum(log_det), work[:, :n]


def _dense_jacobian(hx, hm, idx, n):
    """Stack per-observation Jacobians into the dense (2K, n) H (Joseph form only)."""
    k_slots, _, d = hx.shape
    h = jnp.zeros((k_slots, 2, n), hx.dtype).at[:, :, :d].set(hx)
    h = h.at[jnp.arange(k_slots)[:, None, None], jnp.arange(2)[None, :, None], idx[:, None, :]].add(hm)
    return h.reshape(2 * k_slots, n)


def _joseph_covariance(params: EKFParams, lin: _Linearisation, p):
    """(cov, mean change (n,), e (2K,), log det S) of the batch update in Joseph form, p the prior cov (n, n)."""
    k2, n = lin.index.shape[0], p.shape[0]
    h = _dense_jacobian(lin.hx, lin.hm, lin.index.reshape(-1, 2), n)
    pht = p @ h.T
    r_blocks = (jnp.eye(k2 // 2, dtype=p.dtype)[:, None, :, None] * lin.r[:, :, None, :]).reshape(k2, k2)
    chol = cholesky(h @ pht + r_blocks)
    gain = jsl.cho_solve((chol, True), pht.T).T  # P H^T S^-1
    e = jsl.solve_triangular(chol, lin.nu.reshape(-1), lower=True)
    cov = joseph_update(p, gain, h, jnp.kron(jnp.diag(lin.w), params.meas_cov))
    return cov, gain @ lin.nu.reshape(-1), e, 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol)))


def _batch_update(params: EKFParams, lin: _Linearisation, cov, vehicle_rows, config: EKFConfig):
    """The update of a covariance whose vehicle rows are `vehicle_rows` (D, n) (cov's own, or predicted ones).

    Returns (cov, updated vehicle rows (D, n), mean change (n,), whitened innovations e, log det S).
    """
    d = config.motion.dim
    if config.joseph:
        p = _write_rows(cov, slice(0, d), vehicle_rows)
        p, dmean, e, log_det = _joseph_covariance(params, lin, p)
        return p, p[:d], dmean, e, log_det
    lm_rows = cov[lin.index].at[:, :d].set(vehicle_rows[:, lin.index].T)
    a, e, log_det, rows = _sequential_factor(lin, jnp.concatenate([vehicle_rows, lm_rows]), d)
    # one pass: P - A^T A, its stale vehicle rows then replaced by the updated ones
    p = _write_rows(cov - _small_gram(a, a), slice(0, d), rows[:d])
    return p, rows[:d], _small_gram(e[..., None], a)[0], e, log_det


def _update_statistics(e, log_det, w):
    """(nis, nis_dof, log_likelihood) of the batch innovation from its whitened form e (2K entries) and log det S."""
    dof = 2.0 * jnp.sum(w)
    nis = jnp.sum(e * e)
    return nis, dof, -0.5 * (nis + log_det + dof * jnp.log(2.0 * jnp.pi))


def update(params: EKFParams, state: EKFState, obs: Observations, config: EKFConfig):
    """Batch EKF update with the observations of active landmarks.

    Returns (state, nis, nis_dof, log_likelihood).
    """
    lin = _linearise(params, state.mean, state.active, obs, config)
    cov, _, dmean, e, log_det = _batch_update(params, lin, state.cov, state.cov[: config.motion.dim], config)
    return (state._replace(mean=state.mean + dmean, cov=cov), *_update_statistics(e, log_det, lin.w))


def _new_landmarks(params: EKFParams, mean, vehicle_rows, active, obs: Observations, config: EKFConfig):
    """Landmarks observed for the first time (labels unique per scan), from vehicle rows (D, n).

    Returns (mean, active, index (2K,) of their entries (n for slots that
    create nothing), their covariance rows (2K, n)).
    """
    d, n, L = config.motion.dim, mean.shape[0], config.num_landmarks
    k_slots = obs.z.shape[0]
    in_map = obs.valid & (obs.label >= 0) & (obs.label < L)
    new = in_map & ~active[jnp.clip(obs.label, 0, L - 1)]
    x = mean[:d]
    m_new = jax.vmap(config.sensor.inverse, (None, 0))(x, obs.z)  # (K, 2)
    gx, gz = jax.vmap(config.sensor.inverse_jacobians, (None, 0))(x, obs.z)  # (K,2,D), (K,2,2)
    gx = gx.reshape(2 * k_slots, d)
    rows = _small_matmul(gx, vehicle_rows)  # Gx [P_vv P_vm]
    meas = _small_matmul_t(_small_matmul(gz, params.meas_cov), gz)  # (K, 2, 2)
    block = rows[:, :d] @ gx.T + jsl.block_diag(*meas)
    index = jnp.where(new[:, None], _landmark_index(config, obs.label), n).reshape(-1)
    rows = rows.at[:, index].set(symmetrize(block), mode="drop")  # the new-new blocks
    mean = mean.at[index].set(m_new.reshape(-1), mode="drop")
    active = active.at[jnp.where(new, obs.label, L)].set(True, mode="drop")
    return mean, active, index, rows


def augment(params: EKFParams, state: EKFState, obs: Observations, config: EKFConfig) -> EKFState:
    """Initialise the landmarks observed for the first time (labels unique per scan)."""
    mean, active, index, rows = _new_landmarks(params, state.mean, state.cov[: config.motion.dim], state.active, obs, config)
    return state._replace(mean=mean, cov=_write_rows(state.cov, index, rows), active=active)


def step(params: EKFParams, state: EKFState, control, obs: Observations, key=None, *, config: EKFConfig):
    """One predict / update / augment cycle (as `predict`, `update`, `augment` in turn, one covariance write). `key` is unused."""
    del key
    overflow = jnp.sum(obs.valid & (obs.label >= config.num_landmarks)).astype(jnp.int32)
    mean, vehicle_rows = _predicted_vehicle(params, state.mean, state.cov, control, config)
    lin = _linearise(params, mean, state.active, obs, config)
    cov, vehicle_rows, dmean, e, log_det = _batch_update(params, lin, state.cov, vehicle_rows, config)
    mean, active, index, rows = _new_landmarks(params, mean + dmean, vehicle_rows, state.active, obs, config)
    state = EKFState(mean, _write_rows(cov, index, rows), active, state.overflow + overflow)
    return state, _output(state, *_update_statistics(e, log_det, lin.w), config)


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
