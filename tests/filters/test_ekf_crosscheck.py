"""EKF-SLAM against the filters of other libraries, from a prior map (no landmark initialisation).

- EKF localisation on a known map (a prior map of zero covariance): range-bearing
  sensing from a unicycle, against dynamax's `extended_kalman_filter`
  (filtered means, covariances and the marginal log-likelihood).
- Linear-Gaussian SLAM (random-walk vehicle, world-frame relative positions,
  an uncertain prior map, scans with missing and invalid slots) against
  filterpy's `KalmanFilter`.

Both start jaxslam's filter from `filt.init` with the prior map written into the
state, and scan `filt.step`: one compiled program per test.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dynamax.nonlinear_gaussian_ssm import ParamsNLGSSM, extended_kalman_filter, inference_ekf
from dynamax.utils.utils import psd_solve
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag

from jaxslam.filters import ekf
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition, Unicycle
from jaxslam.types import Gaussian, Observations

STEPS, DT = 10, 0.5
LANDMARKS = np.array([[6.0, -3.0], [8.0, 2.5], [12.0, -1.0], [10.0, 5.0]])
L = len(LANDMARKS)


def filter_from_prior_map(filt, params, prior, map_cov):
    """(controls (T, m), obs) -> ((mean (D,), cov (D, D)) of the first prediction, outputs), as NumPy:
    `filt` started from `prior` (the vehicle) and every landmark mapped at LANDMARKS with
    covariance map_cov (2L, 2L); one compiled program."""
    d = filt.config.motion.dim

    @jax.jit
    def go(controls, obs):
        state = filt.init(params, prior, None)
        state = state._replace(mean=state.mean.at[d:].set(LANDMARKS.reshape(-1)), cov=state.cov.at[d:, d:].set(map_cov), active=jnp.ones(L, bool))
        _, out = jax.lax.scan(lambda s, inputs: filt.step(params, s, *inputs), state, (controls, obs))
        first = ekf.predict(params, state, controls[0], filt.config)
        return (first.mean[:d], first.cov[:d, :d]), out

    return lambda controls, obs: jax.tree.map(np.asarray, go(controls, obs))


def test_localisation_on_a_known_map_equals_dynamax_ekf(monkeypatch):
    """dynamax's EKF takes additive process noise, jaxslam's control noise enters through
    G Q G^T: dynamax's state is (pose, control noise w), f(pose, w) = (motion(pose, u + w), 0)
    with noise (0, Q), so w ~ N(0, Q) stays independent of the pose and its prediction
    is F P F^T + G Q G^T (dynamax takes F and G by jacfwd). dynamax filters from the
    prediction of step 0 (it updates before it predicts), so that one is jaxslam's.
    Bearings stay far from +-pi, where dynamax's unwrapped residual y - h would differ."""
    # dynamax adds 1e-9 I to S in its gain (psd_solve's diagonal_boost), a regularisation that
    # the EKF does not have: here it moves the pose means by 3e-7 and the log-likelihood by 4e-5
    monkeypatch.setattr(inference_ekf, "psd_solve", lambda a, b: psd_solve(a, b, diagonal_boost=0.0))
    rng = np.random.default_rng(0)
    motion, sensor = Unicycle(), RangeBearing()
    q, r = np.diag([0.1, 0.05]) ** 2, np.diag([0.1, 0.02]) ** 2
    controls = np.array([1.0, 0.1]) + rng.normal(0, 0.1, (STEPS, 2))
    k = np.arange(1, STEPS + 1)
    truth = np.c_[0.5 * k, 0.05 * k**1.5, 0.1 * np.sin(k)]
    labels = np.array([rng.permutation(L) for _ in range(STEPS)])
    d = LANDMARKS[labels] - truth[:, None, :2]
    z = np.stack([np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0]) - truth[:, None, 2]], -1) + rng.normal(0, [0.1, 0.02], (STEPS, L, 2))
    obs = Observations(z, np.ones((STEPS, L), bool), labels.astype(np.int32))
    params = ekf.EKFParams(q, r)
    prior = Gaussian(np.zeros(3), np.diag([0.05, 0.05, 0.01]) ** 2)
    filt = ekf.build(ekf.EKFConfig(motion, sensor, num_landmarks=L, dt=DT, landmark_outputs=False))
    first, out = filter_from_prior_map(filt, params, prior, np.zeros((2 * L, 2 * L)))(controls, obs)

    def dynamics(state, u):
        return jnp.concatenate([motion(state[:3], u[:2] + state[3:], DT), jnp.zeros(2)])

    def emission(state, u):  # u[2:]: the scan's labels
        return jax.vmap(sensor.h, (None, 0))(state[:3], jnp.asarray(LANDMARKS)[u[2:].astype(int)]).reshape(-1)

    @jax.jit
    def reference(first_mean, first_cov, emissions, inputs):
        state_mean, state_cov = jnp.concatenate([first_mean, jnp.zeros(2)]), jnp.zeros((5, 5)).at[:3, :3].set(first_cov).at[3:, 3:].set(q)
        model = ParamsNLGSSM(state_mean, state_cov, dynamics, block_diag(np.zeros((3, 3)), q), emission, np.kron(np.eye(L), r))
        return extended_kalman_filter(model, emissions, inputs=inputs, output_fields=["filtered_means", "filtered_covariances", "marginal_loglik"])

    ref = jax.tree.map(np.asarray, reference(*first, z.reshape(STEPS, -1), np.c_[controls, labels].astype(float)))
    np.testing.assert_allclose(out.core.pose_mean, ref.filtered_means[:, :3], rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.core.pose_cov, ref.filtered_covariances[:, :3, :3], rtol=0, atol=1e-10)
    assert np.all(np.diff(ref.marginal_loglik) != 0)  # every step adds its term
    np.testing.assert_allclose(np.cumsum(out.core.log_likelihood), ref.marginal_loglik, rtol=0, atol=1e-10)


