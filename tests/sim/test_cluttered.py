import importlib.util
import math
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxslam.models.motion import Unicycle
from jaxslam.sim import SCENARIOS, get_scenario, simulate, slots_needed
from jaxslam.sim.builders import clutter_slots, integrate
from jaxslam.sim.cluttered import clutter_carpark, load_phdslam3, phdslam3

ROOT = Path(__file__).resolve().parents[2]


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def _turn_rate(x, u, dt):
    """The turn-rate model as written in the PHD-SLAM 3.0 data description."""
    v, w, th = u[0], u[1], x[2]
    return x + np.array([-v / w * np.sin(th) + v / w * np.sin(th + w * dt), v / w * np.cos(th) - v / w * np.cos(th + w * dt), w * dt])


def _scan_statistics(scenario, data):
    """Per observation scan: clutter counts (R, S), detections / visible, and checks."""
    sensor = scenario.sensor
    d = scenario.landmarks[None] - scenario.truth_pose[:, None, :2]  # (T, L, 2)
    r = np.linalg.norm(d, axis=-1)
    b = _wrap(np.arctan2(d[..., 1], d[..., 0]) - scenario.truth_pose[:, None, 2])
    visible = (r >= sensor.min_range) & (r <= sensor.max_range) & (np.abs(b) <= sensor.fov_half_angle)  # (T, L)
    obs = (np.arange(scenario.steps) + 1) % scenario.obs_every == 0
    valid, label = data.valid, data.label
    assert not valid[:, ~obs].any()
    # no slot overflow: K holds every visible landmark and the clutter tail
    assert visible[obs].sum(1).max() + clutter_slots(scenario.clutter_rate) <= scenario.max_obs
    det = valid & (label >= 0)
    r_idx, t_idx, k_idx = np.nonzero(det)
    assert visible[t_idx, label[r_idx, t_idx, k_idx]].all()
    # each landmark is detected at most once per scan
    for r in range(data.runs):
        for t in np.nonzero(obs)[0][:20]:
            labels = label[r, t][det[r, t]]
            assert labels.size == np.unique(labels).size
    clutter = (valid & (label < 0)).sum(-1)[:, obs]
    z = data.z[valid & (label < 0)]
    assert np.all((z[:, 0] >= sensor.min_range) & (z[:, 0] <= sensor.max_range))
    assert np.all(np.abs(z[:, 1]) <= sensor.fov_half_angle)
    return clutter, det.sum() / (data.runs * visible[obs].sum())


def test_both_scenarios_are_registered_and_build():
    assert SCENARIOS["clutter_carpark"] is clutter_carpark and SCENARIOS["phdslam3"] is phdslam3
    c = get_scenario("clutter_carpark", steps=100, clutter_rate=3.0)
    assert c.name == "clutter_carpark" and c.steps == 100 and c.clutter_rate == 3.0 and c.detection_prob == 0.8
    p = get_scenario("phdslam3", steps=50)
    assert p.name == "phdslam3" and p.steps == 50 and p.truth_pose.shape == (50, 3)
    with pytest.raises(ValueError, match="known scenarios: bench, clutter_carpark, dslam_grid, dualmap_pioneer, dualmap_square, huang_circle, phdslam3, webmap"):
        get_scenario("nope")


