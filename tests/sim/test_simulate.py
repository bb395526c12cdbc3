import jax
import numpy as np
import pytest

from jaxslam.sim import cluttered_bench, get_scenario, simulate, slots_needed
from jaxslam.sim.scenarios import _read_csv, bench, dslam_grid, huang_circle, webmap


def test_bench_layout_matches_its_definition():
    s = bench(steps=50)
    r = np.linalg.norm(s.landmarks - [0.0, 20.0], axis=1)
    np.testing.assert_allclose(np.sort(r), [15.0] * 10 + [25.0] * 10)
    np.testing.assert_allclose(s.truth_pose[-1, 2], 50 * 0.1 * 0.1)
    # a circle of radius 20 about (0, 20)
    np.testing.assert_allclose(np.linalg.norm(s.truth_pose[:, :2] - [0.0, 20.0], axis=1), 20.0, atol=1e-9)
    assert s.max_obs == 8 and s.sensor.max_range == 10.0
    assert s.sigma_b == pytest.approx(np.deg2rad(1.0))


def test_huang_circle_and_webmap_set_ups():
    h = huang_circle(steps=100)
    d = np.abs(np.linalg.norm(h.landmarks - [0.0, 10.0], axis=1) - 10.0)
    assert len(h.landmarks) == 20 and d.min() >= 0.5 and d.max() <= 5.0
    assert h.sigma_v == pytest.approx(0.05 * 0.25 / np.sqrt(2)) and h.sigma_w == pytest.approx(2 * np.sqrt(2) * 0.05 * 0.25)
    w = webmap()
    assert len(w.landmarks) == 35 and w.obs_every == 8 and w.dt == 0.025
    steer = w.controls[:, 1]
    assert np.abs(steer).max() <= np.deg2rad(30) + 1e-12
    assert np.abs(np.diff(steer)).max() <= np.deg2rad(20) * 0.025 + 1e-12
    last_waypoint = _read_csv("webmap_waypoints.csv")[-1]
    assert np.linalg.norm(w.truth_pose[-1, :2] - last_waypoint) < 1.0
    assert w.max_obs == slots_needed(w)


def test_dslam_grid_set_up():
    """The D-SLAM paper's grid: 196 features 3 m apart, 0.2 rad/s turns, a 6 m, 180 deg sensor; one
    lap that closes near its start and always sees at least two features (recastable scans)."""
    s = dslam_grid()
    assert s.landmarks.shape == (196, 2) and s.landmarks.max() == 39.0
    assert set(np.round(np.diff(np.unique(s.landmarks[:, 0])), 12)) == {3.0}
    assert s.sensor.max_range == 6.0 and s.sensor.fov_half_angle == pytest.approx(np.pi / 2)
    assert set(np.round(s.controls[:, 1], 12)) == {0.0, 0.2} and np.all(s.controls[:, 0] == 2.0)
    assert s.steps == 260 and np.linalg.norm(s.truth_pose[-1, :2] - s.initial_pose[:2]) < 1e-6
    assert s.truth_pose[-1, 2] == pytest.approx(s.initial_pose[2] + 2 * np.pi)
    inside = (s.truth_pose[:, :2] > 4.5 - 1e-9) & (s.truth_pose[:, :2] < 34.5)
    assert inside.all()  # the lap keeps 4.5 m inside the outer rows
    seen = np.linalg.norm(s.truth_pose[:, None, :2] - s.landmarks[None], axis=-1) <= 6.0
    ahead = np.abs(np.angle(np.exp(1j * (np.arctan2(*(s.landmarks[None] - s.truth_pose[:, None, :2]).transpose(2, 0, 1)[::-1]) - s.truth_pose[:, 2:])))) <= np.pi / 2
    count = (seen & ahead).sum(1)
    assert count.min() >= 2 and s.max_obs == count.max() == slots_needed(s)
    assert (seen & ahead).any(0).sum() == 136
    assert dslam_grid(loops=2).steps == 520 and dslam_grid(rows=11).landmarks.shape == (121, 2)
    with pytest.raises(ValueError, match="rows must be an integer of at least 11"):
        dslam_grid(rows=10)


def test_cluttered_bench_is_bench_with_missed_detections_and_clutter():
    s = cluttered_bench(30, 12)
    plain = get_scenario("bench", steps=30, num_landmarks=12)
    assert s is cluttered_bench(30, 12)  # one object, one compiled simulator
    assert (s.name, s.detection_prob, s.clutter_rate, s.max_obs, s.truncate_nearest) == ("bench", 0.95, 2.0, 8, True)
    np.testing.assert_array_equal(s.landmarks, plain.landmarks)
    np.testing.assert_array_equal(s.truth_pose, plain.truth_pose)


