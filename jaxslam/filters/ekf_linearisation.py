"""The EKF's linearised system and covariance sequence along a run, for the analyses.

Each run is filtered as `ekf.predict`, `ekf.update`, `ekf.augment` in turn (any
Jacobian variant; "ideal" with the truth) in one compiled scan per record, the
config static:

- `linearisation_scan`: the per-step transition Phi_t, dense measurement
  Jacobian H_t and active map, for the observability analysis of
  `jaxslam.analysis.theory` (`linearised_system`, `unobservable_dimension`);
- `monotonicity_scan`: the covariance changes of Theorem 1.4
  (`jaxslam.analysis.bounds.step_monotonicity`; `covariance_monotonicity`);
- `covariance_scan`: the mean and covariance after every step of a batch of
  runs, with a per-step scale of the control covariance (a robot that stands
  still gains no uncertainty; `covariance_runs`), to set against the closed
  forms of `jaxslam.analysis.bounds`.

Eigenvalues and ranks are taken on the host: the compiled programs hold no
LAPACK call. Shapes: T steps, D vehicle state size, L landmarks, n = D + 2L,
K observation slots, R runs.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from jaxslam.analysis.bounds import Monotonicity, step_monotonicity
from jaxslam.analysis.theory import observability_nullity
from jaxslam.filters import ekf
from jaxslam.filters.ekf import EKFConfig, EKFParams, EKFState
from jaxslam.types import Gaussian, Observations

__all__ = [
    "linearised_system",
    "linearisation_scan",
    "unobservable_dimension",
    "covariance_monotonicity",
    "monotonicity_scan",
    "EKFRuns",
    "covariance_runs",
    "covariance_scan",
]


def _cycle(params, state, control, obs, truth_pose, landmarks, config):
    """One EKF step as predict, update, augment: (predicted, updated, next state)."""
    pred = ekf.predict(params, state, control, config, truth_pose=truth_pose)
    post, *_ = ekf.update(params, pred, obs, config, truth_pose=truth_pose, landmarks=landmarks)
    return pred, post, ekf.augment(params, post, obs, config, truth_pose=truth_pose, landmarks=landmarks)


def _start(params, prior, controls, config, truth_pose, landmarks):
    """(initial EKF state, (truth_pose, landmarks) as `ekf.check_truth`) for a run with controls (T, m)."""
    return ekf.init(params, prior, config), ekf.check_truth(config, controls, truth_pose, landmarks)


def linearised_system(
    params: EKFParams,
    prior: Gaussian,
    controls: Float[ArrayLike, "T m"],
    observations: Observations,
    config: EKFConfig,
    truth_pose: Float[ArrayLike, "T 3"] | None = None,
    landmarks: Float[ArrayLike, "L 2"] | None = None,
) -> tuple[Float[np.ndarray, "T n n"], Float[np.ndarray, "T 2*K n"], Bool[np.ndarray, "T L"]]:
    """The linearised system the EKF (any Jacobian variant) uses on a run.

    controls (T, m), observations with leading axis T; truth_pose (T, 3) and
    landmarks (L, 2) for the "ideal" variant. Returns NumPy (transitions (T, n, n):
    Phi_t = diag(F_t, I) from the state after step t-1 to the predicted state of
    step t; measurement_jacobians (T, 2K, n): the dense H_t of the update of step t
    (zero rows for slots that do not update); active (T, L): the map after step t).
    With iterations > 1 the Jacobians are those of the first iteration.
    """
    state, truth = _start(params, prior, controls, config, truth_pose, landmarks)
    phi, h, active = linearisation_scan(params, state, jnp.asarray(controls), observations, *truth, config=config)
    return np.asarray(phi), np.asarray(h), np.asarray(active)


@functools.partial(jax.jit, static_argnames="config")
def linearisation_scan(
    params: EKFParams,
    state: EKFState,
    controls: Float[Array, "T m"],
    observations: Observations,
    truth_pose: Float[Array, "T 3"] | None,
    landmarks: Float[Array, "L 2"] | None,
    *,
    config: EKFConfig,
) -> tuple[Float[Array, "T n n"], Float[Array, "T 2*K n"], Bool[Array, "T L"]]:
    """The compiled part of `linearised_system`, from the EKF state `state`: (Phi (T, n, n),
    dense H (T, 2K, n), active (T, L)). truth_pose (T, 3) and landmarks (L, 2) or None (not "ideal")."""
    d, n = config.motion.dim, config.motion.dim + 2 * config.num_landmarks

    def body(state, inputs):
        u, obs, true_pose = inputs
        f, _ = ekf.motion_jacobians(state, u, config, truth_pose=true_pose)
        pred, _, new = _cycle(params, state, u, obs, true_pose, landmarks, config)
        hx, hm = ekf.measurement_jacobians(pred, obs, config, truth_pose=true_pose, landmarks=landmarks)
        k = obs.z.shape[0]
        idx = d + 2 * jnp.clip(obs.label, 0, config.num_landmarks - 1)
        h = jnp.zeros((k, 2, n), hx.dtype).at[:, :, :d].set(hx)
        h = h.at[jnp.arange(k)[:, None, None], jnp.arange(2)[None, :, None], idx[:, None, None] + jnp.arange(2)[None, None, :]].add(hm)
        phi = jnp.eye(n, dtype=f.dtype).at[:d, :d].set(f)
        return new, (phi, h.reshape(2 * k, n), new.active)

    return jax.lax.scan(body, state, (controls, observations, truth_pose))[1]


def unobservable_dimension(
    params: EKFParams,
    prior: Gaussian,
    controls: Float[ArrayLike, "T m"],
    observations: Observations,
    config: EKFConfig,
    truth_pose: Float[ArrayLike, "T 3"] | None = None,
    landmarks: Float[ArrayLike, "L 2"] | None = None,
    rtol: float = 1e-9,
) -> int:
    """Dimension of the null space of the EKF's observability matrix on a run, from the
    first step after which every landmark of the map is active to the end
    (`jaxslam.analysis.theory.observability_nullity`: 3 when the linearisation keeps
    the unobservable subspace, 2 when the heading has become spuriously observable).
    Inputs as `linearised_system`; a run that never maps every landmark is a ValueError.
    """
    return observability_nullity(*linearised_system(params, prior, controls, observations, config, truth_pose, landmarks), rtol)


def covariance_monotonicity(
    params: EKFParams,
    prior: Gaussian,
    controls: Float[ArrayLike, "T m"],
    observations: Observations,
    config: EKFConfig,
    truth_pose: Float[ArrayLike, "T 3"] | None = None,
    landmarks: Float[ArrayLike, "L 2"] | None = None,
) -> Monotonicity:
    """Run the EKF (any Jacobian variant) step by step as predict, update, augment and
    check Theorem 1.4 at every step (`jaxslam.analysis.bounds.step_monotonicity`).

    Inputs as `linearised_system`. Returns a `Monotonicity` (NumPy).
    """
    state, truth = _start(params, prior, controls, config, truth_pose, landmarks)
    return Monotonicity.from_steps(*monotonicity_scan(params, state, jnp.asarray(controls), observations, *truth, config=config))


@functools.partial(jax.jit, static_argnames="config")
def monotonicity_scan(
    params: EKFParams,
    state: EKFState,
    controls: Float[Array, "T m"],
    observations: Observations,
    truth_pose: Float[Array, "T 3"] | None,
    landmarks: Float[Array, "L 2"] | None,
    *,
    config: EKFConfig,
) -> tuple[Float[Array, "T n n"], Float[Array, " T"], Float[Array, " T"], Float[Array, " T"]]:
    """The compiled part of `covariance_monotonicity`, from the EKF state `state`: per step
    the outputs of `step_monotonicity`, (P^- - P^+ (T, n, n), map change in the
    prediction (T,), map log dets before and after (T,), (T,)). truth_pose (T, 3) and
    landmarks (L, 2) or None (not "ideal")."""

    def body(state, inputs):
        u, obs, true_pose = inputs
        pred, post, new = _cycle(params, state, u, obs, true_pose, landmarks, config)
        return new, step_monotonicity(state.cov, pred.cov, post.cov, state.active, config.motion.dim)

    return jax.lax.scan(body, state, (controls, observations, truth_pose))[1]


class EKFRuns(NamedTuple):
    """The EKF's estimate after every step of R runs (NumPy): mean (R, T, n), cov
    (R, T, n, n), active (R, T, L) bool; the vehicle's D entries first, then the
    landmarks' (x, y) [m]."""

    mean: np.ndarray
    cov: np.ndarray
    active: np.ndarray

    @property
    def vehicle_dim(self) -> int:
        """D = n - 2L."""
        return self.mean.shape[-1] - 2 * self.active.shape[-1]

    @property
    def pose_mean(self) -> Float[np.ndarray, "R T D"]:
        """(R, T, D)."""
        return self.mean[..., : self.vehicle_dim]

    @property
    def pose_cov(self) -> Float[np.ndarray, "R T D D"]:
        """(R, T, D, D)."""
        d = self.vehicle_dim
        return self.cov[..., :d, :d]

    @property
    def landmark_means(self) -> Float[np.ndarray, "R T L 2"]:
        """(R, T, L, 2) [m]."""
        return self.mean[..., self.vehicle_dim :].reshape(self.active.shape + (2,))

    @property
    def landmark_covs(self) -> Float[np.ndarray, "R T L 2 2"]:
        """(R, T, L, 2, 2): the landmarks' marginal covariances [m^2]."""
        d, L = self.vehicle_dim, self.active.shape[-1]
        blocks = self.cov[..., d:, d:].reshape(self.cov.shape[:-2] + (L, 2, L, 2))
        return np.einsum("...iaib->...iab", blocks)


