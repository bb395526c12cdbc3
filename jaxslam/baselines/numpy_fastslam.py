"""FastSLAM 1.0 and 2.0 in plain NumPy, one run at a time: the reference `jaxslam bench` times the JAX filter against.

The same filter as `jaxslam.filters.fastslam` with known association (labels),
written the way it is usually written by hand: Python loops over steps,
particles and each particle's observations, one landmark EKF at a time, the
particles as lists of NumPy arrays.

All randomness comes in pre-drawn, so that given the draws of the JAX filter
the two give the same estimates:
- init_noise (N, 3): standard normals of the version-1 initial poses
  (mean + chol(cov) eps; unused in version 2);
- step_noise (T, N, m) (version 1: control noise u + chol(Q) eps) or
  (T, N, 3) (version 2: proposal samples mu + chol(Sigma) eps);
- resample_uniforms (T,): the uniform U of systematic resampling
  u_k = (k + U) / N, used at the steps where ESS < ess_threshold N.
Cholesky factors get the jitter of the JAX filter (100 eps_machine times each
diagonal entry plus eps_machine^2), so singular covariances can be sampled.

Models: those of `jaxslam.baselines.numpy_ekf` (unicycle and bicycle motion,
range-bearing sensor).
"""

from __future__ import annotations

import math

import numpy as np
from jaxtyping import Bool, Float, Int

from jaxslam.baselines.numpy_ekf import initialise, motion_step, observe, wrap_angle
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, SensorModel

_EPS = np.finfo(np.float64).eps


def sampling_factor(cov: Float[np.ndarray, "n n"]) -> Float[np.ndarray, "n n"]:
    """Lower Cholesky factor (n, n) of cov + diag(100 eps |cov_ii| + eps^2), cov (n, n) PSD."""
    cov = 0.5 * (cov + cov.T)
    return np.linalg.cholesky(cov + np.diag(100.0 * _EPS * np.abs(np.diag(cov)) + _EPS * _EPS))


def _joseph(p, k, h, r):
    """(I - K H) P (I - K H)^T + K R K^T, symmetrised."""
    a = np.eye(len(p)) - k @ h
    out = a @ p @ a.T + k @ r @ k.T
    return 0.5 * (out + out.T)


def _log_gaussian(nu, s):
    """log N(nu; 0, S) of a 2-vector."""
    return -0.5 * (nu @ np.linalg.solve(s, nu) + math.log(np.linalg.det(s)) + 2.0 * math.log(2.0 * math.pi))


def _weighted_pose(poses, pose_covs, w, reference):
    """Weighted pose mean (3,) and covariance (3, 3), heading averaged on the circle around particle `reference`."""
    th = poses[:, 2]
    rel = wrap_angle(th - th[reference])
    mean = w @ poses
    mean[2] = th[reference] + math.atan2(w @ np.sin(rel), w @ np.cos(rel))
    dev = poses - mean
    dev[:, 2] = wrap_angle(dev[:, 2])
    cov = (w[:, None] * dev).T @ dev + np.einsum("n,nij->ij", w, pose_covs)
    return mean, 0.5 * (cov + cov.T)


def _systematic(log_w, uniform):
    """Ancestors (N,) of systematic resampling with offset `uniform` (inverse cdf, as in `jaxslam.particles`)."""
    n = len(log_w)
    cdf = np.cumsum(np.exp(log_w - log_w.max()))
    cdf /= cdf[-1]
    u = np.minimum((np.arange(n) + uniform) / n, np.nextafter(1.0, 0.0))
    return np.minimum(np.searchsorted(cdf, u, side="right"), n - 1)


