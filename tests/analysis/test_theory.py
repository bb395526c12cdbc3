import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.analysis import bounds, theory
from jaxslam.filters import ekf, ekf_linearisation
from jaxslam.models import RangeBearing, Unicycle
from jaxslam.sim import get_scenario, simulate
from jaxslam.sim.builders import integrate
from jaxslam.types import Gaussian, Observations, Scenario, Truth
from compiled import run_jit

R = np.diag([0.1**2, math.radians(1.0) ** 2])
P0 = np.diag([1.0, 1.0, 0.03])
POSE_A = np.zeros(3)
M1, M2 = np.array([10.0, 10.0]), np.array([25.0, 5.0])


# ---------------------------------------------------------------- Fisher information


def test_fim_full_rank_when_anchored_and_rank_deficient_by_three_without():
    poses = np.array([[0.0, 0.0, 0.1], [2.0, 1.0, 0.5]])
    lm = np.array([[4.0, 3.0]])
    sightings = np.array([[0, 0], [1, 0]])
    q = np.diag([0.1, 0.1, 0.01])
    relative = theory.fisher_information(poses, lm, sightings, q, R, anchor_cov=1e-2 * np.eye(3))
    absolute = theory.fisher_information(poses, lm, sightings, q, R)
    assert relative.shape == (8, 8)
    assert theory.numerical_rank(relative) == 8
    assert theory.numerical_rank(absolute) == 5
    # the null space is the global translation and rotation
    n = theory.unobservable_directions(poses, lm)
    np.testing.assert_allclose(absolute @ n, 0.0, atol=1e-10 * np.abs(absolute).max())
    assert np.linalg.matrix_rank(n) == 3


def test_fim_of_a_longer_batch_and_repeated_poses():
    rng = np.random.default_rng(0)
    poses = np.cumsum(rng.normal(0, 1, (4, 3)), axis=0)
    lms = rng.uniform(-5, 5, (3, 2))
    sightings = np.array([[i, j] for i in range(4) for j in range(3)])
    q, anchor = np.diag([0.05, 0.05, 0.01]), 1e-3 * np.eye(3)
    assert theory.numerical_rank(theory.fisher_information(poses, lms, sightings, q, R, anchor)) == 18
    assert theory.numerical_rank(theory.fisher_information(poses, lms, sightings, q, R)) == 15
    # the paper's case: one feature from two poses, anchored
    fim = theory.fisher_information(poses[:2], lms[:1], np.array([[0, 0], [1, 0]]), q, R, anchor)
    assert theory.numerical_rank(fim) == 8
    with pytest.raises(ValueError, match="sightings"):
        theory.fisher_information(poses, lms, np.array([[4, 0]]), q, R)
    with pytest.raises(ValueError, match="odometry_cov"):
        theory.fisher_information(poses, lms, sightings, -q, R)


def test_observability_matrix_stacks_propagated_jacobians():
    rng = np.random.default_rng(1)
    phi = rng.normal(size=(3, 4, 4))
    h = rng.normal(size=(3, 2, 4))
    o = theory.observability_matrix(phi, h)
    np.testing.assert_allclose(o[4:6], h[2] @ phi[2] @ phi[1] @ phi[0])
    np.testing.assert_allclose(o[:2], h[0] @ phi[0])


def test_observability_nullity_counts_from_the_full_map():
    """A static 2-state system observed in its first coordinate only: nullity 1, and 0
    once the second coordinate is observed too; steps before the full map are left out."""
    phi = np.eye(2)[None].repeat(4, 0)
    h = np.zeros((4, 2, 2))
    h[:, 0, 0] = 1.0
    h[0, 1, 1] = 1.0  # observed before the map is complete: not counted
    active = np.array([[False], [True], [True], [True]])
    assert theory.observability_nullity(phi, h, active) == 1
    h[3, 1, 1] = 1.0
    assert theory.observability_nullity(phi, h, active) == 0
    with pytest.raises(ValueError, match="never has every landmark"):
        theory.observability_nullity(phi, h, np.array([[False], [False], [False], [True]]))
    with pytest.raises(ValueError, match="active must be"):
        theory.observability_nullity(phi, h, active[:3])


# ---------------------------------------------------------------- closed forms


