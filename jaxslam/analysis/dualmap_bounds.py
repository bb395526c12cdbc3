"""Closed-form upper bounds on the steady-state covariance of SLAM without an absolute orientation
sensor (A. Mourikis and S. Roumeliotis, the analytic upper bounds on SLAM covariance, Secs. III-IV),
derived through the dual-map filter (`jaxslam.filters.dualmap`).

Set-up: N landmarks, all observed at every step by robot-frame relative
positions with noise R_i <= r I_2 [m^2]; odometry of translational and
rotational velocity with standard deviations sigma_v [m/s], sigma_w [rad/s]
over steps of dt [s]; every landmark within rho_o [m] of the robot. Then:

- the relative map's process noise is bounded by Q_u = q I_2N (Eq. 20),
      q = N dt^2 (sigma_v^2 + sigma_w^2 rho_o^2);
- the dual map's Riccati recursion (Eq. 19) with Q_u, R_u = r I_2N and the
  initial value of Eq. 21 bounds the filter's covariance at every step
  (Lemma 3.1); its relative and absolute blocks are those of the constant
  recursion of Eq. 23 (Lemma 3.2), which splits into one 2 x 2 recursion per
  coordinate (`riccati_bounds`), and its steady state after propagation
  (Eq. 22, by Lemma 3.3) is diag((q/2 + s) I, (-q/2 + s) I), s = sqrt(q^2/4 + q r);
- after each update both maps are bounded by r_map I_2N, r_map = -q/2 + s
  (Eqs. 25-26): a landmark's 2 x 2 covariance has trace <= 2 r_map;
- the pose of the maps' least-squares fit (Eqs. 27-33) then has covariance
  <= w (H_th^T H_th)^-1 with w = 2 r_map (Eqs. 34-35; w = a + b - 2c, from the
  blocks a I, b I, c C of the bound, during the transient), H_th,i = [I_2, p~_i],
  |p~_i| = rho_i the robot-landmark distances: the orientation variance
  <= 4 N r_map / sum_ij rho_ij^2 over the landmarks' pairwise distances
  (Eqs. 36-37), <= 4 r_map / ((N - 1) rho_min^2) for a smallest separation
  rho_min (Eq. 38), and the position covariance <= (2 r_map / N + rho_o^2
  P_thth) I_2 (Eq. 39; the OCR text of Eq. 39 keeps only its last term, the
  derivation above it gives both).

All functions are NumPy (host side); bad inputs are ValueErrors with one-line messages.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from jaxtyping import ArrayLike, Float

from jaxslam.models.motion import Unicycle
from jaxslam.models.sensors import RangeBearing, RelativePosition
from jaxslam.types import Scenario

__all__ = [
    "process_noise_bound",
    "map_variance_bound",
    "RiccatiLimit",
    "riccati_limit",
    "RiccatiBounds",
    "riccati_bounds",
    "dual_map_riccati",
    "fit_pose_covariance",
    "pose_covariance_bound",
    "orientation_variance_bound",
    "orientation_variance_bound_min_separation",
    "position_variance_bound",
    "design_bounds",
    "scenario_inputs",
]


def _positive(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number [{unit}], got {value!r}")
    return float(value)


def _count(name: str, value, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{name} must be an integer of at least {least}, got {value!r}")
    return int(value)


def process_noise_bound(landmarks: int, sigma_v: float, sigma_w: float, dt: float, max_range: float) -> float:
    """q [m^2] of Eq. 20, Q_k <= q I_2N: the trace of G Q G^T with every landmark at the largest distance,
    q = N dt^2 (sigma_v^2 + sigma_w^2 rho_o^2); sigma_v [m/s], sigma_w [rad/s], dt [s], max_range rho_o [m]."""
    n = _count("landmarks", landmarks, 1)
    sigma_v, sigma_w = _positive("sigma_v", sigma_v, "m/s"), _positive("sigma_w", sigma_w, "rad/s")
    dt, rho = _positive("dt", dt, "s"), _positive("max_range", max_range, "m")
    return n * dt * dt * (sigma_v**2 + sigma_w**2 * rho**2)


def map_variance_bound(q: float, r: float) -> float:
    """r_map [m^2] of Eqs. 25-26: after every update, both the relative and the absolute map's
    covariance is <= r_map I_2N, r_map = -q/2 + sqrt(q^2/4 + q r); q of Eq. 20, r the bound R_i <= r I_2."""
    q, r = _positive("q", q, "m^2"), _positive("r", r, "m^2")
    return r * q / (q / 2.0 + math.sqrt(q * q / 4.0 + q * r))  # = -q/2 + sqrt(q^2/4 + q r), without cancellation


class RiccatiLimit(NamedTuple):
    """The steady state of the bound, per coordinate [m^2]: relative_predicted = q/2 + s (Eq. 22, after
    propagation), absolute = relative_updated = -q/2 + s = r_map (Eqs. 22, 25, 26); the cross terms vanish."""

    relative_predicted: float
    absolute: float
    relative_updated: float


def riccati_limit(q: float, r: float) -> RiccatiLimit:
    """The closed-form steady state of the dual map's bound (Eq. 22 and Eqs. 25-26), s = sqrt(q^2/4 + q r)."""
    r_map = map_variance_bound(q, r)
    return RiccatiLimit(r_map + q, r_map, r_map)