def test_carpark_layout_loop_and_slots():
    s = clutter_carpark()
    assert s.steps == 1320 and s.dt == 0.1 and s.obs_every == 4 and not s.truncate_nearest
    assert s.sensor.max_range == 30.0 and s.sensor.fov_half_angle == pytest.approx(math.pi)
    assert (s.detection_prob, s.clutter_rate) == (0.8, 5.0)
    assert (s.sigma_v, s.sigma_r) == (0.15, 0.25) and s.sigma_w == pytest.approx(np.deg2rad(2.0)) and s.sigma_b == pytest.approx(np.deg2rad(1.0))
    # rows of landmarks 6 m apart
    lms = s.landmarks
    assert lms.shape == (53, 2)
    np.testing.assert_array_equal(np.unique(lms[:, 1]), [-27.0, -12.0, 0.0, 12.0, 27.0])
    for y in np.unique(lms[:, 1]):
        np.testing.assert_allclose(np.diff(np.sort(lms[lms[:, 1] == y, 0])), 6.0)
    # a closed loop of about 200 m that keeps clear of the posts
    path = np.vstack([s.initial_pose, s.truth_pose])
    length = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum()
    assert length == pytest.approx(168.0 + 2 * math.pi * 1.5 / (math.pi / 10), rel=1e-4) and 195 < length < 205
    np.testing.assert_allclose(s.truth_pose[-1], s.initial_pose + [0.0, 0.0, 2 * math.pi], atol=1e-9)
    dist = np.linalg.norm(s.truth_pose[:, None, :2] - lms[None], axis=-1)
    assert dist.min() > 7.0
    np.testing.assert_allclose(np.abs(s.truth_pose[:, :2]).max(0), [27.0 + 15 / math.pi, 15.0 + 15 / math.pi], atol=1e-9)
    # K holds every landmark in range plus the clutter tail, for any clutter rate
    most_visible = int((dist <= 30.0).sum(1).max())
    assert s.max_obs == slots_needed(s) == most_visible + clutter_slots(5.0)
    assert clutter_carpark(clutter_rate=0.0).max_obs == most_visible
    assert clutter_carpark(clutter_rate=20.0).max_obs == most_visible + clutter_slots(20.0)
    two = clutter_carpark(loops=2)
    assert two.steps == 2640
    np.testing.assert_allclose(two.truth_pose[1319:1320], two.truth_pose[2639:] - [0.0, 0.0, 2 * math.pi], atol=1e-8)


def test_carpark_clutter_and_detection_statistics():
    rate, pd = 20.0, 0.7
    s = clutter_carpark(steps=400, clutter_rate=rate, detection_prob=pd)
    data = simulate(s, 20, jax.random.PRNGKey(7))
    assert data.z.shape == (20, 400, s.max_obs, 2)
    clutter, ratio = _scan_statistics(s, data)
    assert clutter.size == 20 * 100
    # mean of 2000 Poisson counts within 5 standard errors sqrt(rate / 2000); variance = mean
    assert abs(clutter.mean() - rate) <= 5.0 * math.sqrt(rate / clutter.size)
    assert abs(clutter.var() / rate - 1.0) < 0.15
    # about 44,000 visible landmark-scans: standard error 0.002
    assert abs(ratio - pd) < 0.01


def test_phdslam3_clutter_and_detection_statistics():
    s = phdslam3(steps=60)
    data = simulate(s, 30, jax.random.PRNGKey(11))
    clutter, ratio = _scan_statistics(s, data)
    assert clutter.shape == (30, 60)
    assert abs(clutter.mean() - 5.0) < 0.25  # standard error 0.053
    assert abs(ratio - 0.95) < 0.01
    # runs differ in their measurements
    assert not np.array_equal(data.z[0], data.z[1])


def test_phdslam3_truth_matches_the_shipped_data():
    s = phdslam3()
    data = load_phdslam3()
    assert data["landmarks"].shape == (160, 2) and data["truth_pose"].shape == (4000, 3) and data["controls"].shape == (4000, 2)
    assert s.steps == 3999 and s.dt == 1.0 and s.obs_every == 1 and s.motion == Unicycle(exact=True)
    np.testing.assert_array_equal(s.landmarks, data["landmarks"])
    np.testing.assert_array_equal(s.initial_pose, data["truth_pose"][0])
    np.testing.assert_allclose(s.initial_pose, [300.0, 400.0, np.deg2rad(-5.0)], atol=1e-12)
    np.testing.assert_array_equal(s.controls, data["controls"][1:])
    np.testing.assert_array_equal(s.truth_pose[:, :2], data["truth_pose"][1:, :2])
    np.testing.assert_allclose(_wrap(s.truth_pose[:, 2] - data["truth_pose"][1:, 2]), 0.0, atol=1e-12)
    assert np.abs(np.diff(np.r_[s.initial_pose[2], s.truth_pose[:, 2]])).max() < 0.02  # heading unwrapped
    # published settings
    assert s.sensor.max_range == 150.0 and s.sensor.fov_half_angle == pytest.approx(np.deg2rad(90.0))
    assert (s.detection_prob, s.clutter_rate, s.sigma_v, s.sigma_r) == (0.95, 5.0, 0.8, 0.8)
    np.testing.assert_allclose(s.control_cov, np.diag([0.8**2, np.deg2rad(0.5) ** 2]))
    np.testing.assert_allclose(s.meas_cov, np.diag([0.8**2, np.deg2rad(0.3) ** 2]))
    assert s.max_obs == slots_needed(s)
    # each published pose is one turn-rate step from the previous one (to 1 cm),
    # and exactly one first-order step
    prev, u, nxt = data["truth_pose"][:-1], data["controls"][1:], data["truth_pose"][1:]
    arc = np.array([_turn_rate(x, c, 1.0) for x, c in zip(prev, u)])
    step_error = np.linalg.norm(arc[:, :2] - nxt[:, :2], axis=1)
    assert 1e-3 < step_error.max() < 0.01
    np.testing.assert_allclose(_wrap(arc[:, 2] - nxt[:, 2]), 0.0, atol=1e-12)
    np.testing.assert_allclose(integrate(Unicycle(exact=False), s.initial_pose, s.controls, s.dt), s.truth_pose, atol=1e-9)
    drift = np.linalg.norm(integrate(s.motion, s.initial_pose, s.controls, s.dt)[:, :2] - s.truth_pose[:, :2], axis=1)
    assert 0.5 < drift.max() < 1.5