def test_closed_form_limits():
    a = bounds.feature_jacobian(POSE_A, M1)
    e = np.array([0.0, 1.0])
    t = bounds.feature_transfer(POSE_A, M1)
    np.testing.assert_allclose(t[:, 2], np.linalg.solve(a, e))  # A^-1 e = J (m - p)
    # the book's proof of Corollary 1.1: P_xy + A^-1 e p_phi e^T A^-T + cross terms
    limit = bounds.stationary_covariance(P0, POSE_A, M1)[3:, 3:]
    ae = np.linalg.solve(a, e)
    np.testing.assert_allclose(limit, P0[:2, :2] + P0[2, 2] * np.outer(ae, ae))
    # vanishing heading variance: the limit is the robot position covariance, for every feature
    p0 = np.array([[1.0, 0.2, 0.0], [0.2, 2.0, 0.0], [0.0, 0.0, 0.0]])
    joint = bounds.stationary_covariance(p0, POSE_A, np.stack([M1, M2]))
    for blk in (joint[3:5, 3:5], joint[5:7, 5:7], joint[3:5, 5:7]):
        np.testing.assert_allclose(blk, p0[:2, :2], atol=1e-12)
    # two features differ when the heading is uncertain
    joint = bounds.stationary_covariance(P0, POSE_A, np.stack([M1, M2]))
    assert np.abs(joint[3:5, 3:5] - joint[5:7, 5:7]).max() > 1.0
    # finite n approaches the limit like 1/n
    gap = [np.abs(bounds.stationary_covariance(P0, POSE_A, M1, R, n)[3:, 3:] - limit).max() for n in (10, 100)]
    np.testing.assert_allclose(gap[0] / gap[1], 10.0)
    # moving: the bound's feature block is the limit at A, and l -> infinity reaches the bound
    pose_b = np.array([5.0, 2.0, 0.4])
    bound = bounds.moving_lower_bound(P0, POSE_A, pose_b, M1)
    np.testing.assert_allclose(bound[3:, 3:], limit)
    g = np.asarray(Unicycle().jacobians(jnp.zeros(3), jnp.array([5.0, 0.4]), 1.0)[1])
    far = bounds.moving_covariance(P0, POSE_A, pose_b, M1, g, np.diag([0.1, 0.01]), R, 10**9)
    np.testing.assert_allclose(far, bound, atol=1e-6)
    with pytest.raises(ValueError, match="feature lies at the robot"):
        bounds.feature_jacobian(POSE_A, POSE_A[:2])
    with pytest.raises(ValueError, match="p0"):
        bounds.stationary_covariance(-P0, POSE_A, M1)


def test_heading_information_zero_for_true_jacobians_positive_otherwise():
    a = bounds.feature_jacobian(POSE_A, M1)
    assert abs(bounds.heading_information(np.stack([a] * 50), R)) < 1e-9
    jittered = [bounds.feature_jacobian(POSE_A, M1 + d) for d in np.random.default_rng(0).normal(0, 0.3, (50, 2))]
    w = bounds.heading_information(np.stack(jittered), R)
    assert w > 0
    post = bounds.stationary_posterior(P0, np.stack(jittered), R)
    np.testing.assert_allclose(post[2, 2], 1.0 / (1.0 / P0[2, 2] + w), rtol=1e-9)
    same = bounds.stationary_posterior(P0, np.stack([a] * 50), R)
    np.testing.assert_allclose(same, bounds.stationary_covariance(P0, POSE_A, M1, R, 50), rtol=1e-8, atol=1e-9)


def test_step_monotonicity_of_hand_made_covariances():
    """Vehicle of 1 entry, 2 landmark slots, the second inactive: the inactive rows are
    left out of the change and of the log dets."""
    cov = np.diag([1.0, 2.0, 3.0, 0.0, 0.0])
    predicted = cov + np.diag([0.5, 0.0, 0.0, 0.0, 0.0])
    updated = np.diag([0.8, 1.0, 3.0, 7.0, 7.0])
    diff, change, before, after = bounds.step_monotonicity(jnp.asarray(cov), jnp.asarray(predicted), jnp.asarray(updated), jnp.array([True, False]), 1)
    np.testing.assert_allclose(diff, np.diag([0.7, 1.0, 0.0, 0.0, 0.0]))
    assert float(change) == 0.0
    np.testing.assert_allclose([before, after], [np.log(6.0), np.log(3.0)])
    mono = bounds.Monotonicity.from_steps(np.asarray(diff)[None], np.asarray(change)[None], np.asarray(before)[None], np.asarray(after)[None])
    np.testing.assert_allclose(mono.update_min_eig, [0.0], atol=1e-15)
    _, _, before, _ = bounds.step_monotonicity(jnp.asarray(cov), jnp.asarray(predicted), jnp.asarray(updated), jnp.array([False, False]), 1)
    assert np.isnan(before)


def test_overconfidence_measures():
    b = np.diag([4.0, 1.0])
    f = bounds.overconfidence(np.diag([1.0, 1.0]), b)
    assert f["max_ratio"] == pytest.approx(4.0) and f["std_factor"] == pytest.approx(2.0) and f["det_ratio"] == pytest.approx(2.0)
    assert bounds.overconfidence(2 * b, b)["max_ratio"] == pytest.approx(0.5)


