"""The closed-form bounds of the bounds paper against the numerically solved Riccati recursion, against
each other (Eqs. 34-39), and against the dual-map filter's covariance (Lemma 3.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxslam.analysis import dualmap_bounds as bounds
from jaxslam.baselines import numpy_dualmap
from jaxslam.baselines.numpy_ekf import motion_step
from jaxslam.sim import get_scenario

Q, R = bounds.process_noise_bound(4, 0.01, 5e-3, 0.1, 10.0), 0.0225


def test_the_closed_form_steady_state_is_the_limit_of_the_full_recursion():
    """Eq. 19 solved numerically with random turns (N = 3, 12 x 12): its relative and absolute blocks are
    those of the per-coordinate recursion at every step (Lemma 3.2), the cross blocks rotated, and both
    converge to Eq. 22 (propagated) and Eqs. 25-26 (updated) to 1e-12 relative."""
    n, steps = 3, 600
    turns = np.random.default_rng(0).uniform(-0.1, 0.1, steps)
    predicted, updated = bounds.dual_map_riccati(turns, n, Q, R)
    per_coordinate = bounds.riccati_bounds(Q, R, steps)
    eye = np.eye(2 * n)
    for full, small in ((predicted, per_coordinate.predicted), (updated, per_coordinate.updated)):
        np.testing.assert_allclose(full[:, : 2 * n, : 2 * n], small[:, 0, 0, None, None] * eye, rtol=0, atol=1e-15)
        np.testing.assert_allclose(full[:, 2 * n :, 2 * n :], small[:, 1, 1, None, None] * eye, rtol=0, atol=1e-15)
        cross = full[:, : 2 * n, 2 * n :]
        np.testing.assert_allclose(np.einsum("tij,tij->t", cross, cross), 2 * n * small[:, 0, 1] ** 2, rtol=1e-10, atol=1e-30)
    limit = bounds.riccati_limit(Q, R)
    np.testing.assert_allclose(predicted[-1], np.diag([limit.relative_predicted] * 2 * n + [limit.absolute] * 2 * n), rtol=0, atol=1e-12 * limit.absolute)
    np.testing.assert_allclose(updated[-1], limit.relative_updated * np.eye(4 * n), rtol=0, atol=1e-12 * limit.absolute)
    assert limit.relative_updated == limit.absolute == pytest.approx(-Q / 2 + math.sqrt(Q * Q / 4 + Q * R), rel=1e-14)
    np.testing.assert_allclose(per_coordinate.fit_weight[-1], 2 * limit.absolute, rtol=1e-12)


def test_the_pose_bounds_follow_from_the_map_bounds():
    """Eq. 34 at the steady state (W = H_X P H_X^T from the full recursion) is Eq. 35; its heading entry is
    Eq. 37 (and Eq. 36), below Eq. 38; its position block is below Eq. 39, for landmarks seen from the robot."""
    n = 4
    r_map = bounds.map_variance_bound(Q, R)
    _, updated = bounds.dual_map_riccati(np.full(400, 0.03), n, Q, R)
    rng = np.random.default_rng(1)
    for _ in range(5):
        world = rng.uniform(-5, 5, (n, 2))
        robot, heading = rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi)
        c = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
        h_state = np.hstack([np.kron(np.eye(n), c), -np.eye(2 * n)])  # Eq. 31 at the robot's heading
        eq34 = bounds.fit_pose_covariance(world - robot, h_state @ updated[-1] @ h_state.T)
        eq35 = bounds.pose_covariance_bound(world - robot, 2 * r_map)
        np.testing.assert_allclose(eq34, eq35, rtol=1e-9)
        offsets = world - robot
        eq36 = 2 * r_map / (np.sum(offsets**2) - np.sum(offsets.sum(0) ** 2) / n)
        eq37 = bounds.orientation_variance_bound(world, r_map)
        assert eq35[2, 2] == pytest.approx(eq36, rel=1e-12) and eq36 == pytest.approx(eq37, rel=1e-12)
        separation = min(np.linalg.norm(a - b) for i, a in enumerate(world) for b in world[i + 1 :])
        assert eq37 <= bounds.orientation_variance_bound_min_separation(n, separation, r_map)
        rho = np.linalg.norm(offsets, axis=1).max()
        eq39 = bounds.position_variance_bound(n, r_map, eq37, rho)
        assert np.linalg.eigvalsh(eq35[:2, :2]).max() <= eq39


def test_the_dual_map_covariance_stays_below_the_bound():
    """Lemma 3.1 on the Fig. 1 set-up: k steps after the maps start, the dual map's relative block is below
    the bound's a_k, its pose covariance below w_k (H_th^T H_th)^-1 (Eq. 34), and its absolute block below
    b_k plus what the bound leaves out: it takes the first scan's pose as exact (the paper's global frame),
    while here the world frame is the prior's and one odometry step (P_1 = G Q G^T) comes before the first
    scan, which adds Tx P_1 Tx^T to the absolute copies (at k = 1 the block is 0.02 % above b_k)."""
    s = get_scenario("dualmap_square", steps=60)
    inputs = bounds.scenario_inputs(s)
    q = bounds.process_noise_bound(4, s.sigma_v, s.sigma_w, s.dt, inputs["max_range"])
    bound = bounds.riccati_bounds(q, inputs["meas_var"], 60)
    rng = np.random.default_rng(5)
    controls = s.controls + rng.normal(size=s.controls.shape) * [s.sigma_v, s.sigma_w]
    c, sn = np.cos(s.truth_pose[:, 2]), np.sin(s.truth_pose[:, 2])
    d = s.landmarks[None] - s.truth_pose[:, None, :2]
    z = np.stack([c[:, None] * d[..., 0] + sn[:, None] * d[..., 1], -sn[:, None] * d[..., 0] + c[:, None] * d[..., 1]], -1) + rng.normal(size=d.shape) * 0.15
    label = np.broadcast_to(np.arange(4), (60, 4))
    first_pose, _, g = motion_step(s.motion, s.initial_pose, controls[0], s.dt)
    tx = np.concatenate([np.column_stack([np.eye(2), [-p[1], p[0]]]) for p in s.landmarks - first_pose[:2]])
    first_scan = np.linalg.eigvalsh(tx @ g @ s.control_cov @ g.T @ tx.T).max()
    for k in (1, 10, 59):
        out = numpy_dualmap.dualmap_slam(
            controls[: k + 1], z[: k + 1], np.ones((k + 1, 4), bool), label[: k + 1], s.initial_pose, np.zeros((3, 3)), s.control_cov, s.meas_cov,
            motion=s.motion, sensor=s.sensor, num_landmarks=4, dt=s.dt,
        )  # fmt: skip
        a, b = bound.updated[k - 1, 0, 0], bound.updated[k - 1, 1, 1]
        assert np.linalg.eigvalsh(out.cov[:8, :8]).max() <= a and np.linalg.eigvalsh(out.cov[8:, 8:]).max() <= b + first_scan
        relative = out.mean[:8].reshape(4, 2) @ np.array([[c[k], -sn[k]], [sn[k], c[k]]]).T
        pose_bound = bounds.pose_covariance_bound(relative, bound.fit_weight[k - 1])
        assert np.linalg.eigvalsh(pose_bound - out.pose_cov[-1]).min() >= 0


def test_design_bounds_and_their_inputs():
    """The design numbers of the Pioneer scenario (every input named), and one-line errors for bad inputs."""
    inputs = bounds.scenario_inputs(get_scenario("dualmap_pioneer", steps=50))
    assert inputs["landmarks"] == 4 and inputs["meas_var"] == pytest.approx(0.0225) and inputs["min_separation"] == pytest.approx(4.0)
    assert (inputs["sigma_v"], inputs["sigma_w"], inputs["dt"]) == (0.01, 5e-3, 0.1) and 0.5 < inputs["max_range"] < math.hypot(10, 4)
    result = bounds.design_bounds(**inputs)
    r_map = bounds.map_variance_bound(result["q_m2"], 0.0225)
    assert result["map_std_bound_m"] == pytest.approx(math.sqrt(2 * r_map)) and result["orientation_form"] == "landmark_distances"
    assert result["orientation_var_bound_rad2"] == pytest.approx(16 * r_map / (2 * (2 * 16 + 2 * 100 + 2 * 116)))  # sum_ij over ordered pairs
    assert result["position_std_bound_m"] == pytest.approx(math.sqrt(2 * (2 * r_map / 4 + inputs["max_range"] ** 2 * result["orientation_var_bound_rad2"])))
    loose = bounds.design_bounds(**{**inputs, "landmark_positions": None})
    assert loose["orientation_form"] == "min_separation" and loose["orientation_std_bound_rad"] > result["orientation_std_bound_rad"]
    for change, message in (
        ({"sigma_v": -1.0}, r"sigma_v must be a positive number \[m/s\], got -1.0"),
        ({"landmarks": 1}, "landmarks must be an integer of at least 2, got 1"),
        ({"landmark_positions": None, "min_separation": None}, "the orientation bound needs the landmark geometry"),
        ({"landmark_positions": None, "min_separation": 30.0}, "exceeds twice max_range"),
    ):
        with pytest.raises(ValueError, match=message):
            bounds.design_bounds(**{**inputs, **change})
    with pytest.raises(ValueError, match="85.8 % of the landmark-step pairs are out of view"):
        bounds.scenario_inputs(get_scenario("bench"))  # a 10 m sensor: the share its in_view gives