def test_linear_gaussian_slam_equals_filterpy_kalman_filter():
    """x' = x + u with noise Q on the pose, z = m - p + v: EKF-SLAM is the Kalman filter on
    the stacked state (pose, map), with H = [-I 0 .. I ..] per observation."""
    rng = np.random.default_rng(1)
    n = 3 + 2 * L
    q, r = np.diag([0.05, 0.03, 0.01]) ** 2, np.array([[0.04, 0.01], [0.01, 0.09]])
    map_cov = np.kron(np.eye(L), np.diag([0.3, 0.2])) + 0.05  # correlated landmarks
    p0 = np.diag([0.1, 0.2, 0.05])
    controls = rng.normal(0, 0.3, (STEPS, 3))
    seen = np.array([rng.permutation(L)[:3] for _ in range(STEPS)])
    valid = rng.random((STEPS, 3)) < 0.7
    valid[2] = False  # a step without an update
    z = LANDMARKS[seen] - np.cumsum(controls, 0)[:, None, :2] + rng.normal(0, 0.2, (STEPS, 3, 2))
    labels = np.where(valid | (rng.random((STEPS, 3)) < 0.5), seen, -1)  # invalid slots, some of them labelled
    obs = Observations(z, valid & (labels >= 0), labels.astype(np.int32))
    params = ekf.EKFParams(q, r)
    filt = ekf.build(ekf.EKFConfig(RandomWalk(), RelativePosition(frame="world"), num_landmarks=L, dt=1.0))
    _, out = filter_from_prior_map(filt, params, Gaussian(np.zeros(3), p0), map_cov)(controls, obs)

    kf = KalmanFilter(dim_x=n, dim_z=2, dim_u=3)
    kf.x, kf.P = np.r_[np.zeros(3), LANDMARKS.reshape(-1)], block_diag(p0, map_cov)
    kf.F, kf.B, kf.Q = np.eye(n), np.eye(n, 3), block_diag(q, np.zeros((2 * L, 2 * L)))
    for t in range(STEPS):
        kf.predict(u=controls[t])
        used = np.flatnonzero(obs.valid[t])
        if used.size:
            h = np.zeros((2 * used.size, n))
            for i, slot in enumerate(used):
                h[2 * i : 2 * i + 2, :2] = -np.eye(2)
                h[2 * i : 2 * i + 2, 3 + 2 * labels[t, slot] : 5 + 2 * labels[t, slot]] = np.eye(2)
            kf.update(z[t, used].reshape(-1), R=np.kron(np.eye(used.size), r), H=h)
        assert float(out.core.log_likelihood[t]) == pytest.approx(kf.log_likelihood if used.size else 0.0, rel=0, abs=1e-10)
        np.testing.assert_allclose(out.core.pose_mean[t], kf.x[:3], rtol=0, atol=1e-10)
        np.testing.assert_allclose(out.core.pose_cov[t], kf.P[:3, :3], rtol=0, atol=1e-10)
        np.testing.assert_allclose(out.landmarks.means[t], kf.x[3:].reshape(L, 2), rtol=0, atol=1e-10)
        np.testing.assert_allclose(out.landmarks.covs[t], [kf.P[3 + 2 * j : 5 + 2 * j, 3 + 2 * j : 5 + 2 * j] for j in range(L)], rtol=0, atol=1e-10)
    assert np.max(np.abs(out.landmarks.means[-1] - LANDMARKS)) > 0.01  # the map moved: SLAM, not localisation
