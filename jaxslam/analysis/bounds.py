"""Closed-form limits of EKF-SLAM covariances (Wang, Huang and Dissanayake,
"Simultaneous Localization and Mapping: Exactly Sparse Information Filters",
sec. 1.3.2-1.3.3; Huang and Dissanayake, IEEE T-RO 23(5), 2007), and a check
of the monotonicity of the covariance along a filter run.

Set-up of the theorems: a robot with range-bearing sensing (sensor at the
vehicle origin), poses (x [m], y [m], heading [rad]) and point features
(x, y) [m]. The book orders the pose as (heading, x, y); here the pose is
(x, y, heading) throughout, so its P0 = diag(0.03, 1, 1) is diag(1, 1, 0.03).

With J = [[0, -1], [1, 0]] and, for the feature m seen from the pose p,
d = m - p, r = |d|,

    A = dh/dm = [[dx / r, dy / r], [-dy / r^2, dx / r^2]]      (Eq. 1.76)

the measurement Jacobian is H = [-A, -e, A] with e = (0, 1). Linearised at
the true states, one observation z = h + w gives m = p + A^-1 e heading + ...,
and A^-1 e = J d, so the feature error is T (pose error) + A^-1 w with

    T = [I_2, J d]   (2, 3)                                  (the book's A_e)

All functions here are NumPy (host side) and take arrays in these units,
except `step_monotonicity` (jnp, for use inside a compiled filter scan; the
EKF's is `jaxslam.filters.ekf_linearisation.covariance_monotonicity`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from jaxslam.linalg import cholesky, log_det_chol

__all__ = [
    "feature_jacobian",
    "feature_transfer",
    "stationary_covariance",
    "moving_lower_bound",
    "moving_covariance",
    "heading_information",
    "stationary_posterior",
    "overconfidence",
    "Monotonicity",
    "step_monotonicity",
]

_J = np.array([[0.0, -1.0], [1.0, 0.0]])
_E = np.array([0.0, 1.0])


def _pose(name, pose):
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be a finite (3,) pose (x, y, heading), got shape {p.shape}")
    return p


def _points(name, points):
    m = np.asarray(points, dtype=float)
    if m.ndim == 1:
        m = m[None]
    if m.ndim != 2 or m.shape[1] != 2 or m.shape[0] < 1 or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite feature positions (2,) or (k, 2), got shape {np.shape(points)}")
    return m


def _cov(name, cov, dim, definite=False):
    c = np.asarray(cov, dtype=float)
    if c.shape != (dim, dim) or not np.all(np.isfinite(c)):
        raise ValueError(f"{name} must be a finite ({dim}, {dim}) matrix, got shape {c.shape}")
    if not np.allclose(c, c.T, atol=1e-12 * max(1.0, np.abs(c).max())):
        raise ValueError(f"{name} is not symmetric")
    eig = np.linalg.eigvalsh(c)
    if (definite and eig.min() <= 0) or eig.min() < -1e-12 * max(1.0, eig.max()):
        raise ValueError(f"{name} is not positive {'definite' if definite else 'semi-definite'} (min eigenvalue {eig.min():.3g})")
    return c


def feature_jacobian(pose: Float[ArrayLike, " 3"], m: Float[ArrayLike, " 2"]) -> Float[np.ndarray, "2 2"]:
    """A = dh/dm (2, 2) of range and bearing at pose (3,) and feature m (2,) (Eq. 1.76)."""
    p, m = _pose("pose", pose), _points("m", m)[0]
    dx, dy = m - p[:2]
    q = dx * dx + dy * dy
    if q <= 0:
        raise ValueError("the feature lies at the robot position: range-bearing Jacobian undefined")
    r = np.sqrt(q)
    return np.array([[dx / r, dy / r], [-dy / q, dx / q]])


def feature_transfer(pose: Float[ArrayLike, " 3"], m: Float[ArrayLike, " 2"]) -> Float[np.ndarray, "2 3"]:
    """T = [I_2, J (m - p)] (2, 3): how a pose error moves a feature initialised from
    that pose (the book's A_e = [A^-1 e, E], columns reordered to (x, y, heading))."""
    p, m = _pose("pose", pose), _points("m", m)[0]
    feature_jacobian(p, m)  # checks the range
    return np.concatenate([np.eye(2), (_J @ (m - p[:2]))[:, None]], axis=1)


def _transfers(pose, landmarks):
    return np.concatenate([feature_transfer(pose, m) for m in landmarks])  # (2k, 3)


def stationary_covariance(
    p0: Float[ArrayLike, "3 3"],
    pose: Float[ArrayLike, " 3"],
    landmarks: Float[ArrayLike, "k 2"],
    meas_cov: Float[ArrayLike, "2 2"] | None = None,
    n: int | None = None,
) -> Float[np.ndarray, "3+2*k 3+2*k"]:
    """Joint covariance (3 + 2k, 3 + 2k) of (pose, features) after a stationary robot at
    `pose` with covariance p0 (3, 3) has observed k new features (k, 2) together n
    times, Jacobians at the true states (Theorems 1.5, 1.6).

    The robot block stays p0; feature i has covariance T_i p0 T_i^T + A_i^-1 R A_i^-T / n
    and features i, j the cross-covariance T_i p0 T_j^T. n=None gives the limit
    n -> infinity (Corollaries 1.1, 1.2), which depends on p0 alone and equals the
    robot position covariance for every feature when the heading variance is zero.
    meas_cov R (2, 2) [m^2, rad^2] is needed for finite n.
    """
    p0 = _cov("p0", p0, 3)
    p, lms = _pose("pose", pose), _points("landmarks", landmarks)
    t = _transfers(p, lms)
    w = np.concatenate([np.eye(3), t])
    joint = w @ p0 @ w.T
    if n is not None:
        if meas_cov is None or not (np.isscalar(n) and n >= 1):
            raise ValueError(f"a finite n needs meas_cov and n >= 1, got n={n!r}")
        r = _cov("meas_cov", meas_cov, 2, definite=True)
        for i, m in enumerate(lms):
            a_inv = np.linalg.inv(feature_jacobian(p, m))
            s = slice(3 + 2 * i, 5 + 2 * i)
            joint[s, s] += a_inv @ r @ a_inv.T / n
    return 0.5 * (joint + joint.T)


def _pose_transition(pose_a, pose_b):
    """[[I, J (p_b - p_a)], [0, 1]]: the true-state motion Jacobian from A to B, the
    product of the per-step Jacobians along any path (Eq. 1.103 telescopes)."""
    f = np.eye(3)
    f[:2, 2] = _J @ (pose_b[:2] - pose_a[:2])
    return f


def moving_lower_bound(
    p0: Float[ArrayLike, "3 3"], pose_a: Float[ArrayLike, " 3"], pose_b: Float[ArrayLike, " 3"], landmarks: Float[ArrayLike, "k 2"]
) -> Float[np.ndarray, "3+2*k 3+2*k"]:
    """Lower bound (3 + 2k, 3 + 2k) on the joint covariance at B once the robot has
    observed the features (k, 2) infinitely often at A with pose covariance p0 and
    then moved to B (any path, any control noise, any observations on the way),
    Jacobians at the true states (Theorems 1.7, 1.8, Eq. 1.102):

        [[F p0 F^T, F p0 T^T], [T p0 F^T, T p0 T^T]],  F = [[I, J (p_B - p_A)], [0, 1]],

    T the feature transfers at A. Its feature block is the limit at A: observations
    made away from A never take the feature covariance below it.
    """
    p0 = _cov("p0", p0, 3)
    a, b = _pose("pose_a", pose_a), _pose("pose_b", pose_b)
    w = np.concatenate([_pose_transition(a, b), _transfers(a, _points("landmarks", landmarks))])
    bound = w @ p0 @ w.T
    return 0.5 * (bound + bound.T)


def moving_covariance(
    p0: Float[ArrayLike, "3 3"],
    pose_a: Float[ArrayLike, " 3"],
    pose_b: Float[ArrayLike, " 3"],
    landmarks: Float[ArrayLike, "k 2"],
    control_jacobian: Float[ArrayLike, "3 m"],
    control_cov: Float[ArrayLike, "m m"],
    meas_cov: Float[ArrayLike, "2 2"],
    l: int,
) -> Float[np.ndarray, "3+2*k 3+2*k"]:
    """Joint covariance (3 + 2k, 3 + 2k) after the limit at A, one motion step A -> B with
    control noise, and l observations of the k features at B (Theorems 1.7, 1.8):

        moving_lower_bound + [[G S_l G^T, 0], [0, 0]],
        S_l = (Sigma^-1 + l sum_i H_i^T R^-1 H_i)^-1,  H_i = Hx_i(B) G,

    with G = control_jacobian (3, m) at A, Sigma = control_cov (m, m) positive
    definite, R = meas_cov (2, 2), Hx_i(B) = [-B_i, -e] the pose Jacobian of feature
    i seen from B. S_l -> 0 as l grows when sum_i H_i^T R^-1 H_i is invertible:
    the observations at B only remove the uncertainty added by the motion.
    """
    a, b = _pose("pose_a", pose_a), _pose("pose_b", pose_b)
    lms = _points("landmarks", landmarks)
    g = np.asarray(control_jacobian, dtype=float)
    if g.ndim != 2 or g.shape[0] != 3:
        raise ValueError(f"control_jacobian must be (3, m), got shape {g.shape}")
    sigma = _cov("control_cov", control_cov, g.shape[1], definite=True)
    r = _cov("meas_cov", meas_cov, 2, definite=True)
    if not (np.isscalar(l) and l >= 0):
        raise ValueError(f"l must be a non-negative count, got {l!r}")
    info = np.linalg.inv(sigma)
    r_inv = np.linalg.inv(r)
    for m in lms:
        h = np.concatenate([-feature_jacobian(b, m), -_E[:, None]], axis=1) @ g
        info = info + l * h.T @ r_inv @ h
    s_l = np.linalg.inv(info)
    joint = moving_lower_bound(p0, a, b, lms)
    joint[:3, :3] += g @ s_l @ g.T
    return 0.5 * (joint + joint.T)


def _jacobian_stack(jacobians):
    a = np.asarray(jacobians, dtype=float)
    if a.ndim == 3:
        a = a[:, None]
    if a.ndim != 4 or a.shape[2:] != (2, 2) or a.shape[0] < 1:
        raise ValueError(f"jacobians must have shape (n, 2, 2) or (n, k, 2, 2), got {np.shape(jacobians)}")
    return a


def heading_information(jacobians: Float[ArrayLike, "n 2 2"], meas_cov: Float[ArrayLike, "2 2"]) -> float:
    """Information on the robot heading [rad^-2] that n observations of one stationary
    feature appear to carry when observation j is linearised with its own
    A_j (n, 2, 2) (Theorem 1.9, Eq. 1.112):

        w = n e^T R^-1 e - e^T R^-1 (sum A_j) (sum A_j^T R^-1 A_j)^-1 (sum A_j^T) R^-1 e.

    w = 0 when all A_j are equal (true-state Jacobians): one feature carries no
    heading information. A positive w is spurious and makes the filter overconfident.
    """
    a = _jacobian_stack(jacobians)[:, 0]
    r_inv = np.linalg.inv(_cov("meas_cov", meas_cov, 2, definite=True))
    s = a.sum(0)
    m = np.einsum("jba,bc,jcd->ad", a, r_inv, a)
    n = a.shape[0]
    return float(n * _E @ r_inv @ _E - _E @ r_inv @ s @ np.linalg.solve(m, s.T @ r_inv @ _E))


def stationary_posterior(
    p0: Float[ArrayLike, "3 3"], jacobians: Float[ArrayLike, "n k 2 2"] | Float[ArrayLike, "n 2 2"], meas_cov: Float[ArrayLike, "2 2"]
) -> Float[np.ndarray, "3+2*k 3+2*k"]:
    """Joint covariance (3 + 2k, 3 + 2k) of a stationary robot with pose covariance p0
    (positive definite) and k new features after n observations, observation j of
    feature i linearised with A_ji = jacobians[j, i] (n, k, 2, 2) (or (n, 2, 2) for
    k = 1): the information sum (Eq. 1.65)

        P^-1 = diag(p0^-1, 0) + sum_j H_j^T R^-1 H_j,  H_j = [-A_ji, -e, A_ji] per feature.

    This is what the EKF computes whatever point it linearises at (the first
    observation initialises the feature: the same as an update from an infinite
    prior); with all A_j equal it is `stationary_covariance`. Its heading
    variance, for k = 1, is (p0^-1 + w e3 e3^T)^-1 with w from `heading_information`.
    """
    p0 = _cov("p0", p0, 3, definite=True)
    a = _jacobian_stack(jacobians)
    n_obs, k = a.shape[:2]
    r_inv = np.linalg.inv(_cov("meas_cov", meas_cov, 2, definite=True))
    size = 3 + 2 * k
    info = np.zeros((size, size))
    info[:3, :3] = np.linalg.inv(p0)
    for i in range(k):
        h = np.zeros((n_obs, 2, size))
        h[:, :, :2] = -a[:, i]
        h[:, :, 2] = -_E
        h[:, :, 3 + 2 * i : 5 + 2 * i] = a[:, i]
        info += np.einsum("jas,ab,jbt->st", h, r_inv, h)
    cov = np.linalg.inv(info)
    return 0.5 * (cov + cov.T)


def overconfidence(cov: Float[ArrayLike, "d d"], bound: Float[ArrayLike, "d d"]) -> dict[str, float]:
    """How far a covariance cov (d, d) falls below a lower bound (d, d) (PSD order).

    Returns {"max_ratio": the largest generalised eigenvalue of (bound, cov), i.e.
    max over directions of bound variance / cov variance (<= 1 when cov respects
    the bound), "std_factor": its square root (how many times the bound's standard
    deviation exceeds the filter's in the worst direction), "det_ratio":
    sqrt(det bound / det cov) (area ratio of the ellipses)}.
    """
    c = np.asarray(cov, dtype=float)
    b = np.asarray(bound, dtype=float)
    if c.ndim != 2 or c.shape != b.shape or c.shape[0] != c.shape[1]:
        raise ValueError(f"cov and bound must be square matrices of one shape, got {c.shape} and {b.shape}")
    chol = np.linalg.cholesky(0.5 * (c + c.T))
    x = np.linalg.solve(chol, np.linalg.solve(chol, 0.5 * (b + b.T)).T)
    ratio = float(np.linalg.eigvalsh(0.5 * (x + x.T)).max())
    return {"max_ratio": ratio, "std_factor": float(np.sqrt(max(ratio, 0.0))), "det_ratio": float(np.sqrt(np.linalg.det(b) / np.linalg.det(c)))}


class Monotonicity(NamedTuple):
    """Per-step checks along a run (T,) (Theorem 1.4: prediction leaves the map
    covariance unchanged, an update never increases the covariance).

    update_min_eig: smallest eigenvalue of P_prior - P_post over the state present
    before the update (>= -tol when the covariance does not increase);
    predict_map_change: max |change| of the map block in the prediction;
    map_logdet_before, map_logdet_after: log det of the map block of the landmarks
    active before the step, before and after it (NaN while none is active).
    """

    update_min_eig: np.ndarray
    predict_map_change: np.ndarray
    map_logdet_before: np.ndarray
    map_logdet_after: np.ndarray

    @classmethod
    def from_steps(
        cls,
        update_change: Float[ArrayLike, "T n n"],
        predict_map_change: Float[ArrayLike, " T"],
        map_logdet_before: Float[ArrayLike, " T"],
        map_logdet_after: Float[ArrayLike, " T"],
    ) -> Monotonicity:
        """The checks from the per-step outputs of `step_monotonicity` stacked over T:
        update_change (T, n, n) and the rest (T,); eigenvalues on the host (NumPy)."""
        return cls(np.linalg.eigvalsh(np.asarray(update_change))[:, 0], *(np.asarray(a) for a in (predict_map_change, map_logdet_before, map_logdet_after)))


def _masked_logdet(cov_mm, active):
    """log det of the active landmarks' block of cov_mm (2L, 2L); NaN if none is active or it is not PD."""
    keep = jnp.repeat(active, 2)
    m = jnp.where(keep[:, None] & keep[None, :], cov_mm, jnp.diag(jnp.where(keep, 0.0, 1.0)).astype(cov_mm.dtype))
    logdet = log_det_chol(cholesky(m))
    return jnp.where(jnp.any(active), logdet, jnp.nan)


def step_monotonicity(
    cov: Float[Array, "n n"], predicted: Float[Array, "n n"], updated: Float[Array, "n n"], active: Bool[Array, " L"], vehicle_dim: int
) -> tuple[Float[Array, "n n"], Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """Theorem 1.4 at one filter step (jnp, no LAPACK call: usable inside a compiled scan).

    cov (n, n): the covariance before the step, vehicle first (vehicle_dim D) then
    L landmarks of 2; predicted, updated (n, n): after its prediction and after its
    update (before new landmarks are added); active (L,) bool: the landmarks mapped
    before the step. Returns (P^- - P^+ on the state present before the step (n, n)
    (zero elsewhere), max |change| of the map block in the prediction (), log det of
    the active map block before the step and after its update (), () (NaN while none
    is active)); `Monotonicity.from_steps` turns these, stacked over steps, into the checks.
    """
    d = vehicle_dim
    keep = jnp.concatenate([jnp.ones(d, bool), jnp.repeat(active, 2)])
    diff = jnp.where(keep[:, None] & keep[None, :], predicted - updated, 0.0)
    map_change = jnp.max(jnp.abs(predicted[d:, d:] - cov[d:, d:]))
    return diff, map_change, _masked_logdet(cov[d:, d:], active), _masked_logdet(updated[d:, d:], active)
