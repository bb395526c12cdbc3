"""Real-data loaders: MRCLAM (shipped slice and small written folders) and
Victoria Park (shipped whole run), against the raw file values."""

import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.datafile import load_data, save_data, validate_data
from jaxslam.datasets import (
    MRCLAM6_SLICE,
    VICTORIA_PARK,
    load_mrclam,
    load_victoria_park,
    read_victoria_park_raw,
    write_victoria_park_raw,
)
from jaxslam.datasets.grid import hold_means, nearest_step, pack_slots
from jaxslam.datasets.mrclam import INITIAL_SD, ODOMETRY_DELAY, TURN_SPEED_LOSS
from jaxslam.models.motion import Ackermann, Unicycle
from jaxslam.models.sensors import RangeBearing

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
ROBOT_BARCODES = {5, 14, 41, 32, 23}  # subjects 1-5 in Barcodes.dat of Dataset 6
BASE = 1248444000.0


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _raw_table(path):
    return np.loadtxt(path, comments="#", ndmin=2)


def _followed(odo, delay=ODOMETRY_DELAY, loss=TURN_SPEED_LOSS):
    """Odometry records (time, v, w) as the motion the loader takes them to
    produce: delayed, forward speed reduced by loss |w| (not below 0)."""
    return np.stack([odo[:, 0] + delay, np.maximum(odo[:, 1] - loss * np.abs(odo[:, 2]), 0.0), odo[:, 2]], axis=1)


# ---------------------------------------------------------------- grid


def test_hold_means_integrates_held_records():
    times = np.array([0.0, 0.05, 0.11, 0.11, 0.3])
    values = np.array([[1.0], [2.0], [7.0], [0.0], [4.0]])
    means = hold_means(times, values, 0.05, 0.1, 3)
    # [0.05, 0.15]: 2 for 0.06 s, 0 for 0.04 s; [0.15, 0.25]: 0; [0.25, 0.35]: 0 then 4 from 0.3
    np.testing.assert_allclose(means[:, 0], [1.2, 0.0, 2.0], atol=1e-12)


def test_nearest_step_and_slots():
    np.testing.assert_array_equal(nearest_step([0.04, 0.06, 0.14, 0.31, 0.36], 0.0, 0.1, 3), [-1, 0, 0, 2, -1])
    slot, k = pack_slots([1, 1, 0, -1, 1], [0.3, 0.1, 0.5, 0.0, 0.2], 3, None)
    assert k == 3
    np.testing.assert_array_equal(slot, [2, 0, 0, -1, 1])
    slot, k = pack_slots([1, 1, 0, -1, 1], [0.3, 0.1, 0.5, 0.0, 0.2], 3, 2)
    np.testing.assert_array_equal(slot, [-1, 0, 0, -1, 1])


# ---------------------------------------------------------------- MRCLAM, shipped slice


@pytest.fixture(scope="module")
def slice1():
    return load_mrclam(MRCLAM6_SLICE, robot=1)


def test_mrclam_slice_span_and_shapes(slice1):
    data, meta, report = slice1
    validate_data(data)
    odo = _followed(_raw_table(MRCLAM6_SLICE / "Robot1_Odometry.dat"))
    gt = _raw_table(MRCLAM6_SLICE / "Robot1_Groundtruth.dat")
    t0 = max(odo[0, 0], gt[0, 0])
    steps = int(np.floor((min(odo[-1, 0], gt[-1, 0]) - t0) / 0.02 + 1e-9))
    assert report["t0"] == t0 and report["steps"] == steps == data.steps
    assert (report["odometry_delay"], report["turn_speed_loss"]) == (ODOMETRY_DELAY, TURN_SPEED_LOSS)
    assert data.controls.shape == (1, steps, 2) and data.truth_pose.shape == (1, steps, 3)
    assert data.landmarks.shape == (1, 15, 2) and data.dt == 0.02
    assert meta.motion == Unicycle(exact=True) and meta.sensor == RangeBearing()
    assert report["landmark_subjects"] == list(range(6, 21))
    lm = _raw_table(MRCLAM6_SLICE / "Landmark_Groundtruth.dat")
    np.testing.assert_array_equal(data.landmarks[0], lm[np.argsort(lm[:, 0]), 1:3])