def test_unicycle_exact_is_the_turn_rate_formula():
    data = load_phdslam3()
    motion = Unicycle(exact=True)
    prev, u = data["truth_pose"][:-1:7], data["controls"][1::7]
    ours = np.asarray(jax.vmap(lambda x, c: motion(x, c, 1.0))(prev, u))
    # the formula loses about eps v / w to cancellation at the smallest turn rates (3e-8 rad/s)
    np.testing.assert_allclose(ours, [_turn_rate(x, c, 1.0) for x, c in zip(prev, u)], atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, v, w, dt = rng.normal(size=3), rng.uniform(0.1, 3.0), rng.uniform(-1.0, 1.0), rng.uniform(0.1, 2.0)
        np.testing.assert_allclose(motion(x, np.array([v, w]), dt), _turn_rate(x, np.array([v, w]), dt), rtol=1e-12, atol=1e-12)
    # the w -> 0 limit is straight motion
    x = np.array([1.0, 2.0, 0.3])
    np.testing.assert_allclose(motion(x, np.array([2.0, 0.0]), 1.5), x + [3.0 * math.cos(0.3), 3.0 * math.sin(0.3), 0.0], atol=1e-15)


def test_bad_options_are_clear_errors():
    with pytest.raises(ValueError, match="clutter_rate must be a finite number >= 0"):
        clutter_carpark(clutter_rate=-1.0)
    with pytest.raises(ValueError, match="clutter_rate must be a finite number >= 0"):
        get_scenario("clutter_carpark", clutter_rate=float("nan"))
    for pd in (0.0, 1.5):
        with pytest.raises(ValueError, match="detection_prob must lie in"):
            clutter_carpark(detection_prob=pd)
    for loops in (0, 1.5):
        with pytest.raises(ValueError, match="loops must be a positive integer"):
            clutter_carpark(loops=loops)
    with pytest.raises(TypeError, match="unexpected keyword argument 'clutter'"):
        get_scenario("clutter_carpark", clutter=3.0)
    with pytest.raises(TypeError, match="unexpected keyword argument 'clutter_rate'"):
        get_scenario("phdslam3", clutter_rate=3.0)
    with pytest.raises(ValueError, match="has 3999 steps; cannot run 4000"):
        phdslam3(steps=4000)
    with pytest.raises(ValueError, match="smaller than needed"):
        simulate(clutter_carpark(steps=40), 1, jax.random.PRNGKey(0), max_obs=20)


_MAT = ROOT.parent / "shared" / "data" / "phdslam3_synthetic" / "Environment_SLAM.mat"


@pytest.mark.skipif(not _MAT.exists(), reason="the full PHD-SLAM 3.0 data set is not beside the repository")
def test_converter_rebuilds_the_shipped_npz(tmp_path):
    spec = importlib.util.spec_from_file_location("convert_datasets", ROOT / "experiments" / "convert_datasets.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--only", "phdslam3", "--out", str(tmp_path)])
    rebuilt = np.load(tmp_path / "phdslam3.npz")
    shipped = load_phdslam3()
    assert sorted(rebuilt.files) == sorted(shipped)
    for name, array in shipped.items():
        np.testing.assert_array_equal(rebuilt[name], array)