# ---------------------------------------------------------------- the filter against the closed forms


def _scenario(controls, landmarks, p0, sigma_v=0.0, sigma_w=0.0):
    motion = Unicycle()
    landmarks = np.atleast_2d(landmarks)
    return Scenario("theorem", motion, RangeBearing(), landmarks, controls, integrate(motion, POSE_A, controls, 1.0), POSE_A, p0, 1.0, sigma_v, sigma_w, 0.1, math.radians(1.0), len(landmarks), truncate_nearest=False)


def _filter(s, jacobians, seed=0, truth=True):
    data = simulate(s, 1, jax.random.PRNGKey(seed))
    config = ekf.EKFConfig(s.motion, s.sensor, len(s.landmarks), 1.0, jacobians=jacobians)
    params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))
    obs = Observations(*(jnp.asarray(a[0]) for a in (data.z, data.valid, data.label)))
    given = Truth(jnp.asarray(s.truth_pose), jnp.asarray(s.landmarks)) if truth else None
    return run_jit(ekf.build(config), params, Gaussian(jnp.asarray(POSE_A), jnp.asarray(s.initial_cov)), jnp.asarray(data.controls[0]), obs, truth=given)


@pytest.mark.parametrize("p_phi", [0.03, 0.001])
def test_stationary_limit_equals_ideal_filter(p_phi):
    p0 = np.diag([1.0, 1.0, p_phi])
    n = 3000
    final, out = _filter(_scenario(np.zeros((n, 2)), M1, p0), "ideal")
    np.testing.assert_allclose(final.cov, bounds.stationary_covariance(p0, POSE_A, M1, R, n), rtol=1e-8, atol=1e-12)
    limit = bounds.stationary_covariance(p0, POSE_A, M1)[3:, 3:]
    assert np.linalg.norm(out.landmarks.covs[-1, 0] - limit) < 0.01 * np.linalg.norm(limit)
    np.testing.assert_allclose(out.core.pose_cov[-1], p0, atol=1e-12)


def test_two_feature_limits_equal_ideal_filter():
    for p0 in (P0, np.diag([1.0, 1.0, 0.0])):
        final, _ = _filter(_scenario(np.zeros((200, 2)), np.stack([M1, M2]), p0), "ideal")
        np.testing.assert_allclose(final.cov, bounds.stationary_covariance(p0, POSE_A, np.stack([M1, M2]), R, 200), rtol=1e-8, atol=1e-10)


def test_moving_after_the_limit_matches_theorem_1_7():
    """n updates at A, one noisy motion step to B, l updates at B; control noise only on the move."""
    n, l = 20000, 300
    control = np.array([10.0, 0.3])
    s = _scenario(np.concatenate([np.zeros((n, 2)), control[None], np.zeros((l, 2))]), M1, P0)
    data = simulate(s, 1, jax.random.PRNGKey(0))
    q = np.diag([1.0, math.radians(5.0) ** 2])
    moving = np.zeros(n + 1 + l)
    moving[n] = 1.0
    config = ekf.EKFConfig(s.motion, s.sensor, 1, 1.0, jacobians="ideal")
    params = ekf.EKFParams(jnp.asarray(q), jnp.asarray(s.meas_cov))
    obs = Observations(*(jnp.asarray(a[:1]) for a in (data.z, data.valid, data.label)))
    out = ekf_linearisation.covariance_runs(params, Gaussian(jnp.zeros(3), jnp.asarray(P0)), jnp.asarray(s.controls)[None], obs, config, control_scale=moving, truth_pose=s.truth_pose, landmarks=s.landmarks)
    g = np.asarray(Unicycle().jacobians(jnp.zeros(3), jnp.asarray(control), 1.0)[1])
    for k in (1, 10, l + 1):  # output n + k - 1 follows the k-th update at B
        want = bounds.moving_covariance(P0, POSE_A, s.truth_pose[n], M1, g, q, R, k)
        np.testing.assert_allclose(out.pose_cov[0, n + k - 1], want[:3, :3], rtol=2e-3, atol=1e-5)
        np.testing.assert_allclose(out.landmark_covs[0, n + k - 1, 0], want[3:, 3:], rtol=2e-3)
    limit = bounds.stationary_covariance(P0, POSE_A, M1)[3:, 3:]
    assert np.linalg.eigvalsh(out.landmark_covs[0, n:, 0] - limit).min() > -1e-9