def test_mrclam_barcodes_map_to_landmarks(slice1):
    data, _, report = slice1
    # the slice's first scan (1248444630.171) precedes the span; its second holds
    # 1248444630.406, barcode 70 (subject 9 -> index 3), 4.711 m, 0.063 rad
    assert report["t0"] > 1248444630.171 and report["runs"][0]["outside_span"] == 2
    step = int(np.rint((1248444630.406 - report["t0"]) / 0.02)) - 1
    slots = np.nonzero(data.valid[0, step] & (data.label[0, step] == 3))[0]
    assert slots.size == 1
    np.testing.assert_allclose(data.z[0, step, slots[0]], [4.711, 0.063])
    # every kept measurement agrees with the Vicon truth of its labelled landmark
    t, j = np.nonzero(data.valid[0])
    pose, z, lab = data.truth_pose[0, t], data.z[0, t, j], data.label[0, t, j]
    d = data.landmarks[0, lab] - pose[:, :2]
    bearing_err = _wrap(z[:, 1] - (np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2]))
    range_err = z[:, 0] - np.hypot(d[:, 0], d[:, 1])
    assert np.max(np.abs(bearing_err)) < 0.15 and np.median(np.abs(bearing_err)) < math.radians(2)
    assert np.median(np.abs(range_err)) < 0.2


def test_mrclam_robot_and_unknown_measurements_dropped_and_counted(slice1):
    data, meta, report = slice1
    meas = _raw_table(MRCLAM6_SLICE / "Robot1_Measurement.dat")
    codes = {int(b) for _, b in _raw_table(MRCLAM6_SLICE / "Barcodes.dat")}
    barcode = meas[:, 1].astype(int)
    run = report["runs"][0]
    assert run["robot"] == 1 and run["measurements"] == len(meas)
    assert run["robot_measurements"] == np.isin(barcode, list(ROBOT_BARCODES)).sum() == 11
    assert run["unknown_barcode"] == 1 and run["unknown_barcodes"] == [43] and 43 not in codes
    assert run["kept"] == int(data.valid.sum())
    dropped = sum(run[k] for k in ("robot_measurements", "unknown_barcode", "outside_span", "duplicate", "over_capacity"))
    assert run["kept"] + dropped == run["measurements"]
    assert np.all(data.label[data.valid] >= 0) and np.all(data.label[data.valid] < 15)
    assert meta.extra["report"] == report


def test_mrclam_truth_interpolated_at_grid_times(slice1):
    data, _, report = slice1
    gt = _raw_table(MRCLAM6_SLICE / "Robot1_Groundtruth.dat")
    t_gt = gt[:, 0] - report["t0"]
    for k in (0, 137, 1000, data.steps - 1):
        t = 0.02 * (k + 1)
        i = np.searchsorted(t_gt, t) - 1
        a = (t - t_gt[i]) / (t_gt[i + 1] - t_gt[i])
        expect = (1 - a) * gt[i, 1:3] + a * gt[i + 1, 1:3]
        heading = gt[i, 3] + a * _wrap(gt[i + 1, 3] - gt[i, 3])
        np.testing.assert_allclose(data.truth_pose[0, k, :2], expect, atol=1e-9)
        assert abs(_wrap(data.truth_pose[0, k, 2] - heading)) < 1e-9
    # the span starts with the delayed odometry, after the truth's first sample
    odo = _raw_table(MRCLAM6_SLICE / "Robot1_Odometry.dat")
    assert report["t0"] == odo[0, 0] + ODOMETRY_DELAY and t_gt[0] < 0.0
    i = np.searchsorted(t_gt, 0.0) - 1
    a = -t_gt[i] / (t_gt[i + 1] - t_gt[i])
    np.testing.assert_allclose(data.initial_pose[0, :2], (1 - a) * gt[i, 1:3] + a * gt[i + 1, 1:3], atol=1e-9)


def _arc(pose, v, w, h):
    """Pose after h seconds at constant (v, w): the exact circular arc."""
    x, y, th = pose
    if abs(w) < 1e-12:
        return np.array([x + v * h * np.cos(th), y + v * h * np.sin(th), th])
    return np.array([x + v / w * (np.sin(th + w * h) - np.sin(th)), y - v / w * (np.cos(th + w * h) - np.cos(th)), th + w * h])