class RiccatiBounds(NamedTuple):
    """The bound at every step, per coordinate: predicted and updated (T, 2, 2), the 2 x 2 blocks
    [[a, c], [c, b]] of relative and absolute map (the bound is [[a I, c C_k], [c C_k^T, b I]], Lemma 3.2),
    and fit_weight (T,) = a + b - 2c after the update: W_u = H_X P_u H_X^T = fit_weight I_2N."""

    predicted: np.ndarray
    updated: np.ndarray
    fit_weight: np.ndarray


def riccati_bounds(q: float, r: float, steps: int) -> RiccatiBounds:
    """The bound of Lemmas 3.1-3.2 over `steps` steps: the constant recursion of Eq. 23 per coordinate,
    P_{k+1} = P_k - P_k h^T (h P_k h^T + r)^-1 h P_k + diag(q, 0), h = (1, 0), from the propagated
    initial value P_0 = [[q + r, r], [r, r]] (Eq. 21). Step k of the result is the bound after the
    k-th propagation and after the update that follows it."""
    q, r, steps = _positive("q", q, "m^2"), _positive("r", r, "m^2"), _count("steps", steps, 1)
    predicted, updated = np.empty((steps, 2, 2)), np.empty((steps, 2, 2))
    p = np.array([[q + r, r], [r, r]])
    for k in range(steps):
        predicted[k] = p
        gain = p[:, 0] / (p[0, 0] + r)
        updated[k] = p - np.outer(gain, p[0])
        p = updated[k] + np.diag([q, 0.0])
    return RiccatiBounds(predicted, updated, updated[:, 0, 0] + updated[:, 1, 1] - 2.0 * updated[:, 0, 1])


def dual_map_riccati(
    rotations: Float[ArrayLike, " T"], landmarks: int, q: float, r: float
) -> tuple[Float[np.ndarray, "T 4*N 4*N"], Float[np.ndarray, "T 4*N 4*N"]]:
    """The full dual-map Riccati recursion of Eq. 19 with Q_u = q I_2N, R_u = r I_2N, from Eq. 21:
    (predicted, updated) covariances (T, 4N, 4N), Phi_k = diag(I_N kron C(-rotations[k]), I_2N)
    for the robot's turn rotations (T,) [rad] (the numerical solution the closed forms are checked against)."""
    n = _count("landmarks", landmarks, 1)
    q, r = _positive("q", q, "m^2"), _positive("r", r, "m^2")
    eye = np.eye(2 * n)
    h = np.hstack([eye, np.zeros((2 * n, 2 * n))])
    p = np.block([[(q + r) * eye, r * eye], [r * eye, r * eye]])
    out_p, out_u = [], []
    for turn in np.asarray(rotations, float):
        out_p.append(p)
        s = h @ p @ h.T + r * eye
        updated = p - p @ h.T @ np.linalg.solve(s, h @ p)
        out_u.append(0.5 * (updated + updated.T))
        c, sn = math.cos(turn), math.sin(turn)
        phi = np.eye(4 * n)
        phi[: 2 * n, : 2 * n] = np.kron(np.eye(n), np.array([[c, sn], [-sn, c]]))
        p = phi @ out_u[-1] @ phi.T + np.diag(np.r_[np.full(2 * n, q), np.zeros(2 * n)])
    return np.array(out_p), np.array(out_u)


def _fit_jacobian(points: Float[ArrayLike, "N 2"]) -> Float[np.ndarray, "2*N 3"]:
    """H_th (2N, 3) of Eq. 33: block i = [I_2, K p_i] for the landmarks at p_i (N, 2) from the robot in the world frame."""
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2 or not np.all(np.isfinite(p)):
        raise ValueError(f"the landmarks must be finite positions (N, 2) with N >= 2, got shape {p.shape}")
    turn = np.stack([-p[:, 1], p[:, 0]], axis=1)
    return np.concatenate([np.broadcast_to(np.eye(2), (len(p), 2, 2)), turn[:, :, None]], axis=2).reshape(-1, 3)