def test_estimated_jacobians_are_overconfident_and_match_the_information_sum():
    n = 400
    final, out = _filter(_scenario(np.zeros((n, 2)), M1, P0), "ekf", seed=3, truth=False)
    poses, lms = np.asarray(out.core.pose_mean), np.asarray(out.landmarks.means[:, 0])
    points = [0] + list(range(n - 1))
    jac = np.stack([bounds.feature_jacobian(poses[t], lms[t]) for t in points])
    np.testing.assert_allclose(final.cov, bounds.stationary_posterior(P0, jac, R), rtol=1e-6, atol=1e-9)
    w = bounds.heading_information(jac, R)
    assert w > 0 and float(final.cov[2, 2]) < P0[2, 2]
    limit = bounds.stationary_covariance(P0, POSE_A, M1)[3:, 3:]
    assert bounds.overconfidence(np.asarray(out.landmarks.covs[-1, 0]), limit)["max_ratio"] > 1.0


@pytest.mark.parametrize("jacobians", ["ekf", "ideal"])
def test_covariance_monotone_along_a_theorem_run(jacobians):
    controls = np.concatenate([np.zeros((50, 2)), np.tile([0.5, 0.02], (100, 1))])
    s = _scenario(controls, np.stack([M1, M2]), P0, 0.05, math.radians(1.0))
    data = simulate(s, 1, jax.random.PRNGKey(0))
    config = ekf.EKFConfig(s.motion, s.sensor, 2, 1.0, jacobians=jacobians)
    params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))
    obs = Observations(*(jnp.asarray(a[0]) for a in (data.z, data.valid, data.label)))
    kw = {"truth_pose": s.truth_pose, "landmarks": s.landmarks} if jacobians == "ideal" else {}
    mono = ekf_linearisation.covariance_monotonicity(params, Gaussian(jnp.asarray(POSE_A), jnp.asarray(P0)), jnp.asarray(data.controls[0]), obs, config, **kw)
    assert mono.update_min_eig.min() > -1e-9
    assert mono.predict_map_change.max() == 0.0
    assert np.nanmax(mono.map_logdet_after - mono.map_logdet_before) < 1e-9


def test_map_determinant_non_increasing_over_a_bench_run():
    s = get_scenario("bench")
    data = simulate(s, 1, jax.random.PRNGKey(2))
    config = ekf.EKFConfig(s.motion, s.sensor, len(s.landmarks), s.dt, landmark_outputs=False)
    params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))
    obs = Observations(*(jnp.asarray(a[0]) for a in (data.z, data.valid, data.label)))
    mono = ekf_linearisation.covariance_monotonicity(params, Gaussian(jnp.zeros(3), jnp.asarray(s.initial_cov)), jnp.asarray(data.controls[0]), obs, config)
    grow = mono.map_logdet_after - mono.map_logdet_before
    assert np.sum(np.isfinite(grow)) > 900  # a map exists from early on
    assert np.nanmax(grow) < 1e-9
    assert mono.update_min_eig.min() > -1e-9 and mono.predict_map_change.max() == 0.0


# ---------------------------------------------------------------- observability of the EKF's linearised system


def _circle_run(seed=0, steps=30):
    """Unicycle on a circle with four landmarks all seen from the first step."""
    motion, sensor = Unicycle(), RangeBearing()
    controls = np.tile([1.0, 0.1], (steps, 1))
    lms = np.array([[3.0, 2.0], [-2.0, 4.0], [5.0, -1.0], [1.0, 7.0]])
    s = Scenario("circle", motion, sensor, lms, controls, integrate(motion, np.zeros(3), controls, 1.0), np.zeros(3), np.zeros((3, 3)), 1.0, 0.05, math.radians(3.0), 0.05, math.radians(2.0), 4, truncate_nearest=False)
    data = simulate(s, 1, jax.random.PRNGKey(seed))
    obs = Observations(*(jnp.asarray(a[0]) for a in (data.z, data.valid, data.label)))
    params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))
    return s, params, jnp.asarray(data.controls[0]), obs


@pytest.mark.parametrize("jacobians, nullity", [("ideal", 3), ("fej", 3), ("ekf", 2)])
def test_ekf_observability_unobservable_dimension(jacobians, nullity):
    s, params, controls, obs = _circle_run()
    config = ekf.EKFConfig(s.motion, s.sensor, 4, 1.0, jacobians=jacobians, landmark_outputs=False)
    kw = {"truth_pose": s.truth_pose, "landmarks": s.landmarks} if jacobians == "ideal" else {}
    prior = Gaussian(jnp.zeros(3), jnp.zeros((3, 3)))
    assert ekf_linearisation.unobservable_dimension(params, prior, controls, obs, config, **kw) == nullity
