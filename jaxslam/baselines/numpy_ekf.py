"""EKF-SLAM in plain NumPy, one run at a time: the reference `jaxslam bench` times the JAX filter against.

The same filter as `jaxslam.filters.ekf` (predict; one batch update with all
observations of mapped landmarks, bearings wrapped; then initialisation of the
landmarks seen for the first time from the updated pose), written the way it
is usually written by hand: a Python loop over steps and observations, the
state in NumPy arrays updated in place, sparse measurement Jacobians (only the
vehicle and the observed landmark columns are touched), a Cholesky factor of
the innovation covariance and triangular solves (never an inverse).

Models: `Unicycle` (exact arc or Euler) and `Bicycle` motion, `RangeBearing`
sensor (with a mounting offset); the analytic formulas below are NumPy
transcriptions of `jaxslam.models`.
"""

from __future__ import annotations

import math

import numpy as np
from jaxtyping import Bool, Float, Int
from scipy.linalg import solve_triangular

from jaxslam.models.motion import Bicycle, MotionModel, Unicycle
from jaxslam.models.sensors import RangeBearing, SensorModel


def wrap_angle(a: float | Float[np.ndarray, "*batch"]) -> float | Float[np.ndarray, "*batch"]:
    """Angles [rad] wrapped to (-pi, pi] (the convention of `jaxslam.linalg.wrap_angle`)."""
    return a - 2.0 * math.pi * np.ceil((a - math.pi) / (2.0 * math.pi))


def _sinc_and_derivative(x: float) -> tuple[float, float]:
    """sin(x)/x and its derivative, series near 0."""
    if abs(x) < 1e-3:
        x2 = x * x
        return 1.0 - x2 / 6.0 + x2 * x2 / 120.0, -x / 3.0 + x * x2 / 30.0
    s, c = math.sin(x), math.cos(x)
    return s / x, (x * c - s) / (x * x)


def motion_step(
    model: MotionModel, x: Float[np.ndarray, " 3"], u: Float[np.ndarray, " 2"], dt: float
) -> tuple[Float[np.ndarray, " 3"], Float[np.ndarray, "3 3"], Float[np.ndarray, "3 2"]]:
    """(x' (3,), F = dx'/dx (3, 3), G = dx'/du (3, 2)) for the unicycle or bicycle model."""
    th, v = x[2], u[0]
    f = np.eye(3)
    g = np.zeros((3, 2))
    if isinstance(model, Unicycle) and model.exact:
        w = u[1]
        half = 0.5 * w * dt
        sc, dsc = _sinc_and_derivative(half)
        a = th + half
        ca, sa = math.cos(a), math.sin(a)
        s = v * dt * sc
        f[0, 2], f[1, 2] = -s * sa, s * ca
        ds_dw = v * dt * dsc * 0.5 * dt
        g[:, 0] = dt * sc * ca, dt * sc * sa, 0.0
        g[:, 1] = ds_dw * ca - s * sa * 0.5 * dt, ds_dw * sa + s * ca * 0.5 * dt, dt
        return x + np.array([s * ca, s * sa, w * dt]), f, g
    if isinstance(model, Unicycle):
        c, s = math.cos(th), math.sin(th)
        f[0, 2], f[1, 2] = -v * dt * s, v * dt * c
        g[:, 0] = dt * c, dt * s, 0.0
        g[2, 1] = dt
        return x + np.array([v * dt * c, v * dt * s, u[1] * dt]), f, g
    if isinstance(model, Bicycle):
        steer = u[1]
        a = th + steer
        ca, sa = math.cos(a), math.sin(a)
        f[0, 2], f[1, 2] = -v * dt * sa, v * dt * ca
        g[:, 0] = dt * ca, dt * sa, dt * math.sin(steer) / model.wheelbase
        g[:, 1] = -v * dt * sa, v * dt * ca, v * dt * math.cos(steer) / model.wheelbase
        return x + np.array([v * dt * ca, v * dt * sa, v * dt * math.sin(steer) / model.wheelbase]), f, g
    raise ValueError(f"the NumPy reference has no {type(model).__name__} motion model (unicycle, bicycle)")