def covariance_runs(
    params: EKFParams,
    prior: Gaussian,
    controls: Float[ArrayLike, "R T m"],
    observations: Observations,
    config: EKFConfig,
    control_scale: Float[ArrayLike, " T"] | None = None,
    truth_pose: Float[ArrayLike, "T 3"] | None = None,
    landmarks: Float[ArrayLike, "L 2"] | None = None,
) -> EKFRuns:
    """Filter R runs with the EKF from one prior, the control covariance of step t
    scaled by control_scale[t].

    controls (R, T, m), observations with leading axes (R, T); control_scale (T,)
    non-negative (None: 1 at every step; 0 where the robot stands still and its
    odometry is exact); truth_pose (T, 3) and landmarks (L, 2), shared by the runs,
    for the "ideal" variant. Returns the `EKFRuns` after every step.
    """
    if np.ndim(controls) != 3:
        raise ValueError(f"controls must have shape (R, T, m), got {np.shape(controls)}")
    steps = np.shape(controls)[1]
    scale = np.ones(steps) if control_scale is None else np.asarray(control_scale, dtype=float)
    if scale.shape != (steps,) or not np.all(np.isfinite(scale)) or np.any(scale < 0):
        raise ValueError(f"control_scale must be finite, non-negative and of shape ({steps},), got shape {scale.shape}")
    state, truth = _start(params, prior, controls[0], config, truth_pose, landmarks)
    out = covariance_scan(params, state, jnp.asarray(controls), observations, jnp.asarray(scale), *truth, config=config)
    return EKFRuns(*(np.asarray(a) for a in out))


@functools.partial(jax.jit, static_argnames="config")
def covariance_scan(
    params: EKFParams,
    state: EKFState,
    controls: Float[Array, "R T m"],
    observations: Observations,
    control_scale: Float[Array, " T"],
    truth_pose: Float[Array, "T 3"] | None,
    landmarks: Float[Array, "L 2"] | None,
    *,
    config: EKFConfig,
) -> tuple[Float[Array, "R T n"], Float[Array, "R T n n"], Bool[Array, "R T L"]]:
    """The compiled part of `covariance_runs`, from the EKF state `state` shared by the
    runs: (mean (R, T, n), cov (R, T, n, n), active (R, T, L)) after every step.
    truth_pose (T, 3) and landmarks (L, 2) or None (not "ideal")."""

    def body(state, inputs):
        u, obs, scale, true_pose = inputs
        *_, new = _cycle(params._replace(control_cov=scale * params.control_cov), state, u, obs, true_pose, landmarks, config)
        return new, (new.mean, new.cov, new.active)

    def one(u, obs):
        return jax.lax.scan(body, state, (u, obs, control_scale, truth_pose))[1]

    return jax.vmap(one)(controls, observations)
