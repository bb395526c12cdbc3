"""The dual-map filter in plain NumPy, one run at a time: the reference of `jaxslam.filters.dualmap`.

The same filter (Mourikis and Roumeliotis, Eqs. 11-18 and 27-33), written
the way it is usually written by hand: a Python loop over steps and
observations, the relative and the absolute map in NumPy arrays, the joint
covariance over the active entries, dense Phi and G for the prediction of
the relative copy, a Kalman update with H = [I 0] on the observed relative
landmarks, and the robot pose by the least-squares fit of the two maps
solved by the SVD of their cross-covariance (the Kabsch algorithm), with
`np.linalg.solve` for every inverse. Until the first scan with two mapped
landmarks the pose is dead-reckoned (the EKF's vehicle prediction).
"""

from __future__ import annotations

import functools

from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int

from jaxslam.baselines.numpy_ekf import motion_step
from jaxslam.baselines.numpy_relmap import K_ROT, displacement, observe, predict, rot, scan_points
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.baselines.runs import each_run

class PoseFit(NamedTuple):
    """pose (3,), cov (3, 3) and gain (3, n): the pose error is gain times the state error."""

    pose: np.ndarray
    cov: np.ndarray
    gain: np.ndarray


def fit_pose(mean: Float[np.ndarray, " n"], cov: Float[np.ndarray, "n n"], rows: list[int]) -> PoseFit:
    """The pose that best maps the relative map onto the absolute one (Eqs. 27-33, unweighted; see
    `jaxslam.filters.dualmap`): the rotation of the centred maps by the SVD of their cross-covariance
    (Kabsch), the translation between their centroids; the covariance gain P gain^T with
    gain = -(H_th^T H_th)^-1 H_th^T H_X. mean (n,) = (relative map (2L,), absolute map (2L,)),
    cov (n, n); rows: the mapped landmarks (at least two)."""
    half = len(mean) // 2
    rel = np.array([mean[2 * j : 2 * j + 2] for j in rows])
    ab = np.array([mean[half + 2 * j : half + 2 * j + 2] for j in rows])
    u, _, vt = np.linalg.svd((rel - rel.mean(0)).T @ (ab - ab.mean(0)))
    turn = vt.T @ np.diag([1.0, np.linalg.det(vt.T @ u.T)]) @ u.T
    heading = np.arctan2(turn[1, 0], turn[0, 0])
    pose = np.concatenate([ab.mean(0) - turn @ rel.mean(0), [heading]])
    h_pose, h_state = np.zeros((2 * len(rows), 3)), np.zeros((2 * len(rows), len(mean)))
    for i, j in enumerate(rows):
        h_pose[2 * i : 2 * i + 2] = np.column_stack([np.eye(2), K_ROT @ turn @ rel[i]])
        h_state[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = turn
        h_state[2 * i : 2 * i + 2, half + 2 * j : half + 2 * j + 2] = -np.eye(2)
    gain = -np.linalg.solve(h_pose.T @ h_pose, h_pose.T @ h_state)
    pose_cov = gain @ cov @ gain.T
    return PoseFit(pose, 0.5 * (pose_cov + pose_cov.T), gain)


class DualMapRun(NamedTuple):
    """pose_mean (T, 3), pose_cov (T, 3, 3) after each step; the final mean (4L,) (relative map,
    then absolute map), cov (4L, 4L), active (L,) and anchored (whether the maps were started)."""

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    active: np.ndarray
    anchored: bool


def dualmap_slam(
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
) -> DualMapRun:
    """Filter one run: controls (T, 2), z (T, K, 2), valid (T, K), label (T, K). Returns a `DualMapRun`."""
    L = num_landmarks
    x, p = np.zeros(4 * L), np.zeros((4 * L, 4 * L))
    active, anchored = np.zeros(L, bool), False
    pose, pose_p = np.asarray(prior_mean, float).copy(), np.asarray(prior_cov, float).copy()
    q = np.asarray(control_cov, float)
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    for t in range(steps):
        if anchored:
            # predict: only the relative copy moves (Eq. 11); the pose comes from the fit below
            rel = np.flatnonzero(np.repeat(active, 2))
            moved, g = displacement(motion, controls[t], dt)
            p = predict(x, p, np.concatenate([rel, 2 * L + rel]), list(range(0, len(rel), 2)), moved, g, q)
        else:
            pose, f, g = motion_step(motion, pose, controls[t], dt)
            pose_p = f @ pose_p @ f.T + g @ q @ g.T

        seen = [k for k in range(len(z[t])) if valid[t, k] and 0 <= label[t, k] < L]
        points = {k: scan_points(sensor, z[t, k], meas_cov) for k in seen}
        known = [k for k in seen if active[label[t, k]]]
        if known:  # H = [I 0]
            x, p = observe(x, p, [2 * label[t, k] for k in known], [points[k] for k in known])
        if not anchored and len(seen) >= 2:
            # the maps start: two copies of the scan, the absolute one placed at the dead-reckoned pose (Eq. 13)
            c = rot(pose[2])
            for k in seen:
                i = 2 * label[t, k]
                point, r = points[k]
                x[i : i + 2], x[2 * L + i : 2 * L + i + 2] = point, pose[:2] + c @ point
                p[i : i + 2, i : i + 2] = r
                p[2 * L + i : 2 * L + i + 2, i : i + 2] = c @ r
                p[i : i + 2, 2 * L + i : 2 * L + i + 2] = r @ c.T
                for k2 in seen:
                    i2 = 2 * label[t, k2]
                    tx, tx2 = np.column_stack([np.eye(2), K_ROT @ c @ point]), np.column_stack([np.eye(2), K_ROT @ c @ points[k2][0]])
                    p[2 * L + i : 2 * L + i + 2, 2 * L + i2 : 2 * L + i2 + 2] = tx @ pose_p @ tx2.T + (c @ r @ c.T if k2 == k else 0.0)
                active[label[t, k]] = True
            anchored = True
        if anchored:
            fit = fit_pose(x, p, list(np.flatnonzero(active)))
            pose, pose_p = fit.pose, fit.cov
            c = rot(pose[2])
            for k in seen:
                if active[label[t, k]]:
                    continue
                # a new landmark: relative copy = the scan, absolute copy at the fitted pose
                i = 2 * label[t, k]
                point, r = points[k]
                into = np.column_stack([np.eye(2), K_ROT @ c @ point]) @ fit.gain  # absolute copy error per state error
                rows = into @ p
                x[i : i + 2], x[2 * L + i : 2 * L + i + 2] = point, pose[:2] + c @ point
                p[2 * L + i : 2 * L + i + 2], p[:, 2 * L + i : 2 * L + i + 2] = rows, rows.T
                p[2 * L + i : 2 * L + i + 2, 2 * L + i : 2 * L + i + 2] = rows @ into.T + c @ r @ c.T
                p[i : i + 2, i : i + 2] = r
                p[2 * L + i : 2 * L + i + 2, i : i + 2] = c @ r
                p[i : i + 2, 2 * L + i : 2 * L + i + 2] = r @ c.T
                active[label[t, k]] = True
        pose_mean[t], pose_cov[t] = pose, pose_p
    return DualMapRun(pose_mean, pose_cov, x, p, active, anchored)


filter_runs = functools.partial(each_run, dualmap_slam)
"""`dualmap_slam` on each run in turn (`jaxslam.baselines.runs.each_run`): the run inputs with a leading run axis R, prior_means (R, 3), then `dualmap_slam`'s keywords."""