def _sensor_position(sensor: RangeBearing, pose: Float[np.ndarray, " 3"]) -> tuple[Float[np.ndarray, " 2"], Float[np.ndarray, " 2"]]:
    """Sensor position (2,) and its derivative with respect to the heading (2,)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    fw, left = sensor.offset
    return pose[:2] + np.array([c * fw - s * left, s * fw + c * left]), np.array([-s * fw - c * left, c * fw - s * left])


def observe(
    sensor: RangeBearing, pose: Float[np.ndarray, " 3"], m: Float[np.ndarray, " 2"]
) -> tuple[Float[np.ndarray, " 2"], Float[np.ndarray, "2 3"], Float[np.ndarray, "2 2"]]:
    """(z = (range, bearing), Hx (2, 3), Hm (2, 2)) of landmark m (2,) seen from pose (3,)."""
    pos, dpos = _sensor_position(sensor, pose)
    d = m - pos
    q = d @ d
    r = math.sqrt(q)
    hm = np.array([[d[0] / r, d[1] / r], [-d[1] / q, d[0] / q]])
    hx = np.empty((2, 3))
    hx[:, :2] = -hm
    hx[:, 2] = -hm @ dpos - np.array([0.0, 1.0])
    return np.array([r, wrap_angle(math.atan2(d[1], d[0]) - pose[2])]), hx, hm


def initialise(
    sensor: RangeBearing, pose: Float[np.ndarray, " 3"], z: Float[np.ndarray, " 2"]
) -> tuple[Float[np.ndarray, " 2"], Float[np.ndarray, "2 3"], Float[np.ndarray, "2 2"]]:
    """(m (2,), Gx (2, 3), Gz (2, 2)): the landmark at measurement z = (range, bearing)."""
    pos, dpos = _sensor_position(sensor, pose)
    a = pose[2] + z[1]
    ca, sa = math.cos(a), math.sin(a)
    gx = np.zeros((2, 3))
    gx[0, 0] = gx[1, 1] = 1.0
    gx[:, 2] = dpos + z[0] * np.array([-sa, ca])
    gz = np.array([[ca, -z[0] * sa], [sa, z[0] * ca]])
    return pos + z[0] * np.array([ca, sa]), gx, gz


def ekf_slam(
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
) -> tuple[Float[np.ndarray, "T 3"], Float[np.ndarray, "T 3 3"]]:
    """Filter one run: controls (T, 2), z (T, K, 2), valid (T, K), label (T, K).

    Returns (pose_mean (T, 3), pose_cov (T, 3, 3)) after each step.
    """
    if not isinstance(sensor, RangeBearing):
        raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (range_bearing)")
    n = 3 + 2 * num_landmarks
    x = np.zeros(n)
    p = np.zeros((n, n))
    x[:3], p[:3, :3] = prior_mean, prior_cov
    active = np.zeros(num_landmarks, bool)
    q, r = np.asarray(control_cov, float), np.asarray(meas_cov, float)
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    for t in range(steps):
        # predict: the vehicle block and its cross-covariances
        x[:3], f, g = motion_step(motion, x[:3], controls[t], dt)
        rows = f @ p[:3]
        rows[:, :3] = rows[:, :3] @ f.T + g @ q @ g.T
        p[:3], p[:, :3] = rows, rows.T

        seen = [k for k in range(len(z[t])) if valid[t, k] and 0 <= label[t, k] < num_landmarks]
        known = [k for k in seen if active[label[t, k]]]
        if known:
            # batch update; P H^T from the vehicle and observed landmark columns only
            m = len(known)
            cols = np.array([[3 + 2 * label[t, k], 4 + 2 * label[t, k]] for k in known])
            hx, hm, innov = np.empty((m, 2, 3)), np.empty((m, 2, 2)), np.empty((m, 2))
            for i, k in enumerate(known):
                zhat, hx[i], hm[i] = observe(sensor, x[:3], x[cols[i]])
                innov[i] = z[t, k] - zhat
                innov[i, 1] = wrap_angle(innov[i, 1])
            pht = np.einsum("nd,iad->nia", p[:, :3], hx) + np.einsum("nib,iab->nia", p[:, cols], hm)
            s = np.einsum("iad,djb->iajb", hx, pht[:3]) + np.einsum("iac,icjb->iajb", hm, pht[cols])
            s[range(m), :, range(m), :] += r
            s = s.reshape(2 * m, 2 * m)
            chol = np.linalg.cholesky(0.5 * (s + s.T))
            a = solve_triangular(chol, pht.reshape(n, 2 * m).T, lower=True, check_finite=False)
            x += a.T @ solve_triangular(chol, innov.reshape(-1), lower=True, check_finite=False)
            p -= a.T @ a
            p = 0.5 * (p + p.T)

        for k in seen:
            if active[label[t, k]]:
                continue
            # a new landmark, from the updated pose, with its cross-covariances
            j = 3 + 2 * label[t, k]
            x[j : j + 2], gx, gz = initialise(sensor, x[:3], z[t, k])
            rows = gx @ p[:3]
            p[j : j + 2], p[:, j : j + 2] = rows, rows.T
            p[j : j + 2, j : j + 2] = gx @ rows[:, :3].T + gz @ r @ gz.T
            active[label[t, k]] = True
        pose_mean[t], pose_cov[t] = x[:3], p[:3, :3]
    return pose_mean, pose_cov


def filter_runs(
    controls: Float[np.ndarray, "R T 2"],
    z: Float[np.ndarray, "R T K 2"],
    valid: Bool[np.ndarray, "R T K"],
    label: Int[np.ndarray, "R T K"],
    prior_means: Float[np.ndarray, "R 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "2 2"],
    meas_cov: Float[np.ndarray, "2 2"],
    *,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
) -> tuple[Float[np.ndarray, "R T 3"], Float[np.ndarray, "R T 3 3"]]:
    """`ekf_slam` on each run in turn: inputs with a leading run axis R, prior_means (R, 3).

    Returns (pose_mean (R, T, 3), pose_cov (R, T, 3, 3)).
    """
    outs = [
        ekf_slam(controls[i], z[i], valid[i], label[i], prior_means[i], prior_cov, control_cov, meas_cov, motion=motion, sensor=sensor, num_landmarks=num_landmarks, dt=dt)
        for i in range(len(controls))
    ]
    return np.stack([o[0] for o in outs]), np.stack([o[1] for o in outs])