def test_mrclam_controls_match_exact_integration_of_odometry(slice1):
    """Each step's mean (v, w) gives exactly the (delayed, turn-corrected)
    records' path length and heading change; its arc ends within 1e-5 m of
    the exact arc composition."""
    data, _, report = slice1
    odo = _followed(_raw_table(MRCLAM6_SLICE / "Robot1_Odometry.dat"))
    t = odo[:, 0] - report["t0"]
    dt, worst = 0.02, 0.0
    for k in range(0, data.steps, 7):
        s, e = k * dt, (k + 1) * dt
        bounds = np.clip(np.concatenate([t, [np.inf]]), s, e)
        pose, length, turn = np.zeros(3), 0.0, 0.0
        for i in range(len(t)):
            h = bounds[i + 1] - bounds[i]
            if h > 0:
                pose = _arc(pose, odo[i, 1], odo[i, 2], h)
                length += odo[i, 1] * h
                turn += odo[i, 2] * h
        v, w = data.controls[0, k]
        assert abs(v * dt - length) < 1e-12 and abs(w * dt - turn) < 1e-12
        mean_arc = _arc(np.zeros(3), v, w, dt)
        np.testing.assert_allclose(mean_arc[2], pose[2], atol=1e-12)
        worst = max(worst, float(np.max(np.abs(mean_arc[:2] - pose[:2]))))
    assert worst < 1e-5


def test_mrclam_two_robots_share_one_grid(slice1):
    data, meta, report = load_mrclam(MRCLAM6_SLICE, robot=[1, 2])
    validate_data(data)
    starts, ends = [], []
    for r in (1, 2):
        odo = _followed(_raw_table(MRCLAM6_SLICE / f"Robot{r}_Odometry.dat"))
        gt = _raw_table(MRCLAM6_SLICE / f"Robot{r}_Groundtruth.dat")
        starts.append(max(odo[0, 0], gt[0, 0]))
        ends.append(min(odo[-1, 0], gt[-1, 0]))
    assert report["t0"] == max(starts)
    assert data.runs == 2 and data.steps == int(np.floor((min(ends) - max(starts)) / 0.02 + 1e-9))
    assert [run["robot"] for run in report["runs"]] == [1, 2]
    assert report["runs"][1]["robot_measurements"] == 23 and report["runs"][1]["unknown_barcode"] == 0
    np.testing.assert_array_equal(data.landmarks[0], data.landmarks[1])
    # a run equals its robot loaded alone, cut, where the grids start together:
    # Robot 2's delayed odometry starts last; undelayed, both start with the truth
    assert starts[1] > starts[0]
    undelayed, _, _ = load_mrclam(MRCLAM6_SLICE, robot=[1, 2], odometry_delay=0.0)
    for both, r, delay in ((data, 1, ODOMETRY_DELAY), (undelayed, 0, 0.0), (undelayed, 1, 0.0)):
        alone, _, _ = load_mrclam(MRCLAM6_SLICE, robot=r + 1, odometry_delay=delay)
        for name in ("controls", "z", "valid", "label", "truth_pose"):
            np.testing.assert_array_equal(getattr(both, name)[r, :, : getattr(alone, name).shape[2]], getattr(alone, name)[0, : both.steps])
    assert meta.scenario == "mrclam:mrclam6_slice:robot1+2"