def test_simulation_is_deterministic_chunk_independent_and_respects_the_sensor():
    s = get_scenario("bench", steps=100)
    key = jax.random.PRNGKey(3)
    a = simulate(s, 6, key)
    b = simulate(s, 6, key)
    c = simulate(s, 3, key, first_run=3)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.z[3:], c.z)
    np.testing.assert_array_equal(a.controls[3:], c.controls)
    assert a.z.shape == (6, 100, 8, 2) and a.controls.shape == (6, 100, 2)
    # a shorter scenario's runs are the first steps of the longer one's (the simulator pads steps)
    short = simulate(s.truncated(30), 6, key)
    for got, want in zip(short[:4], a[:4]):
        np.testing.assert_array_equal(got, want[:, :30])
    # observed landmarks are within range, labels point to them
    t_idx, k_idx = np.nonzero(a.valid[0])
    lm = s.landmarks[a.label[0][t_idx, k_idx]]
    dist = np.linalg.norm(lm - s.truth_pose[t_idx, :2], axis=1)
    assert dist.max() <= 10.0
    np.testing.assert_allclose(a.z[0][t_idx, k_idx, 0], dist, atol=0.6)  # 6 sigma_r
    # control noise has the scenario's standard deviations
    noise = a.controls - s.controls
    np.testing.assert_allclose(noise.std(axis=(0, 1)), [s.sigma_v, s.sigma_w], rtol=0.05)


def test_observation_rate_detection_and_clutter():
    w = webmap(steps=400)
    d = simulate(w, 2, jax.random.PRNGKey(0))
    obs_steps = np.nonzero(d.valid[0].any(-1))[0]
    assert np.all((obs_steps + 1) % 8 == 0)
    import dataclasses

    noisy = dataclasses.replace(get_scenario("bench", steps=300), detection_prob=0.5, clutter_rate=2.0, truncate_nearest=False)
    k = slots_needed(noisy)
    e = simulate(noisy, 20, jax.random.PRNGKey(1), max_obs=k)
    clutter = (e.valid & (e.label < 0)).sum(-1)
    assert abs(clutter.mean() - 2.0) < 0.1
    full = simulate(dataclasses.replace(noisy, detection_prob=1.0, clutter_rate=0.0), 20, jax.random.PRNGKey(1), max_obs=k)
    ratio = (e.valid & (e.label >= 0)).sum() / full.valid.sum()
    assert abs(ratio - 0.5) < 0.03


def test_bad_scenario_requests_are_clear_errors():
    with pytest.raises(ValueError, match="unknown scenario 'nope'; known scenarios: bench, clutter_carpark, dslam_grid, dualmap_pioneer, dualmap_square, huang_circle, phdslam3, webmap, webmap_clutter"):
        get_scenario("nope")
    with pytest.raises(ValueError, match="smaller than needed"):
        simulate(webmap(steps=200), 1, jax.random.PRNGKey(0), max_obs=2)
    with pytest.raises(ValueError, match="runs must be positive"):
        simulate(bench(steps=10), 0, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="cannot run"):
        webmap(steps=10**7)


def test_dualmap_set_ups_and_their_relative_positions():
    """The bounds paper's set-ups: four landmarks at least 1 m apart in the 4 m square, or at the corners of
    10 m x 4 m with P_D = 0.94; the robot 0.5 m clear of the walls at 0.1-0.3 m/s and at most 0.5 rad/s;
    R = 0.0225 I. Simulated robot-frame relative positions are the points plus noise, their second entry
    not wrapped like a bearing."""
    square, pioneer = get_scenario("dualmap_square"), get_scenario("dualmap_pioneer")
    gaps = np.linalg.norm(square.landmarks[:, None] - square.landmarks[None], axis=-1)[np.triu_indices(4, 1)]
    assert square.landmarks.shape == (4, 2) and gaps.min() >= 1.0 and (0 <= square.landmarks).all() and (square.landmarks <= 4).all()
    np.testing.assert_array_equal(pioneer.landmarks, [[0, 0], [10, 0], [10, 4], [0, 4]])
    for s, size in ((square, (4.0, 4.0)), (pioneer, (10.0, 4.0))):
        assert (s.truth_pose[:, :2] >= 0.5 - 1e-9).all() and (s.truth_pose[:, :2] <= np.array(size) - 0.5 + 1e-9).all()
        assert s.controls[:, 0].max() <= 0.3 and np.abs(s.controls[:, 1]).max() <= 0.5 and s.dt == 0.1
        np.testing.assert_allclose(s.meas_cov, 0.0225 * np.eye(2))
    assert (square.steps, pioneer.steps, square.detection_prob, pioneer.detection_prob) == (1000, 3000, 1.0, 0.94)
    s = get_scenario("dualmap_pioneer", steps=20)
    data = simulate(s, 2, jax.random.PRNGKey(0))
    c, sn = np.cos(s.truth_pose[:, 2]), np.sin(s.truth_pose[:, 2])
    d = s.landmarks[np.clip(data.label, 0, 3)] - s.truth_pose[None, :, None, :2]
    points = np.stack([c[:, None] * d[..., 0] + sn[:, None] * d[..., 1], -sn[:, None] * d[..., 0] + c[:, None] * d[..., 1]], -1)
    error = np.abs(data.z - points)[data.valid]
    assert error.max() < 5 * 0.15 and np.abs(points[data.valid][:, 1]).max() > np.pi