def fit_pose_covariance(points: Float[ArrayLike, "N 2"], weight: Float[ArrayLike, "2*N 2*N"]) -> Float[np.ndarray, "3 3"]:
    """(H_th^T W^-1 H_th)^-1 (3, 3) (Eqs. 32, 34): the pose covariance of the maps' least-squares fit with
    residual covariance W (2N, 2N), points (N, 2) the landmarks from the robot in the world frame [m]."""
    h = _fit_jacobian(points)
    w = np.asarray(weight, float)
    if w.shape != (len(h), len(h)):
        raise ValueError(f"the weight must be ({len(h)}, {len(h)}), got {w.shape}")
    return np.linalg.inv(h.T @ np.linalg.solve(w, h))


def pose_covariance_bound(points: Float[ArrayLike, "N 2"], weight: float) -> Float[np.ndarray, "3 3"]:
    """w (H_th^T H_th)^-1 (3, 3): the bound of Eq. 35 on the pose covariance (x [m], y [m], heading [rad])
    for W_u = w I_2N (w = 2 r_map at steady state), points (N, 2) the landmarks from the robot [m]."""
    h = _fit_jacobian(points)
    return _positive("weight", weight, "m^2") * np.linalg.inv(h.T @ h)


def orientation_variance_bound(landmarks: Float[ArrayLike, "N 2"], r_map: float) -> float:
    """The bound [rad^2] of Eq. 37 on the heading variance: 4 N r_map / sum_ij rho_ij^2 over the
    pairwise distances of the landmarks (N, 2) [m] (any frame)."""
    p = np.asarray(landmarks, float)
    _fit_jacobian(p)
    distances = np.sum((p[:, None] - p[None]) ** 2)
    if distances <= 0:
        raise ValueError("the landmarks coincide: the orientation is not bounded")
    return 4.0 * len(p) * _positive("r_map", r_map, "m^2") / distances


def orientation_variance_bound_min_separation(landmarks: int, min_separation: float, r_map: float) -> float:
    """The bound [rad^2] of Eq. 38 on the heading variance: 4 r_map / ((N - 1) rho_min^2) for N landmarks
    at least min_separation = rho_min [m] apart."""
    n = _count("landmarks", landmarks, 2)
    return 4.0 * _positive("r_map", r_map, "m^2") / ((n - 1) * _positive("min_separation", min_separation, "m") ** 2)


def position_variance_bound(landmarks: int, r_map: float, orientation_variance: float, max_range: float) -> float:
    """The bound [m^2] of Eq. 39 on each axis of the position covariance: P_pp <= (2 r_map / N +
    rho_o^2 P_thth) I_2 with P_thth the orientation bound [rad^2] and max_range rho_o [m]."""
    n = _count("landmarks", landmarks, 2)
    return 2.0 * _positive("r_map", r_map, "m^2") / n + _positive("max_range", max_range, "m") ** 2 * _positive("orientation_variance", orientation_variance, "rad^2")


def design_bounds(
    landmarks: int,
    sigma_v: float,
    sigma_w: float,
    dt: float,
    max_range: float,
    meas_var: float,
    min_separation: float | None = None,
    landmark_positions: Float[ArrayLike, "N 2"] | None = None,
) -> dict:
    """The guaranteed steady-state accuracy of SLAM with N landmarks (module docstring), as a dict:
    the inputs, q_m2 (Eq. 20), map_var_bound_m2 (r_map, Eqs. 25-26), map_std_bound_m = sqrt(2 r_map)
    (of the trace of a landmark's 2 x 2 covariance), orientation_var_bound_rad2 and
    orientation_std_bound_rad (Eq. 37 from landmark_positions (N, 2) [m] when given, else Eq. 38 from
    min_separation [m]; orientation_form names it), position_var_bound_m2 (per axis, Eq. 39) and
    position_std_bound_m = sqrt(2 position_var_bound_m2) (of the trace of the 2 x 2 position covariance).
    meas_var: r [m^2], R_i <= r I_2."""
    n = _count("landmarks", landmarks, 2)
    r = _positive("meas_var", meas_var, "m^2")
    q = process_noise_bound(n, sigma_v, sigma_w, dt, max_range)
    r_map = map_variance_bound(q, r)
    if landmark_positions is not None:
        positions = np.asarray(landmark_positions, float)
        if positions.shape != (n, 2):
            raise ValueError(f"landmark_positions must be ({n}, 2), got {positions.shape}")
        orientation, form = orientation_variance_bound(positions, r_map), "landmark_distances"
    elif min_separation is not None:
        if _positive("min_separation", min_separation, "m") > 2.0 * max_range:
            raise ValueError(f"min_separation ({min_separation} m) exceeds twice max_range ({max_range} m): two landmarks within max_range of the robot are at most 2 max_range apart")
        orientation, form = orientation_variance_bound_min_separation(n, min_separation, r_map), "min_separation"
    else:
        raise ValueError("the orientation bound needs the landmark geometry: give min_separation (the smallest distance between two landmarks [m]) or landmark_positions")
    position = position_variance_bound(n, r_map, orientation, max_range)
    return {
        "landmarks": n,
        "sigma_v": float(sigma_v),
        "sigma_w": float(sigma_w),
        "dt": float(dt),
        "max_range": float(max_range),
        "meas_var": r,
        "min_separation": None if min_separation is None else float(min_separation),
        "q_m2": q,
        "map_var_bound_m2": r_map,
        "map_std_bound_m": math.sqrt(2.0 * r_map),
        "orientation_form": form,
        "orientation_var_bound_rad2": float(orientation),
        "orientation_std_bound_rad": math.sqrt(orientation),
        "position_var_bound_m2": position,
        "position_std_bound_m": math.sqrt(2.0 * position),
    }


