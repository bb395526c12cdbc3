"""The EKF of one point landmark (2,) seen from a pose: the per-particle maps of Rao-Blackwellised SLAM.

A landmark is a Gaussian, mean m (2,) [m] and covariance P (2, 2), observed
through z = h(pose, m) + N(0, R) with R (2, 2). The pieces below are shared
by FastSLAM, MH-FastSLAM and the GM-PHD map (one component is one landmark).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from jaxslam.linalg import inverse_2x2, joseph_update, symmetrize
from jaxslam.models.sensors import SensorModel

_LOG_2PI = math.log(2.0 * math.pi)


def log_normal_2d(maha: Float[ArrayLike, "..."], log_det: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """log N of a 2-D residual from its squared Mahalanobis distance and the log-determinant of its covariance."""
    return -0.5 * (maha + log_det + 2.0 * _LOG_2PI)


def new_landmark_log_likelihood(meas_cov: Float[ArrayLike, "2 2"], gate: Float[ArrayLike, ""]) -> Float[Array, ""]:
    """log p0 = log N(d; 0, R) at d^T R^-1 d = gate: the ML score of making a new landmark."""
    _, det = inverse_2x2(meas_cov)
    return log_normal_2d(gate, jnp.log(det))


class Innovation(NamedTuple):
    """The predictive innovation of one observation for one landmark.

    nu (2,): residual z - h(pose, m); meas_term (2, 2): Z = Hm P Hm^T + R;
    s_inv (2, 2): inverse of S = Hx Sigma Hx^T + Z (S = Z for a known pose);
    hx (2, D), hm (2, 2): Jacobians; nis (): nu^T S^-1 nu; log_lik (): log N(nu; 0, S).
    """

    nu: jax.Array
    meas_term: jax.Array
    s_inv: jax.Array
    hx: jax.Array
    hm: jax.Array
    nis: jax.Array
    log_lik: jax.Array


def innovation(
    sensor: SensorModel,
    pose: Float[ArrayLike, " D"],
    pose_cov: Float[ArrayLike, "D D"] | None,
    m: Float[ArrayLike, " 2"],
    p: Float[ArrayLike, "2 2"],
    r: Float[ArrayLike, "2 2"],
    z: Float[ArrayLike, " 2"],
) -> Innovation:
    """Predictive innovation of z (2,) for landmark (m (2,), p (2, 2)) from pose (D,).

    pose_cov (D, D): covariance of a pose not yet sampled; None: pose known.
    """
    hx, hm = sensor.jacobians(pose, m)
    nu = sensor.residual(z, sensor.h(pose, m))
    meas_term = hm @ p @ hm.T + r
    s = meas_term if pose_cov is None else meas_term + hx @ pose_cov @ hx.T
    s_inv, det = inverse_2x2(s)
    nis = nu @ s_inv @ nu
    return Innovation(nu, meas_term, s_inv, hx, hm, nis, log_normal_2d(nis, jnp.log(det)))


def landmark_posterior(inn: Innovation, m: Float[ArrayLike, " 2"], p: Float[ArrayLike, "2 2"], r: Float[ArrayLike, "2 2"]) -> tuple[Float[Array, " 2"], Float[Array, "2 2"]]:
    """EKF update of one landmark (m (2,), p (2, 2)) from its innovation at a known pose (Joseph form)."""
    gain = p @ inn.hm.T @ inn.s_inv
    return m + gain @ inn.nu, joseph_update(p, gain, inn.hm, r)


def landmark_init(sensor: SensorModel, pose: Float[ArrayLike, " D"], r: Float[ArrayLike, "2 2"], z: Float[ArrayLike, " 2"]) -> tuple[Float[Array, " 2"], Float[Array, "2 2"]]:
    """New landmark from z (2,) at a known pose (D,): mean inverse(pose, z) (2,), cov Gz R Gz^T (2, 2)."""
    _, gz = sensor.inverse_jacobians(pose, z)
    return sensor.inverse(pose, z), symmetrize(gz @ r @ gz.T)
