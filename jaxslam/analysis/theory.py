"""Observability of SLAM: the Fisher information of a batch of constraints and the
observability matrix of the EKF's linearised system.

Fisher information (Wang, Huang and Dissanayake, sec. 1.3.1). The control
information between two poses is a relative-pose constraint
D = (R(th_a)^T (p_b - p_a), th_b - th_a) + w, w ~ N(0, Q) (Eqs. 1.23-1.24);
features are seen with range and bearing, z = h(pose, m) + v, v ~ N(0, R).
Stacking all constraints as M = G(X) + noise with covariance W, the Fisher
information matrix at the true state is FIM = J_G^T W^-1 J_G (Eq. 1.37). An
anchor, a constraint D_0 = X_r1 + w_0 tying the first pose to the origin,
turns absolute SLAM (unobservable: a global translation and rotation leave
every relative measurement unchanged, a null space of dimension 3) into
relative SLAM (full rank).

Observability of the EKF (Huang, Mourikis and Roumeliotis, IJRR 29(5),
2010). The filter's linearised system x_t = Phi_t x_{t-1}, y_t = H_t x_t has
the observability matrix O = [H_t0; H_t0+1 Phi_t0+1; ...]. The nonlinear
system has 3 unobservable directions (global translation and rotation);
Jacobians at the true states or at the first estimates (FEJ) keep all three
(O N = 0 for N = `unobservable_directions`), Jacobians at the current
estimates lose the rotation: O gains rank, and the filter gains spurious
heading information. The EKF's own linearised system along a run is
recorded by `jaxslam.filters.ekf_linearisation`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxslam.linalg import wrap_angle
from jaxslam.models.sensors import RangeBearing

__all__ = [
    "relative_pose",
    "fisher_information",
    "numerical_rank",
    "unobservable_directions",
    "observability_matrix",
    "observability_nullity",
]


def relative_pose(pose_a: Float[ArrayLike, " 3"], pose_b: Float[ArrayLike, " 3"]) -> Float[Array, " 3"]:
    """Pose b in the frame of pose a: (R(th_a)^T (p_b - p_a), wrap(th_b - th_a)) (3,) [m, m, rad]."""
    c, s = jnp.cos(pose_a[2]), jnp.sin(pose_a[2])
    d = pose_b[:2] - pose_a[:2]
    return jnp.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(pose_b[2] - pose_a[2])])


def _check(name, a, shape):
    a = np.asarray(a, dtype=float)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)) or not np.all(np.isfinite(a)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must be a finite array of shape {want}, got {a.shape}")
    return a


def _information(name, cov, dim):
    c = _check(name, cov, (dim, dim))
    if not np.allclose(c, c.T) or np.linalg.eigvalsh(0.5 * (c + c.T)).min() <= 0:
        raise ValueError(f"{name} must be symmetric positive definite")
    return np.linalg.inv(c)


def fisher_information(
    poses: Float[ArrayLike, "N 3"],
    landmarks: Float[ArrayLike, "M 2"],
    sightings: Int[ArrayLike, "S 2"],
    odometry_cov: Float[ArrayLike, "3 3"],
    meas_cov: Float[ArrayLike, "2 2"],
    anchor_cov: Float[ArrayLike, "3 3"] | None = None,
    sensor: RangeBearing | None = None,
) -> Float[np.ndarray, "3*N+2*M 3*N+2*M"]:
    """FIM (3N + 2M, 3N + 2M) of a batch of constraints at the true state.

    poses (N, 3) [m, m, rad], landmarks (M, 2) [m]: the state X = (poses, landmarks);
    consecutive poses are tied by relative-pose constraints with covariance
    odometry_cov (3, 3); sightings (S, 2) int: (pose index, landmark index) of each
    range-bearing observation with covariance meas_cov (2, 2); anchor_cov (3, 3)
    or None: the prior D_0 on the first pose (relative SLAM), None for absolute SLAM.
    sensor: a range-bearing sensor (default: at the vehicle origin, unlimited range).
    Computed by autodiff in the working precision (enable float64 for rank tests).
    """
    poses = _check("poses", poses, (None, 3))
    landmarks = _check("landmarks", landmarks, (None, 2))
    sight = np.asarray(sightings)
    if sight.ndim != 2 or sight.shape[1] != 2 or sight.dtype.kind not in "iu":
        raise ValueError(f"sightings must be an integer array of shape (S, 2), got {sight.shape} {sight.dtype}")
    n_p, n_m = poses.shape[0], landmarks.shape[0]
    if n_p < 1 or np.any(sight[:, 0] < 0) or np.any(sight[:, 0] >= n_p) or np.any(sight[:, 1] < 0) or np.any(sight[:, 1] >= n_m):
        raise ValueError(f"sightings name poses 0..{n_p - 1} and landmarks 0..{n_m - 1}, got {sight.tolist()}")
    sensor = RangeBearing() if sensor is None else sensor
    w_odo, w_meas = _information("odometry_cov", odometry_cov, 3), _information("meas_cov", meas_cov, 2)

    def constraints(x):
        p = x[: 3 * n_p].reshape(n_p, 3)
        m = x[3 * n_p :].reshape(n_m, 2)
        parts = [jax.vmap(relative_pose)(p[:-1], p[1:]).reshape(-1)]
        parts.append(jax.vmap(sensor.h)(p[sight[:, 0]], m[sight[:, 1]]).reshape(-1))
        if anchor_cov is not None:
            parts.insert(0, p[0])
        return jnp.concatenate(parts)

    x = jnp.asarray(np.concatenate([poses.ravel(), landmarks.ravel()]))
    jac = np.asarray(jax.jit(jax.jacfwd(constraints))(x), dtype=float)  # one program, not one per operation
    blocks = [w_odo] * (n_p - 1) + [w_meas] * sight.shape[0]
    if anchor_cov is not None:
        blocks.insert(0, _information("anchor_cov", anchor_cov, 3))
    weight = _block_diag(blocks)
    fim = jac.T @ weight @ jac
    return 0.5 * (fim + fim.T)


def _block_diag(blocks):
    size = sum(b.shape[0] for b in blocks)
    out = np.zeros((size, size))
    i = 0
    for b in blocks:
        out[i : i + b.shape[0], i : i + b.shape[0]] = b
        i += b.shape[0]
    return out


def numerical_rank(matrix: Float[ArrayLike, "r c"], rtol: float = 1e-9) -> int:
    """Number of singular values of matrix (r, c) above rtol times the largest."""
    a = np.asarray(matrix, dtype=float)
    if a.ndim != 2:
        raise ValueError(f"matrix must be 2-D, got shape {a.shape}")
    s = np.linalg.svd(a, compute_uv=False)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0


def unobservable_directions(poses: Float[ArrayLike, "N 3"], landmarks: Float[ArrayLike, "M 2"]) -> Float[np.ndarray, "3*N+2*M 3"]:
    """N (3N + 2M, 3): the global translations (x, y) and the rotation about the
    origin, as directions in the state (poses (N, 3), landmarks (M, 2)):
    pose rows [[1, 0, -y], [0, 1, x], [0, 0, 1]], landmark rows [[1, 0, -m_y], [0, 1, m_x]]."""
    poses = _check("poses", poses, (None, 3))
    landmarks = _check("landmarks", landmarks, (None, 2))

    def rows(p, with_heading):
        r = np.zeros((p.shape[0], 3 if with_heading else 2, 3))
        r[:, 0, 0] = r[:, 1, 1] = 1.0
        r[:, 0, 2], r[:, 1, 2] = -p[:, 1], p[:, 0]
        if with_heading:
            r[:, 2, 2] = 1.0
        return r.reshape(-1, 3)

    return np.concatenate([rows(poses, True), rows(landmarks, False)])


def observability_matrix(transitions: Float[ArrayLike, "T n n"], measurement_jacobians: Float[ArrayLike, "T m n"]) -> Float[np.ndarray, "T*m n"]:
    """O (T m, n) = [H_1 Phi_1; H_2 Phi_2 Phi_1; ...] of x_t = Phi_t x_{t-1}, y_t = H_t x_t
    from x_0; transitions (T, n, n), measurement_jacobians (T, m, n) (zero rows for
    unused slots)."""
    phi = np.asarray(transitions, dtype=float)
    h = np.asarray(measurement_jacobians, dtype=float)
    if phi.ndim != 3 or phi.shape[1] != phi.shape[2] or h.ndim != 3 or h.shape[0] != phi.shape[0] or h.shape[2] != phi.shape[1]:
        raise ValueError(f"transitions must be (T, n, n) and measurement_jacobians (T, m, n), got {phi.shape} and {h.shape}")
    rows, prod = [], np.eye(phi.shape[1])
    for f, hk in zip(phi, h):
        prod = f @ prod
        rows.append(hk @ prod)
    return np.concatenate(rows)


def observability_nullity(
    transitions: Float[ArrayLike, "T n n"], measurement_jacobians: Float[ArrayLike, "T m n"], active: Bool[ArrayLike, "T L"], rtol: float = 1e-9
) -> int:
    """Dimension of the null space of the observability matrix of a SLAM filter's
    linearised system, from the first step after which every landmark of the map is
    active to the end of the run (3 for a linearisation that keeps the unobservable
    subspace, 2 when the heading has become spuriously observable).

    transitions (T, n, n), measurement_jacobians (T, m, n) as `observability_matrix`;
    active (T, L) bool: the map after each step. A run that never maps every
    landmark before its last step is a ValueError.
    """
    phi, h = np.asarray(transitions, dtype=float), np.asarray(measurement_jacobians, dtype=float)
    active = np.asarray(active, dtype=bool)
    if active.ndim != 2 or active.shape[:1] != phi.shape[:1]:
        raise ValueError(f"active must be (T, L) for the T = {phi.shape[:1]} steps of transitions, got shape {active.shape}")
    full = np.flatnonzero(active.all(axis=1))
    if full.size == 0 or full[0] + 1 >= phi.shape[0]:
        raise ValueError("the run never has every landmark of the map active before its last step")
    o = observability_matrix(phi[full[0] + 1 :], h[full[0] + 1 :])
    return o.shape[1] - numerical_rank(o, rtol)
