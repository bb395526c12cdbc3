import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.filters import ekf, ekf_linearisation
from jaxslam.models import RangeBearing, Unicycle
from jaxslam.sim import simulate
from jaxslam.sim.builders import integrate
from jaxslam.types import Gaussian, Scenario
from compiled import run_jit

P0 = np.diag([1.0, 1.0, 0.03])
LANDMARKS = np.array([[10.0, 10.0], [25.0, 5.0]])


def _case(jacobians, runs=3, stay=12, move=10, control_std=(0.3, 0.01)):
    """Stationary then moving runs with odometry noise on the moving steps only."""
    motion = Unicycle()
    controls = np.concatenate([np.zeros((stay, 2)), np.tile([0.5, 0.02], (move, 1))])
    s = Scenario("t", motion, RangeBearing(), LANDMARKS, controls, integrate(motion, np.zeros(3), controls, 1.0), np.zeros(3), P0, 1.0, 0.0, 0.0, 0.1, math.radians(1.0), 2, truncate_nearest=False)
    data = simulate(s, runs, jax.random.PRNGKey(0))
    moving = np.any(controls != 0, axis=1).astype(float)
    std = jnp.asarray(control_std)
    noisy = jnp.asarray(data.controls) + jax.random.normal(jax.random.PRNGKey(1), data.controls.shape) * std * moving[:, None]
    config = ekf.EKFConfig(s.motion, s.sensor, 2, 1.0, jacobians=jacobians)
    params = ekf.EKFParams(jnp.diag(std**2), jnp.asarray(s.meas_cov))
    truth = {"truth_pose": s.truth_pose, "landmarks": s.landmarks} if jacobians == "ideal" else {}
    return params, Gaussian(jnp.zeros(3), jnp.asarray(P0)), noisy, data.observations, config, moving, truth


def _scheduled_steps(params, prior, controls, observations, config, moving, truth):
    """The reference: ekf.step in a scan, the control covariance scaled per step, vmapped over runs."""
    poses = None if not truth else jnp.asarray(truth["truth_pose"])
    landmarks = None if not truth else jnp.asarray(truth["landmarks"])

    def one(u, obs):
        def body(state, x):
            u_t, obs_t, scale, pose = x
            return ekf.step(params._replace(control_cov=scale * params.control_cov), state, u_t, obs_t, config=config, truth_pose=pose, landmarks=landmarks)

        return jax.lax.scan(body, ekf.init(params, prior, config), (u, obs, jnp.asarray(moving), poses))

    return jax.jit(jax.vmap(one))(controls, observations)


@pytest.mark.parametrize("jacobians", ["ekf", "ideal"])
def test_covariance_runs_equal_scheduled_filter_steps(jacobians):
    args = _case(jacobians)
    params, prior, controls, observations, config, moving, truth = args
    out = ekf_linearisation.covariance_runs(params, prior, controls, observations, config, control_scale=moving, **truth)
    final, want = _scheduled_steps(*args)
    assert out.cov.shape == (3, 22, 7, 7) and out.vehicle_dim == 3
    np.testing.assert_allclose(out.pose_mean, want.core.pose_mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.pose_cov, want.core.pose_cov, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out.landmark_means, want.landmarks.means, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.landmark_covs, want.landmarks.covs, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(out.active, want.landmarks.active)
    np.testing.assert_allclose(out.cov[:, -1], final.cov, rtol=1e-12, atol=1e-14)
    if jacobians == "ideal":  # the stationary steps leave the pose covariance as it is (Theorem 1.5)
        np.testing.assert_allclose(out.pose_cov[:, :12], np.broadcast_to(P0, (3, 12, 3, 3)), atol=1e-12)


def test_covariance_runs_without_schedule_equal_the_generic_run():
    params, prior, controls, observations, config, _, _ = _case("ekf", runs=2)
    out = ekf_linearisation.covariance_runs(params, prior, controls, observations, config)
    for r in range(2):
        obs = jax.tree.map(lambda a: a[r], observations)
        final, want = run_jit(ekf.build(config), params, prior, controls[r], obs)
        np.testing.assert_allclose(out.pose_cov[r], want.core.pose_cov, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(out.landmark_covs[r], want.landmarks.covs, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(out.mean[r, -1], final.mean, rtol=1e-12, atol=1e-12)


def test_covariance_scan_jit_equals_eager():
    params, prior, controls, observations, config, moving, _ = _case("ekf", runs=1, stay=2, move=3)
    state = ekf.init(params, prior, config)
    args = (params, state, controls, observations, jnp.asarray(moving), None, None)
    compiled = ekf_linearisation.covariance_scan(*args, config=config)
    with jax.disable_jit():
        eager = ekf_linearisation.covariance_scan(*args, config=config)
    for a, b in zip(compiled, eager):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


def test_covariance_runs_rejects_bad_inputs():
    params, prior, controls, observations, config, moving, _ = _case("ekf", runs=1, stay=2, move=2)
    with pytest.raises(ValueError, match="controls must have shape"):
        ekf_linearisation.covariance_runs(params, prior, controls[0], observations, config)
    for scale in (moving[:-1], -moving, np.full_like(moving, np.nan)):
        with pytest.raises(ValueError, match="control_scale"):
            ekf_linearisation.covariance_runs(params, prior, controls, observations, config, control_scale=scale)
    ideal = ekf.EKFConfig(config.motion, config.sensor, 2, 1.0, jacobians="ideal")
    with pytest.raises(ValueError, match="needs the true poses"):
        ekf_linearisation.covariance_runs(params, prior, controls, observations, ideal)