def _in_view(sensor: RangeBearing | RelativePosition, poses: Float[np.ndarray, "T 3"], landmarks: Float[np.ndarray, "L 2"]) -> np.ndarray:
    """(T, L) bool: landmark l within the sensor's range limits and field of view at pose t (its `in_view`, in NumPy)."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    offset = np.asarray(getattr(sensor, "offset", (0.0, 0.0)), float)
    origin = poses[:, :2] + np.stack([c * offset[0] - s * offset[1], s * offset[0] + c * offset[1]], axis=1)
    d = landmarks[None] - origin[:, None]
    ahead, left = c[:, None] * d[..., 0] + s[:, None] * d[..., 1], -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]
    distance = np.hypot(d[..., 0], d[..., 1])
    return (distance >= sensor.min_range) & (distance <= sensor.max_range) & (np.abs(np.arctan2(left, ahead)) <= sensor.fov_half_angle)


def scenario_inputs(scenario: Scenario) -> dict:
    """The arguments of `design_bounds` for a simulated scenario: its landmark count and positions, smallest
    landmark separation [m], odometry noise and step, max_range = the largest distance between its true
    trajectory and a landmark [m], and meas_var = the largest eigenvalue of the robot-frame measurement
    covariance [m^2] (a robot-frame RelativePosition: of R; a RangeBearing: of its Cartesian covariance at
    that distance, max(sigma_r^2, (rho_o sigma_b)^2)). A ValueError for a vehicle without speed and
    turn-rate odometry (the bounds' model, Eqs. 1-3), a sensor of other geometry, or a landmark out of
    view at some step (the bounds assume every landmark observed at every step)."""
    if not isinstance(scenario.motion, Unicycle):
        raise ValueError(f"the bounds take speed and turn-rate odometry (a unicycle); scenario {scenario.name!r} has {scenario.motion.name}")
    landmarks = np.asarray(scenario.landmarks, float)
    if len(landmarks) < 2:
        raise ValueError(f"scenario {scenario.name!r} has fewer than two landmarks")
    in_view = _in_view(scenario.sensor, np.asarray(scenario.truth_pose, float), landmarks)
    if not in_view.all():
        raise ValueError(f"the bounds assume every landmark in view at every step; in scenario {scenario.name!r} {100 * (1 - in_view.mean()):.1f} % of the landmark-step pairs are out of view")
    rho = float(np.linalg.norm(np.asarray(scenario.truth_pose)[:, None, :2] - landmarks[None], axis=-1).max())
    if isinstance(scenario.sensor, RelativePosition) and scenario.sensor.frame == "robot":
        meas_var = float(max(scenario.sigma_r, scenario.sigma_b) ** 2)
    elif isinstance(scenario.sensor, RangeBearing):
        meas_var = float(max(scenario.sigma_r, rho * scenario.sigma_b) ** 2)
    else:
        raise ValueError(f"the bounds take robot-frame relative positions or range-bearing; scenario {scenario.name!r} has {scenario.sensor.name} ({scenario.sensor})")
    gaps = np.linalg.norm(landmarks[:, None] - landmarks[None], axis=-1)[np.triu_indices(len(landmarks), 1)]
    return {
        "landmarks": len(landmarks),
        "sigma_v": float(scenario.sigma_v),
        "sigma_w": float(scenario.sigma_w),
        "dt": float(scenario.dt),
        "max_range": rho,
        "meas_var": meas_var,
        "min_separation": float(gaps.min()),
        "landmark_positions": landmarks,
    }
