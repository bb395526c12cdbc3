"""The robocentric relative-map EKF in plain NumPy, one run at a time: the reference of `jaxslam.filters.relmap`.

The same filter, written the way it is usually written by hand: a Python
loop over steps and observations, the state (the world frame seen from the
robot, then the landmarks in the robot frame) in NumPy arrays over the
active entries, dense Phi and G matrices for the prediction (Mourikis and
Roumeliotis, Eqs. 7-10), a Kalman update with H selecting the observed
landmarks (Eq. 14) and `np.linalg.solve` for every inverse. The motion
formulas are those of `jaxslam.baselines.numpy_ekf` at the zero pose (the
robot's displacement in its own frame); a range-bearing scan is turned into
robot-frame points by its inverse model at the zero pose.
"""

from __future__ import annotations

import functools

import math
from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int

from jaxslam.baselines.numpy_ekf import initialise, motion_step
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, RelativePosition, SensorModel
from jaxslam.baselines.runs import each_run

K_ROT = np.array([[0.0, -1.0], [1.0, 0.0]])
"""d C(a) / da = C(a) K_ROT for the rotation C(a) = [[cos a, -sin a], [sin a, cos a]]."""


def rot(a: float) -> Float[np.ndarray, "2 2"]:
    """The rotation matrix C(a) (2, 2) of the angle a [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def displacement(motion: MotionModel, u: Float[np.ndarray, " 2"], dt: float) -> tuple[Float[np.ndarray, " 3"], Float[np.ndarray, "3 2"]]:
    """(the robot's pose after the step in its frame before it (3,), its Jacobian with respect to u (3, 2))."""
    moved, _, g = motion_step(motion, np.zeros(3), u, dt)
    return moved, g


def moved_point(p: Float[np.ndarray, " 2"], moved: Float[np.ndarray, " 3"], g: Float[np.ndarray, "3 2"]) -> tuple[Float[np.ndarray, " 2"], Float[np.ndarray, "2 2"]]:
    """(a robot-frame point p (2,) in the robot's frame after the step, its Jacobian G_i (2, 2)
    with respect to the control): p' = C(-dth) (p - d), G_i = -C(-dth) dd/du - K p' dth/du (Eqs. 4, 9)."""
    c = rot(-moved[2])
    new = c @ (p - moved[:2])
    return new, -c @ g[:2] - np.outer(K_ROT @ new, g[2])


def scan_points(sensor: SensorModel, z: Float[np.ndarray, " 2"], meas_cov: Float[np.ndarray, "2 2"]) -> tuple[Float[np.ndarray, " 2"], Float[np.ndarray, "2 2"]]:
    """(the landmark in the robot frame (2,), its covariance (2, 2)) of one measurement z."""
    if isinstance(sensor, RelativePosition) and sensor.frame == "robot":
        return np.asarray(z, float), np.asarray(meas_cov, float)
    if isinstance(sensor, RangeBearing):
        point, _, gz = initialise(sensor, np.zeros(3), z)
        return point, gz @ meas_cov @ gz.T
    raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (relative_position in the robot frame, range_bearing)")


def predict(
    x: Float[np.ndarray, " n"], p: Float[np.ndarray, "n n"], idx: Int[np.ndarray, " a"], blocks: list[int], moved: Float[np.ndarray, " 3"], g: Float[np.ndarray, "3 2"], q: Float[np.ndarray, "2 2"], heading: int | None = None
) -> Float[np.ndarray, "n n"]:
    """The points at the positions `blocks` of the active entries idx (a,) moved into the new robot frame
    (Eqs. 7-10): x changed in place, the covariance returned, with Phi = C(-dth) on those blocks and the
    identity on the other active entries; `heading`: the position in idx of an angle that turns back by dth."""
    phi, gmat = np.eye(len(idx)), np.zeros((len(idx), 2))
    for b in blocks:
        j = idx[b : b + 2]
        x[j], gmat[b : b + 2] = moved_point(x[j], moved, g)
        phi[b : b + 2, b : b + 2] = rot(-moved[2])
    if heading is not None:
        x[idx[heading]] -= moved[2]
        gmat[heading] = -g[2]
    p = p.copy()
    p[np.ix_(idx, idx)] = phi @ p[np.ix_(idx, idx)] @ phi.T + gmat @ q @ gmat.T
    return p


def observe(
    x: Float[np.ndarray, " n"], p: Float[np.ndarray, "n n"], entries: list[int], points: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[Float[np.ndarray, " n"], Float[np.ndarray, "n n"]]:
    """(x, p) after the entries (each the first of a pair) observed directly as points [(z (2,), R (2, 2))] (Eqs. 14-16)."""
    cols = np.concatenate([e + np.arange(2) for e in entries])
    s = p[np.ix_(cols, cols)].copy()
    for i, (_, r) in enumerate(points):
        s[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] += r
    gain = np.linalg.solve(s, p[cols]).T
    x = x + gain @ (np.concatenate([z for z, _ in points]) - x[cols])
    p = p - gain @ p[cols]
    return x, 0.5 * (p + p.T)


def pose_of_origin(origin: Float[np.ndarray, " 3"]) -> tuple[Float[np.ndarray, " 3"], Float[np.ndarray, "3 3"]]:
    """(the pose (3,) whose frame sees the world frame at `origin` (3,), its Jacobian (3, 3)):
    heading -o_th, position -C(heading) o_p; the same map turns a pose into the origin it sees."""
    heading = -origin[2]
    c = rot(heading)
    position = -c @ origin[:2]
    jac = np.zeros((3, 3))
    jac[:2, :2], jac[:2, 2], jac[2, 2] = -c, -K_ROT @ position, -1.0
    return np.array([position[0], position[1], heading]), jac


class RelMapRun(NamedTuple):
    """pose_mean (T, 3), pose_cov (T, 3, 3) after each step; the final mean (3 + 2L,) (the world
    frame seen from the robot, then the landmarks in the robot frame), cov (3 + 2L, 3 + 2L), active (L,)."""

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    active: np.ndarray


def relmap_slam(
    controls: Float[np.ndarray, "T 2"],
    z: Float[np.ndarray, "T K 2"],
    valid: Bool[np.ndarray, "T K"],
    label: Int[np.ndarray, "T K"],
    prior_mean: Float[np.ndarray, " 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "2 2"],
    meas_cov: Float[np.ndarray, "2 2"],
    *,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
) -> RelMapRun:
    """Filter one run: controls (T, 2), z (T, K, 2), valid (T, K), label (T, K). Returns a `RelMapRun`."""
    n = 3 + 2 * num_landmarks
    x, p = np.zeros(n), np.zeros((n, n))
    x[:3], jac = pose_of_origin(np.asarray(prior_mean, float))
    p[:3, :3] = jac @ prior_cov @ jac.T
    active = np.zeros(num_landmarks, bool)
    q = np.asarray(control_cov, float)
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    for t in range(steps):
        # predict: every point moves into the new robot frame, the origin's heading turns back
        idx = np.concatenate([np.arange(3), 3 + np.flatnonzero(np.repeat(active, 2))])
        moved, g = displacement(motion, controls[t], dt)
        p = predict(x, p, idx, [0, *range(3, len(idx), 2)], moved, g, q, heading=2)  # the origin's position, each landmark

        seen = [k for k in range(len(z[t])) if valid[t, k] and 0 <= label[t, k] < num_landmarks]
        points = {k: scan_points(sensor, z[t, k], meas_cov) for k in seen}
        known = [k for k in seen if active[label[t, k]]]
        if known:
            x, p = observe(x, p, [3 + 2 * label[t, k] for k in known], [points[k] for k in known])
        for k in seen:
            if not active[label[t, k]]:
                j = 3 + 2 * label[t, k]
                x[j : j + 2], p[j : j + 2, j : j + 2] = points[k]
                active[label[t, k]] = True
        pose_mean[t], jac = pose_of_origin(x[:3])
        pose_cov[t] = jac @ p[:3, :3] @ jac.T
    return RelMapRun(pose_mean, pose_cov, x, p, active)


filter_runs = functools.partial(each_run, relmap_slam)
"""`relmap_slam` on each run in turn (`jaxslam.baselines.runs.each_run`): the run inputs with a leading run axis R, prior_means (R, 3), then `relmap_slam`'s keywords."""