def test_mrclam_round_trip_through_data_file(tmp_path, slice1):
    data, meta, _ = load_mrclam(MRCLAM6_SLICE, robot=1, steps=300, max_obs=4)
    path = tmp_path / "mrclam.npz"
    save_data(path, data, meta)
    back, back_meta = load_data(path)
    for name in ("controls", "z", "valid", "label", "initial_pose", "truth_pose", "landmarks"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.dt == data.dt and back_meta.motion == meta.motion and back_meta.sensor == meta.sensor
    assert back_meta.noise == meta.noise and back_meta.extra == meta.extra
    assert data.z.shape == (1, 300, 4, 2)


def test_mrclam_noise_scales_with_dt():
    _, meta, _ = load_mrclam(MRCLAM6_SLICE, robot=1, dt=0.08)
    _, base, _ = load_mrclam(MRCLAM6_SLICE, robot=1)
    assert meta.noise["sigma_v"] == pytest.approx(base.noise["sigma_v"] / 2)
    assert meta.noise["sigma_w"] == pytest.approx(base.noise["sigma_w"] / 2)
    assert meta.noise["sigma_r"] == base.noise["sigma_r"]


# ---------------------------------------------------------------- MRCLAM, written folders

HEADER = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n# Time [s]    columns\n"


def _write(path, rows, crlf=True):
    end = "\r\n" if crlf else "\n"
    text = HEADER + "".join(" \t ".join(str(v) for v in row) + " " + "\n" for row in rows)
    path.write_bytes(text.replace("\n", end).encode())


def _folder(tmp_path, odometry, measurements, truth, crlf=True):
    _write(tmp_path / "Barcodes.dat", [(1, 5), (2, 14), (6, 63), (7, 81)], crlf)
    _write(tmp_path / "Landmark_Groundtruth.dat", [(7, 0.0, 1.0, 0.001, 0.001), (6, 1.0, 0.0, 0.001, 0.001)], crlf)
    _write(tmp_path / "Robot1_Odometry.dat", [(f"{BASE + t:.3f}", v, w) for t, v, w in odometry], crlf)
    _write(tmp_path / "Robot1_Measurement.dat", [(f"{BASE + t:.3f}", b, r, br) for t, b, r, br in measurements], crlf)
    _write(tmp_path / "Robot1_Groundtruth.dat", [(f"{BASE + t:.3f}", x, y, h) for t, x, y, h in truth], crlf)
    return tmp_path


ODOMETRY = [(0.0, 1.0, 0.0), (0.05, 2.0, 1.0), (0.11, 0.0, 0.0), (1.0, 0.0, 0.0)]
TRUTH = [(0.05, 0.0, 0.0, 3.0), (0.25, 0.2, 0.0, -3.0), (0.8, 0.2, 0.0, -3.0)]
RAW = {"odometry_delay": 0.0, "turn_speed_loss": 0.0}  # the odometry records as they are


@pytest.mark.parametrize("crlf", [True, False])
def test_mrclam_written_folder(tmp_path, crlf):
    measurements = [
        (0.02, 63, 9.0, 0.0),  # before the span (t0 = 0.05)
        (0.23, 63, 1.0, 0.1),  # step 1 (grid time 0.25), 0.02 s away
        (0.26, 63, 2.0, 0.2),  # step 1, 0.01 s away: kept
        (0.29, 63, 3.0, 0.3),  # step 1, 0.04 s away
        (0.25, 81, 4.0, 0.4),  # step 1, other landmark
        (0.25, 5, 1.5, 0.0),  # robot 1
        (0.35, 99, 1.5, 0.0),  # unknown barcode
    ]
    data, _, report = load_mrclam(_folder(tmp_path, ODOMETRY, measurements, TRUTH, crlf), dt=0.1, **RAW)
    assert report["t0"] == pytest.approx(BASE + 0.05) and data.steps == 7  # the truth ends at 0.8 s
    run = report["runs"][0]
    assert (run["outside_span"], run["duplicate"], run["robot_measurements"], run["unknown_barcode"], run["kept"]) == (1, 2, 1, 1, 2)
    assert run["unknown_barcodes"] == [99]
    step1 = {int(lab): tuple(z) for lab, z, ok in zip(data.label[0, 1], data.z[0, 1], data.valid[0, 1]) if ok}
    assert step1 == {0: (2.0, 0.2), 1: (4.0, 0.4)}  # subjects 6 -> 0, 7 -> 1
    np.testing.assert_array_equal(data.landmarks[0], [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(data.controls[0, :2], [[1.2, 0.6], [0.0, 0.0]], atol=1e-5)  # times to ~1e-7 s
    # heading 3.0 -> -3.0 passes through pi: half-way (step 0, t = 0.15) it is pi, not 0
    assert abs(_wrap(data.truth_pose[0, 0, 2] - np.pi)) < 1e-6
    np.testing.assert_allclose(data.initial_pose[0], [0.0, 0.0, 3.0])


def test_mrclam_capacity_keeps_nearest_in_time(tmp_path):
    measurements = [(0.24, 63, 1.0, 0.1), (0.25, 81, 2.0, 0.2)]
    data, _, report = load_mrclam(_folder(tmp_path, ODOMETRY, measurements, TRUTH), dt=0.1, max_obs=1, **RAW)
    assert report["runs"][0]["over_capacity"] == 1 and data.z.shape[2] == 1
    assert data.label[0, 1, 0] == 1 and tuple(data.z[0, 1, 0]) == (2.0, 0.2)


@pytest.mark.parametrize(
    "file, line, match",
    [
        ("Robot1_Measurement.dat", "1248444000.3 63 1.0\n", r"Robot1_Measurement\.dat, line 4: expected 4 columns"),
        ("Robot1_Odometry.dat", "1248444000.3 0.1 abc\n", r"Robot1_Odometry\.dat, line 4: non-numeric"),
        ("Robot1_Groundtruth.dat", "1248444000.9 0.1 nan 0.0\n", r"Robot1_Groundtruth\.dat, line 6: NaN"),
        ("Robot1_Measurement.dat", "1248444000.3 63.5 1.0 0.0\n", r"barcode must be an integer"),
        ("Robot1_Odometry.dat", "1248443999.0 0.1 0.1\n", r"Robot1_Odometry\.dat, line 4: time goes back"),
    ],
)
def test_mrclam_malformed_lines(tmp_path, file, line, match):
    folder = _folder(tmp_path, ODOMETRY[:1], [(0.3, 63, 1.0, 0.0)], TRUTH)
    with open(folder / file, "a") as f:
        f.write(line)
    with pytest.raises(ValueError, match=match):
        load_mrclam(folder, dt=0.1)


def test_mrclam_bad_folders_and_arguments(tmp_path):
    with pytest.raises(ValueError, match="folder .* does not exist"):
        load_mrclam(tmp_path / "absent")
    folder = _folder(tmp_path, ODOMETRY, [(0.3, 63, 1.0, 0.0)], TRUTH)
    with pytest.raises(ValueError, match=r"Robot3_Odometry\.dat' does not exist"):
        load_mrclam(folder, robot=3)
    with pytest.raises(ValueError, match="dt must be"):
        load_mrclam(folder, dt=0.0)
    with pytest.raises(ValueError, match="steps=50 exceeds the 7 steps"):
        load_mrclam(folder, dt=0.1, steps=50, **RAW)
    with pytest.raises(ValueError, match="odometry_delay must be a finite number"):
        load_mrclam(folder, odometry_delay=float("nan"))
    with pytest.raises(ValueError, match="turn_speed_loss must be >= 0"):
        load_mrclam(folder, turn_speed_loss=-0.1)
    with pytest.raises(ValueError, match="robot must be"):
        load_mrclam(folder, robot=[])
    with pytest.raises(ValueError, match="max_obs must be"):
        load_mrclam(folder, max_obs=0)
    (folder / "Robot1_Odometry.dat").write_text(HEADER)
    with pytest.raises(ValueError, match=r"Robot1_Odometry\.dat' holds no data rows"):
        load_mrclam(folder, dt=0.1)
    _write(folder / "Robot1_Odometry.dat", [(f"{BASE + t:.3f}", v, w) for t, v, w in ODOMETRY])
    _write(folder / "Robot1_Groundtruth.dat", [(f"{BASE + 5:.3f}", 0.0, 0.0, 0.0), (f"{BASE + 6:.3f}", 0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match="share no span"):
        load_mrclam(folder, dt=0.1)


def test_mrclam_odometry_delay_and_turn_speed_loss(tmp_path):
    """Record i acts from t_i + delay at speed sign(v) max(|v| - loss |w|, 0)."""
    odometry = [(0.0, 1.0, 0.0), (0.05, -2.0, 1.0), (0.11, 0.3, -1.0), (1.0, 0.0, 0.0)]
    folder = _folder(tmp_path, odometry, [(0.3, 63, 1.0, 0.0)], TRUTH)
    data, meta, report = load_mrclam(folder, dt=0.1, odometry_delay=0.1, turn_speed_loss=0.5)
    # records act from 0.1 (1, 0), 0.15 (-1.5, 1), 0.21 (0, -1): t0 = 0.1, the truth ends at 0.8 s
    assert report["t0"] == pytest.approx(BASE + 0.1) and data.steps == 7
    assert (report["odometry_delay"], report["turn_speed_loss"]) == (0.1, 0.5)
    np.testing.assert_allclose(data.controls[0, :3], [[-0.25, 0.5], [-0.15, -0.8], [0.0, -1.0]], atol=1e-5)
    # the initial pose is the truth at t0 = 0.1 s (a quarter of the way from 0.05 s to 0.25 s)
    np.testing.assert_allclose(data.initial_pose[0, :2], [0.05, 0.0], atol=1e-6)
    np.testing.assert_allclose(meta.initial_cov, np.diag(np.square(INITIAL_SD)))
    raw, _, _ = load_mrclam(folder, dt=0.1, **RAW)
    np.testing.assert_allclose(raw.controls[0, :2], [[-1.08, 0.2], [0.3, -1.0]], atol=1e-5)  # from t0 = 0.05 s


def _window_errors(data, window=0.5):
    """rms over `window`-long pieces of each run of the mean control minus
    the Vicon motion ((R,) forward speed [m/s], (R,) turn rate [rad/s])."""
    n = int(round(window / data.dt))
    k = (data.steps // n) * n
    speed, turn = [], []
    for r in range(data.runs):
        pose = np.concatenate([data.initial_pose[r][None], data.truth_pose[r, :k]])
        heading = np.unwrap(pose[:, 2])
        mid = 0.5 * (heading[1:] + heading[:-1])
        forward = np.cos(mid) * np.diff(pose[:, 0]) + np.sin(mid) * np.diff(pose[:, 1])
        mean = data.controls[r, :k].reshape(-1, n, 2).mean(axis=1)
        speed.append(np.sqrt(np.mean((mean[:, 0] - forward.reshape(-1, n).sum(axis=1) / window) ** 2)))
        turn.append(np.sqrt(np.mean((mean[:, 1] - np.diff(heading[::n]) / window) ** 2)))
    return np.array(speed), np.array(turn)


def test_mrclam_slice_controls_follow_the_vicon_motion():
    """On the slice (Robots 1 and 2, both turning at 0.4 rad/s) the corrected
    controls follow Vicon's motion over 0.5 s: the speed error is below
    0.007 m/s (0.013-0.014 as recorded) and the turn-rate error below
    0.032 rad/s (0.043-0.050 as recorded); the default delay and speed loss
    give the smallest errors among their neighbours."""
    fixed, _, _ = load_mrclam(MRCLAM6_SLICE, robot=[1, 2])
    speed, turn = _window_errors(fixed)
    assert np.all(speed < 0.007) and np.all(turn < 0.032)
    raw_speed, raw_turn = _window_errors(load_mrclam(MRCLAM6_SLICE, robot=[1, 2], **RAW)[0])
    assert np.all(raw_speed > 0.012) and np.all(raw_turn > 0.04)
    turn_by_delay = [_window_errors(load_mrclam(MRCLAM6_SLICE, robot=[1, 2], odometry_delay=d)[0])[1].sum() for d in (0.0, 0.1, 0.2, 0.3, 0.4)]
    assert np.argmin(turn_by_delay) == 2 and ODOMETRY_DELAY == 0.2
    speed_by_loss = [_window_errors(load_mrclam(MRCLAM6_SLICE, robot=[1, 2], turn_speed_loss=k)[0])[0].sum() for k in (0.0, 0.04, 0.08, 0.12)]
    assert np.argmin(speed_by_loss) == 2 and TURN_SPEED_LOSS == 0.08


def test_mrclam_slice_ekf_slam_is_consistent():
    """EKF-SLAM with the loader's models, noise and initial covariance on the
    slice: pose ANEES 1.5 and 1.0 for Robots 1 and 2 (3.3 and 3.1 from the
    controls as recorded; 47 and 2500 with a zero initial covariance, as Robot
    2 starts standing still), position RMSE 0.04 m (0.07 as recorded)."""
    from jaxslam import mc
    from jaxslam.filters.registry import make_filter
    from jaxslam.tuning import noise_covariances

    data, meta, _ = load_mrclam(MRCLAM6_SLICE, robot=[1, 2])
    q, r = noise_covariances({k: jnp.asarray(v) for k, v in meta.noise.items()})
    filt, params = make_filter("ekf", meta.motion, meta.sensor, data.landmarks.shape[1], data.dt, q, r)
    res = mc.run_monte_carlo(filt, params, mc.data_source(data), data.runs, initial_cov=meta.initial_cov, chunk=data.runs, progress=False)
    anees = np.nanmean(res.nees_pose, axis=1)
    rmse = np.sqrt(np.mean(np.sum((res.pose_mean[..., :2] - res.truth_pose[..., :2]) ** 2, axis=-1), axis=1))
    assert np.all(anees < 2.2) and np.all(rmse < 0.05)


# ---------------------------------------------------------------- Victoria Park, shipped run


@pytest.fixture(scope="module")
def vp_raw():
    with np.load(VICTORIA_PARK) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def vp_all():
    return load_victoria_park(VICTORIA_PARK, steps=4000, max_range=math.inf)


def test_victoria_park_first_scans_equal_raw_values(vp_raw, vp_all):
    data, meta, _ = vp_all
    det, size = vp_raw["detections"], vp_raw["scan_size"]
    start = np.concatenate([[0], np.cumsum(size)])
    scan_step = np.asarray(meta.extra["scan_step"])
    t0 = vp_raw["time"][0]
    assert scan_step[0] == -1 and vp_raw["scan_time"][0] < t0  # the first scan precedes the odometry
    for i in range(1, 40):
        k = scan_step[i]
        assert k == int(np.rint((vp_raw["scan_time"][i] - t0) / 0.025)) - 1
        n = size[i]
        assert data.valid[0, k, :n].all() and not data.valid[0, k, n:].any()
        np.testing.assert_array_equal(data.z[0, k, :n, 0], det[0, start[i] : start[i] + n])
        np.testing.assert_array_equal(data.z[0, k, :n, 1], det[1, start[i] : start[i] + n] - np.pi / 2)
    assert int(data.valid.sum()) == meta.extra["detections_kept"]
    between = np.ones(data.steps, bool)
    between[scan_step[scan_step >= 0]] = False
    assert not data.valid[0, between].any()


def test_victoria_park_max_range_drops_far_trees(vp_raw):
    data, meta, _ = load_victoria_park(VICTORIA_PARK, steps=4000)
    det, size = vp_raw["detections"], vp_raw["scan_size"]
    start = np.concatenate([[0], np.cumsum(size)])
    for i in range(1, 20):
        k = meta.extra["scan_step"][i]
        raw = det[:2, start[i] : start[i] + size[i]]
        near = raw[:, raw[0] <= 30.0]
        np.testing.assert_array_equal(data.z[0, k, data.valid[0, k]], np.stack([near[0], near[1] - np.pi / 2], axis=1))
    e = meta.extra
    assert e["detections_kept"] + e["beyond_max_range"] + e["detections_in_dropped_scans"] == e["detections"] == det.shape[1]
    assert e["scans_kept"] + e["scans_outside_span"] + e["scans_sharing_step"] == e["scans"] == size.size
    assert meta.sensor == RangeBearing(max_range=30.0, fov_half_angle=math.pi / 2, offset=(3.78, 0.5))
    assert meta.motion == Ackermann(wheelbase=2.83, encoder_offset=0.76)


def test_victoria_park_controls_are_the_odometry_samples(vp_raw, vp_all):
    data, _, _ = vp_all
    np.testing.assert_allclose(data.controls[0], vp_raw["u"][:, :4000].T, atol=1e-9)


def _dead_reckoning(motion, controls, dt):
    def f(x, u):
        x = motion(x, u, dt)
        return x, x

    return np.asarray(jax.lax.scan(f, jnp.zeros(3), jnp.asarray(controls))[1])


def test_victoria_park_bearings_in_vehicle_frame(vp_all):
    """Trees seen in successive scans land on the same spot when projected from
    dead-reckoned poses with the vehicle-frame bearings and the laser offset;
    mirrored bearings or a laser at the rear axle scatter them."""
    data, meta, _ = vp_all
    assert np.all(np.abs(data.z[0][data.valid[0]][:, 1]) <= np.pi / 2)
    valid = data.valid[0] & (data.z[0, ..., 0] < 15.0)
    poses = _dead_reckoning(meta.motion, data.controls[0], data.dt)
    step, slot = np.nonzero(valid)
    scans = np.unique(step)

    def median_gap(sign, sensor=meta.sensor):
        z = jnp.asarray(data.z[0, step, slot] * [1.0, sign])
        points = np.asarray(jax.vmap(sensor.inverse)(jnp.asarray(poses[step]), z))
        gaps = []
        for a, b in zip(scans[:-1], scans[1:]):
            pa, pb = points[step == a], points[step == b]
            gaps.append(np.min(np.linalg.norm(pb[:, None] - pa[None], axis=-1), axis=1))
        return np.median(np.concatenate(gaps))

    gap = median_gap(1.0)
    assert gap < 0.1
    assert median_gap(-1.0) > 3 * gap
    assert median_gap(1.0, RangeBearing()) > 1.3 * gap


def test_victoria_park_gps_aligned_to_grid(vp_raw, vp_all):
    data, meta, gps = vp_all
    t0 = meta.extra["t0"]
    grid_time = t0 + data.dt * (gps.step + 1)
    assert np.all(np.abs(gps.time - grid_time) <= data.dt / 2 + 1e-9)
    gps_s = vp_raw["gps_time"] / 1000.0
    inside = (gps_s >= t0 + data.dt / 2) & (gps_s < t0 + data.dt * (data.steps + 0.5))
    assert gps.time.size == inside.sum() > 0
    np.testing.assert_array_equal(gps.xy, vp_raw["gps"][inside])


def test_victoria_park_whole_run_and_coarse_grid():
    data, meta, gps = load_victoria_park()
    validate_data(data)
    assert data.steps == 61944 and meta.extra["scans_kept"] == 7248 and data.truth_pose is None
    assert np.all(data.label == -1) and gps.time.size > 4000
    coarse, cmeta, _ = load_victoria_park(dt=0.25)
    e = cmeta.extra
    assert e["scans_sharing_step"] > 0 and e["scans_kept"] + e["scans_sharing_step"] + e["scans_outside_span"] == 7249
    assert coarse.steps == int(np.floor((1570.54 - 21.94) / 0.25 + 1e-9))
    np.testing.assert_allclose(coarse.controls[0, :100], data.controls[0, :1000].reshape(100, 10, 2).mean(axis=1), atol=1e-9)


def test_victoria_park_round_trip_through_data_file(tmp_path):
    data, meta, _ = load_victoria_park(steps=2000)
    validate_data(data)
    path = tmp_path / "vp.npz"
    save_data(path, data, meta)
    back, back_meta = load_data(path)
    for name in ("controls", "z", "valid", "label", "initial_pose"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.truth_pose is None and back_meta.motion == meta.motion and back_meta.sensor == meta.sensor
    assert back_meta.extra == meta.extra and back_meta.noise == meta.noise


def test_victoria_park_raw_round_trip_and_bad_sources(tmp_path):
    raw = read_victoria_park_raw(VICTORIA_PARK)
    write_victoria_park_raw(tmp_path / "copy.npz", raw)
    back = read_victoria_park_raw(tmp_path / "copy.npz")
    for a, b in zip(raw, back):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="neither a folder nor a file"):
        read_victoria_park_raw(tmp_path / "absent.npz")
    with pytest.raises(ValueError, match="VictoriaParkSinSincronizar.mat' does not exist"):
        load_victoria_park(tmp_path)
    np.savez(tmp_path / "partial.npz", time=raw.time)
    with pytest.raises(ValueError, match="lacks u, scan_time"):
        load_victoria_park(tmp_path / "partial.npz")
    with pytest.raises(ValueError, match="u has an unexpected shape"):
        write_victoria_park_raw(tmp_path / "bad.npz", raw._replace(u=raw.u[:, :-1]))
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_victoria_park(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="dt must be"):
        load_victoria_park(dt=-1.0)
    with pytest.raises(ValueError, match="steps=99999 exceeds"):
        load_victoria_park(steps=99999)


# ---------------------------------------------------------------- against the full data sets, where present

needs_shared = pytest.mark.skipif(not (SHARED / "mrclam" / "dataset6").is_dir() or not (SHARED / "victoria_park").is_dir(), reason="../shared/data is absent")


@needs_shared
def test_shipped_copies_equal_the_originals(tmp_path):
    src = SHARED / "mrclam" / "dataset6"
    for path in sorted(MRCLAM6_SLICE.iterdir()):
        original = (src / path.name).read_bytes()
        lines = path.read_bytes().splitlines(keepends=True)
        data_lines = [ln for ln in lines if not ln.startswith(b"#")]
        assert data_lines and b"".join(data_lines) in original
    shipped, mat = read_victoria_park_raw(VICTORIA_PARK), read_victoria_park_raw(SHARED / "victoria_park")
    for a, b in zip(shipped, mat):
        np.testing.assert_array_equal(a, b)


@needs_shared
def test_full_mrclam_robot1_counts():
    folder = SHARED / "mrclam" / "dataset6"
    data, _, report = load_mrclam(folder, robot=1)
    run = report["runs"][0]
    assert (run["measurements"], run["robot_measurements"], run["unknown_barcode"]) == (1942, 407, 1)
    gt = _raw_table(folder / "Robot1_Groundtruth.dat")
    odo = _raw_table(folder / "Robot1_Odometry.dat")
    assert odo[-1, 0] - gt[-1, 0] > 120  # the truth ends first; the span follows it
    assert report["t0"] + data.dt * data.steps <= gt[-1, 0] + 1e-6
    # over the whole run the corrected controls follow Vicon (0.0145 m/s and 0.053 rad/s as recorded)
    speed, turn = _window_errors(data)
    assert speed[0] < 0.008 and turn[0] < 0.035


def test_shipped_files_exist():
    names = sorted(p.name for p in MRCLAM6_SLICE.iterdir())
    robot_files = [f"Robot{r}_{k}.dat" for r in (1, 2) for k in ("Odometry", "Measurement", "Groundtruth")]
    assert names == sorted(["Barcodes.dat", "Landmark_Groundtruth.dat", *robot_files])
    assert os.path.getsize(VICTORIA_PARK) < 2_000_000
    assert sum(os.path.getsize(p) for p in MRCLAM6_SLICE.iterdir()) < 600_000
