"""EIF-SLAM in plain NumPy, one run at a time: the reference `jaxslam bench` times the JAX filter against.

The same filter as `jaxslam.filters.eif`, written the way it is usually
written by hand: a Python loop over steps and observations, a dense
information matrix and vector over the active state, and `np.linalg.solve`
for every inverse. Prediction: the joint information of (previous pose, map,
control noise w) is rewritten in (new pose, map, w) through the linearised
motion model x_r' = F x_r + G w + c (the inverse transform applied to both
sides), and w is marginalised by its Schur complement; y = Y x at the
predicted mean. Update: Y += H^T R^-1 H, y += H^T R^-1 (nu + H x) per
observation, the Jacobians at the prediction; then the mean x = Y^-1 y. New
landmarks: the information of the pseudo-observation m - Gx x_r with noise
Gz R Gz^T. The motion and sensor formulas are those of
`jaxslam.baselines.numpy_ekf`.
"""

from __future__ import annotations

import functools

from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int

from jaxslam.baselines.numpy_ekf import initialise, motion_step, observe, wrap_angle
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, SensorModel
from jaxslam.baselines.runs import each_run


class EIFRun(NamedTuple):
    """pose_mean (T, 3), pose_cov (T, 3, 3) after each step; the final info_vector (n,),
    info_matrix (n, n) (zero rows for inactive landmarks), mean (n,) and active (L,)."""

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    info_vector: np.ndarray
    info_matrix: np.ndarray
    mean: np.ndarray
    active: np.ndarray


def eif_slam(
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
    prior_floor: float = 1e-6,
) -> EIFRun:
    """Filter one run: controls (T, 2), z (T, K, 2), valid (T, K), label (T, K); the prior
    information is (prior_cov + prior_floor I)^-1. Returns an `EIFRun`."""
    if not isinstance(sensor, RangeBearing):
        raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (range_bearing)")
    n = 3 + 2 * num_landmarks
    x, y, info = np.zeros(n), np.zeros(n), np.zeros((n, n))
    x[:3] = prior_mean
    info[:3, :3] = np.linalg.solve(np.asarray(prior_cov, float) + prior_floor * np.eye(3), np.eye(3))
    y[:] = info @ x
    active = np.zeros(num_landmarks, bool)
    q, r = np.asarray(control_cov, float), np.asarray(meas_cov, float)
    m = q.shape[0]
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    for t in range(steps):
        idx = np.concatenate([np.arange(3), 3 + np.flatnonzero(np.repeat(active, 2))])
        a = len(idx)
        # predict: joint information of (x_r, map, w), then (x_r', map, w), then w marginalised
        x_new, f, g = motion_step(motion, x[:3], controls[t], dt)
        joint = np.zeros((a + m, a + m))
        joint[:a, :a] = info[np.ix_(idx, idx)]
        joint[a:, a:] = np.linalg.solve(q, np.eye(m))
        transform = np.eye(a + m)
        transform[:3, :3], transform[:3, a:] = f, g
        back = np.linalg.solve(transform, np.eye(a + m))
        joint = back.T @ joint @ back
        info[np.ix_(idx, idx)] = joint[:a, :a] - joint[:a, a:] @ np.linalg.solve(joint[a:, a:], joint[a:, :a])
        x[:3] = x_new
        y = info @ x

        seen = [k for k in range(len(z[t])) if valid[t, k] and 0 <= label[t, k] < num_landmarks]
        known = [k for k in seen if active[label[t, k]]]
        x_pred = x.copy()
        for k in known:
            j = 3 + 2 * label[t, k]
            zhat, hx, hm = observe(sensor, x_pred[:3], x_pred[j : j + 2])
            h = np.zeros((2, n))
            h[:, :3], h[:, j : j + 2] = hx, hm
            nu = z[t, k] - zhat
            nu[1] = wrap_angle(nu[1])
            info += h.T @ np.linalg.solve(r, h)
            y += h.T @ np.linalg.solve(r, nu + h @ x_pred)
        if known:
            x[idx] = np.linalg.solve(info[np.ix_(idx, idx)], y[idx])
        pose_cov[t] = np.linalg.solve(info[np.ix_(idx, idx)], np.eye(a)[:, :3])[:3]
        pose_mean[t] = x[:3]

        for k in seen:
            if active[label[t, k]]:
                continue
            # a new landmark: the pseudo-observation m - Gx x_r = m^ - Gx x^_r, noise Gz R Gz^T
            j = 3 + 2 * label[t, k]
            lm, gx, gz = initialise(sensor, x[:3], z[t, k])
            h = np.zeros((2, n))
            h[:, :3], h[:, j : j + 2] = -gx, np.eye(2)
            noise = gz @ r @ gz.T
            info += h.T @ np.linalg.solve(noise, h)
            y += h.T @ np.linalg.solve(noise, lm - gx @ x[:3])
            x[j : j + 2] = lm
            active[label[t, k]] = True
    return EIFRun(pose_mean, pose_cov, y, info, x, active)


filter_runs = functools.partial(each_run, eif_slam)
"""`eif_slam` on each run in turn (`jaxslam.baselines.runs.each_run`): the run inputs with a leading run axis R, prior_means (R, 3), then `eif_slam`'s keywords."""