def fastslam(controls: Float[np.ndarray, "T m"], z: Float[np.ndarray, "T K 2"], valid: Bool[np.ndarray, "T K"], label: Int[np.ndarray, "T K"],
             prior_mean: Float[np.ndarray, " 3"], prior_cov: Float[np.ndarray, "3 3"], control_cov: Float[np.ndarray, "m m"], meas_cov: Float[np.ndarray, "2 2"],
             init_noise: Float[np.ndarray, "N 3"], step_noise: Float[np.ndarray, "T N _"], resample_uniforms: Float[np.ndarray, " T"], *,
             version: int, motion: MotionModel, sensor: SensorModel, num_landmarks: int, dt: float,
             ess_threshold: float = 0.75) -> tuple[Float[np.ndarray, "T 3"], Float[np.ndarray, "T 3 3"]]:  # fmt: skip
    """Filter one run: controls (T, m), z (T, K, 2), valid (T, K), label (T, K); noise as in the module docstring.

    Returns (pose_mean (T, 3), pose_cov (T, 3, 3)): the weighted particle
    estimate after each step, before resampling.
    """
    if not isinstance(sensor, RangeBearing):
        raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (range_bearing)")
    if version not in (1, 2):
        raise ValueError(f"version must be 1 or 2, got {version!r}")
    n = len(step_noise[0])
    q, r = np.asarray(control_cov, float), np.asarray(meas_cov, float)
    prior_mean, prior_cov = np.asarray(prior_mean, float), np.asarray(prior_cov, float)
    if version == 1:
        poses = [prior_mean + sampling_factor(prior_cov) @ init_noise[i] for i in range(n)]
        pose_covs = [np.zeros((3, 3)) for _ in range(n)]
    else:
        poses = [prior_mean.copy() for _ in range(n)]
        pose_covs = [prior_cov.copy() for _ in range(n)]
    means = [np.zeros((num_landmarks, 2)) for _ in range(n)]
    covs = [np.zeros((num_landmarks, 2, 2)) for _ in range(n)]
    active = [np.zeros(num_landmarks, bool) for _ in range(n)]
    log_w = np.full(n, -math.log(n))
    chol_q = sampling_factor(q)
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    for t in range(steps):
        scan = [k for k in range(len(z[t])) if valid[t, k] and 0 <= label[t, k] < num_landmarks]
        scan = [k for i, k in enumerate(scan) if label[t, k] not in [label[t, j] for j in scan[:i]]]  # a repeated label is ignored
        for i in range(n):
            if version == 1:
                pose, _, _ = motion_step(motion, poses[i], controls[t] + chol_q @ step_noise[t, i], dt)
            else:
                mu, f, g = motion_step(motion, poses[i], controls[t], dt)
                sigma = f @ pose_covs[i] @ f.T + g @ q @ g.T
                sigma = 0.5 * (sigma + sigma.T)
                for k in scan:
                    j = label[t, k]
                    if not active[i][j]:
                        continue
                    zhat, hx, hm = observe(sensor, mu, means[i][j])
                    nu = z[t, k] - zhat
                    nu[1] = wrap_angle(nu[1])
                    zterm = hm @ covs[i][j] @ hm.T + r
                    s = hx @ sigma @ hx.T + zterm
                    log_w[i] += _log_gaussian(nu, s)
                    gain = sigma @ hx.T @ np.linalg.inv(s)
                    mu = mu + gain @ nu
                    sigma = _joseph(sigma, gain, hx, zterm)
                if scan:
                    pose, pose_covs[i] = mu + sampling_factor(sigma) @ step_noise[t, i], np.zeros((3, 3))
                else:
                    pose, pose_covs[i] = mu, sigma
            for k in scan:
                j = label[t, k]
                if active[i][j]:
                    zhat, _, hm = observe(sensor, pose, means[i][j])
                    nu = z[t, k] - zhat
                    nu[1] = wrap_angle(nu[1])
                    s = hm @ covs[i][j] @ hm.T + r
                    if version == 1:
                        log_w[i] += _log_gaussian(nu, s)
                    gain = covs[i][j] @ hm.T @ np.linalg.inv(s)
                    means[i][j] = means[i][j] + gain @ nu
                    covs[i][j] = _joseph(covs[i][j], gain, hm, r)
                else:
                    means[i][j], _, gz = initialise(sensor, pose, z[t, k])
                    p = gz @ r @ gz.T
                    covs[i][j] = 0.5 * (p + p.T)
                    active[i][j] = True
            poses[i] = pose

        log_w -= log_w.max() + math.log(np.sum(np.exp(log_w - log_w.max())))
        w = np.exp(log_w)
        pose_mean[t], pose_cov[t] = _weighted_pose(np.array(poses), np.array(pose_covs), w, int(np.argmax(log_w)))
        if 1.0 / np.sum(w * w) < ess_threshold * n:
            ancestors = _systematic(log_w, resample_uniforms[t])
            poses = [poses[a].copy() for a in ancestors]
            pose_covs = [pose_covs[a].copy() for a in ancestors]
            means = [means[a].copy() for a in ancestors]
            covs = [covs[a].copy() for a in ancestors]
            active = [active[a].copy() for a in ancestors]
            log_w = np.full(n, -math.log(n))
    return pose_mean, pose_cov


def draw_noise(
    rng: np.random.Generator, steps: int, num_particles: int, version: int, control_dim: int = 2
) -> tuple[Float[np.ndarray, "N 3"], Float[np.ndarray, "T N _"], Float[np.ndarray, " T"]]:
    """(init_noise (N, 3), step_noise (T, N, m or 3), resample_uniforms (T,)) drawn from `rng`."""
    width = control_dim if version == 1 else 3
    return rng.standard_normal((num_particles, 3)), rng.standard_normal((steps, num_particles, width)), rng.random(steps)


def filter_runs(
    controls: Float[np.ndarray, "R T m"],
    z: Float[np.ndarray, "R T K 2"],
    valid: Bool[np.ndarray, "R T K"],
    label: Int[np.ndarray, "R T K"],
    prior_means: Float[np.ndarray, "R 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "m m"],
    meas_cov: Float[np.ndarray, "2 2"],
    *,
    version: int,
    num_particles: int,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
    ess_threshold: float = 0.75,
    seed: int = 0,
) -> tuple[Float[np.ndarray, "R T 3"], Float[np.ndarray, "R T 3 3"]]:
    """`fastslam` on each run in turn (inputs with a leading run axis R, prior_means (R, 3)), noise from NumPy's generator with `seed`.

    Returns (pose_mean (R, T, 3), pose_cov (R, T, 3, 3)).
    """
    rng = np.random.default_rng(seed)
    outs = []
    for i in range(len(controls)):
        noise = draw_noise(rng, len(controls[i]), num_particles, version, np.shape(controls)[-1])
        outs.append(fastslam(controls[i], z[i], valid[i], label[i], prior_means[i], prior_cov, control_cov, meas_cov, *noise,
                             version=version, motion=motion, sensor=sensor, num_landmarks=num_landmarks, dt=dt, ess_threshold=ess_threshold))  # fmt: skip
    return np.stack([o[0] for o in outs]), np.stack([o[1] for o in outs])
