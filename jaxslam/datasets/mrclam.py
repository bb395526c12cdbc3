"""Loader of the UTIAS Multi-Robot Cooperative Localization and Mapping data
sets (MRCLAM; Leung, Halpern, Barfoot and Liu, IJRR 30(8), 2011).

A `MRCLAM_DatasetK` folder holds text files ('#' header lines, CRLF or LF
line ends, whitespace-separated columns, times in Unix seconds):
Barcodes.dat (subject, barcode), Landmark_Groundtruth.dat (subject, x, y,
x std, y std), and per robot N: RobotN_Odometry.dat (time, v [m/s],
w [rad/s]), RobotN_Measurement.dat (time, barcode, range [m], bearing [rad]
in the robot frame) and RobotN_Groundtruth.dat (time, x, y, heading; Vicon).

The odometry records are the robots' velocity commands, not measured
motion. Against the Vicon truth (Dataset 6, all five robots) they differ from
the motion in two systematic ways that the loader corrects by default:
- they lead it by about 0.2 s (the drive's response time): over 0.5 s windows
  the heading change of the records matches Vicon's best when the records are
  delayed by 0.19-0.25 s (rms error 0.017 rad for Robot 1, 0.026 undelayed),
  while the measurements match Vicon best undelayed (within 0.05 s); record i
  is taken to act from times[i] + odometry_delay;
- turning costs forward speed: the turn command (0.086 m/s, +-0.4 rad/s)
  moves the robots at 0.050 m/s, straight driving (0.067 m/s) at 0.067 m/s;
  a record (v, w) is taken to move at sign(v) max(|v| - turn_speed_loss |w|, 0),
  turn_speed_loss fitted on Robot 1 (0.08 m/rad; 0.07-0.08 for Robots 2-5),
  which halves the rms speed error over 2 s windows (0.0103 -> 0.0052 m/s).

Merged onto a uniform grid (`jaxslam.datasets.grid`) over the time span that
all selected robots' (delayed) odometry and ground truth cover:
- controls: the corrected odometry records are held constant until the next
  record; the control of a step is the time-weighted mean of the held (v, w)
  over the step, so each step's heading change and path length equal the
  exact integrals of the records (the end position differs from the exact
  arc composition only at second order in the within-step change of w);
- measurements: binned to the step whose grid time is nearest, bearing kept
  in the robot frame; barcodes map to landmark indices 0..L-1 in the order of
  the subjects of Landmark_Groundtruth.dat (subjects 6-20 -> 0..14);
  measurements of the robots (subjects with a barcode and no landmark entry)
  and of unknown barcodes are dropped and counted, as are measurements off
  the grid, repeats of one landmark within a step (the one nearest in time to
  the step is kept) and measurements beyond `max_obs` slots (the nearest in
  time are kept);
- truth: ground-truth poses linearly interpolated at the grid times (heading
  on the circle), landmark positions from Landmark_Groundtruth.dat; the
  initial pose is the truth at the span's start, with the Vicon's own
  uncertainty (`INITIAL_SD`) as its covariance.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxslam.datafile import DataMeta
from jaxslam.datasets.grid import hold_means, nearest_step, pack_slots, scatter_slots, step_times
from jaxslam.models.motion import Unicycle
from jaxslam.models.sensors import RangeBearing
from jaxslam.types import SimData

SHIPPED = Path(__file__).resolve().parents[1] / "data" / "mrclam6_slice"
"""A 40 s slice of Dataset 6, Robots 1 and 2 (see jaxslam/data/README.md)."""

DEFAULT_DT = 0.02
"""Grid spacing [s] (50 Hz; the odometry records come at up to 100 Hz, the
measurement scans at about 4 Hz)."""

ODOMETRY_DELAY = 0.2
"""Seconds from an odometry record's time to when the robot follows it
(fitted on Dataset 6, Robots 1-5: 0.21, 0.20, 0.19, 0.22, 0.25 s)."""

TURN_SPEED_LOSS = 0.08
"""Forward speed lost per unit of commanded turn rate [m/s per rad/s]
(fitted on Dataset 6 Robot 1; Robots 2-5: 0.08, 0.07, 0.08, 0.08)."""

INITIAL_SD = (0.001, 0.001, 0.002)
"""Standard deviations (m, m, rad) of the initial pose, rounded up from the
Vicon poses' jitter while the robots stand still before their first command
(Dataset 6: position 3e-5 to 1.6e-4 m, heading 1.5e-4 to 1.3e-3 rad). A zero
covariance would leave the lateral position of a robot that starts standing
still exactly known, and its pose NEES would measure only the Vicon's noise."""

NOISE = {"sigma_v": 0.1, "sigma_w": 0.25, "sigma_r": 0.15, "sigma_b": math.radians(2.0)}
"""Hand-set noise standard deviations (m/s, rad/s, m, rad) at the default dt,
rounded up from Dataset 6 Robot 1 against its ground truth: range residuals
std 0.12 m, bearing 1.1 deg; errors of the corrected controls averaged over
0.5 s windows 0.0071 m/s and 0.032 rad/s, i.e. white per-step noise of
0.035 m/s and 0.16 rad/s at dt = 0.02 s. The control errors are correlated
in time: averaged over 10 s windows they are 0.0034 m/s and 0.0079 rad/s,
the size of white per-step noise of 0.077 m/s and 0.18 rad/s, which the
values round up. The loader scales sigma_v and sigma_w by
sqrt(DEFAULT_DT / dt), which keeps the pose-error growth per second.
Rounding sigma_b up to 2 deg leans the filter on the odometry's heading: on
Robot 2 (bearing residual std 0.7 deg) EKF-SLAM's median heading error is
33.6 deg with these values and 1.6 deg with sigma_b = 0.012 rad (0.21 m
position RMSE instead of 1.81 m); tune them (`jaxslam tune`) rather than
trust them."""


def _read_table(path: str, columns: Sequence[str], integer: Sequence[str] = (), allow_empty: bool = False, sorted_time: bool = False) -> np.ndarray:
    """Rows (N, len(columns)) of a whitespace-separated text table; '#' starts
    a comment. ValueError naming the file and line for any malformed row (and,
    with sorted_time, for a time (the first column) below the previous one)."""
    if not os.path.isfile(path):
        raise ValueError(f"MRCLAM file {path!r} does not exist")
    rows, numbers = [], []
    with open(path, encoding="ascii", errors="replace", newline=None) as f:
        for number, line in enumerate(f, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            parts = text.split()
            if len(parts) != len(columns):
                raise ValueError(f"{path}, line {number}: expected {len(columns)} columns ({', '.join(columns)}), got {len(parts)}: {text!r}")
            try:
                row = [float(p) for p in parts]
            except ValueError:
                raise ValueError(f"{path}, line {number}: non-numeric value in {text!r}") from None
            if not all(math.isfinite(v) for v in row):
                raise ValueError(f"{path}, line {number}: NaN or infinite value in {text!r}")
            for name in integer:
                if not row[columns.index(name)].is_integer():
                    raise ValueError(f"{path}, line {number}: {name} must be an integer, got {text!r}")
            rows.append(row)
            numbers.append(number)
    if not rows and not allow_empty:
        raise ValueError(f"MRCLAM file {path!r} holds no data rows")
    table = np.array(rows).reshape(-1, len(columns))
    back = np.nonzero(np.diff(table[:, 0]) < 0)[0] if sorted_time else []
    if len(back):
        raise ValueError(f"{path}, line {numbers[back[0] + 1]}: time goes back")
    return table


def _landmarks(folder: str):
    """(subjects of the landmarks (L,), positions (L, 2), barcode -> subject)."""
    codes = _read_table(os.path.join(folder, "Barcodes.dat"), ("subject", "barcode"), integer=("subject", "barcode")).astype(int)
    table = _read_table(os.path.join(folder, "Landmark_Groundtruth.dat"), ("subject", "x", "y", "x std", "y std"), integer=("subject",))
    for what, values in (("barcode", codes[:, 1]), ("subject", codes[:, 0])):
        if np.unique(values).size != values.size:
            raise ValueError(f"{folder}: Barcodes.dat lists a {what} twice")
    order = np.argsort(table[:, 0])
    subjects = table[order, 0].astype(int)
    if np.unique(subjects).size != subjects.size:
        raise ValueError(f"{folder}: Landmark_Groundtruth.dat lists a subject twice")
    return subjects, table[order, 1:3], {int(b): int(s) for s, b in codes}


def _robot_files(folder: str, robot: int):
    stem = os.path.join(folder, f"Robot{robot}_")
    odometry = _read_table(stem + "Odometry.dat", ("time", "v", "w"), sorted_time=True)
    measurements = _read_table(stem + "Measurement.dat", ("time", "barcode", "range", "bearing"), integer=("barcode",), allow_empty=True)
    truth = _read_table(stem + "Groundtruth.dat", ("time", "x", "y", "heading"), sorted_time=True)
    return odometry, measurements, truth


def _follow_commands(odometry, delay: float, turn_speed_loss: float):
    """Odometry records (N, 3) as the motion they produce: times + delay,
    speed sign(v) max(|v| - turn_speed_loss |w|, 0), turn rate w."""
    t, v, w = odometry[:, 0], odometry[:, 1], odometry[:, 2]
    speed = np.sign(v) * np.maximum(np.abs(v) - turn_speed_loss * np.abs(w), 0.0)
    return np.stack([t + delay, speed, w], axis=1)


def _relative(table, t0):
    """The table with its time column (the first) made relative to t0."""
    return np.concatenate([table[:, :1] - t0, table[:, 1:]], axis=1)


def _pad_slots(a, k, fill):
    """Pad the slot axis (axis 1) of per-step scans to k slots."""
    return np.pad(a, [(0, 0), (0, k - a.shape[1])] + [(0, 0)] * (a.ndim - 2), constant_values=fill)


def _max_gap(times, start, end) -> float:
    """Longest interval between successive records that overlaps [start, end] [s]."""
    gaps = np.diff(times)
    overlap = (times[1:] > start) & (times[:-1] < end)
    return float(gaps[overlap].max()) if overlap.any() else 0.0


def _interp_pose(truth_rel, times):
    """Poses (len(times), 3) linearly interpolated in the ground truth
    (time relative to t0, x, y, heading); heading interpolated on the circle
    and wrapped to (-pi, pi]."""
    t = truth_rel[:, 0]
    heading = np.unwrap(truth_rel[:, 3])
    pose = np.stack([np.interp(times, t, truth_rel[:, 1]), np.interp(times, t, truth_rel[:, 2]), np.interp(times, t, heading)], axis=-1)
    pose[:, 2] -= 2.0 * np.pi * np.ceil((pose[:, 2] - np.pi) / (2.0 * np.pi))
    return pose


def _measurements(meas_rel, barcode_subject, landmark_index, dt, steps, max_obs):
    """Padded scans and the counts of what was dropped for one robot."""
    t, barcode, z = meas_rel[:, 0], meas_rel[:, 1].astype(int), meas_rel[:, 2:4]
    subject = np.array([barcode_subject.get(int(b), -1) for b in barcode], dtype=int)
    label = np.array([landmark_index.get(int(s), -1) for s in subject], dtype=int)
    unknown = subject < 0
    robot = (subject >= 0) & (label < 0)
    step = nearest_step(t, 0.0, dt, steps)
    outside = (label >= 0) & (step < 0)
    step = np.where(label >= 0, step, -1)
    lag = np.abs(t - dt * (step + 1))
    # one landmark twice within a step: keep the measurement nearest in time
    order = np.lexsort((lag, label, step))
    key = np.stack([step[order], label[order]], axis=1)
    first = np.ones(order.size, bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    repeat = np.zeros(t.size, bool)
    repeat[order[~first & (key[:, 0] >= 0)]] = True
    step = np.where(repeat, -1, step)
    slot, k = pack_slots(step, lag, steps, max_obs)
    over = (step >= 0) & (slot < 0)
    scans = scatter_slots(step, slot, z, label, steps, k)
    counts = {
        "measurements": int(t.size),
        "kept": int(np.sum(slot >= 0)),
        "robot_measurements": int(robot.sum()),
        "unknown_barcode": int(unknown.sum()),
        "unknown_barcodes": sorted({int(b) for b in barcode[unknown]}),
        "outside_span": int(outside.sum()),
        "duplicate": int(repeat.sum()),
        "over_capacity": int(over.sum()),
    }
    return scans, counts


def load_mrclam(
    folder: str | os.PathLike,
    robot: int | Sequence[int] = 1,
    dt: float = DEFAULT_DT,
    max_obs: int | None = None,
    steps: int | None = None,
    odometry_delay: float = ODOMETRY_DELAY,
    turn_speed_loss: float = TURN_SPEED_LOSS,
) -> tuple[SimData, DataMeta, dict]:
    """Load robot(s) of an MRCLAM data-set folder as runs on one time grid.

    robot: a robot number N (RobotN_*.dat) or a sequence of them (one run
    each, over the span all of them cover); dt [s]: grid spacing; max_obs:
    measurement slots K (default: the fullest step's count); steps: keep the
    first `steps` steps; odometry_delay [s] and turn_speed_loss [m/rad]: the
    command-to-motion corrections of the module docstring (both 0: the
    odometry records as they are). Returns (SimData with R = len(robots),
    controls (R, T, 2) = (v [m/s], w [rad/s]), truth_pose and landmarks
    (R, L, 2);
    DataMeta with Unicycle(exact=True), RangeBearing(), the hand-set `NOISE`
    (control sigmas scaled to dt) and initial_cov diag(INITIAL_SD)^2 (the
    initial pose is the ground truth); report: a dict with the grid (t0
    [Unix s], dt, steps, slots), the odometry corrections used and per run
    the counts of kept and dropped measurements, also stored in
    meta.extra["report"]).
    """
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise ValueError(f"MRCLAM folder {folder!r} does not exist")
    robots = [robot] if isinstance(robot, (int, np.integer)) else list(robot)
    if not robots or not all(isinstance(r, (int, np.integer)) and r >= 1 for r in robots):
        raise ValueError(f"robot must be a robot number >= 1 or a non-empty sequence of them, got {robot!r}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    for name, value in (("odometry_delay", odometry_delay), ("turn_speed_loss", turn_speed_loss)):
        if not (isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value)):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
    if turn_speed_loss < 0:
        raise ValueError(f"turn_speed_loss must be >= 0 m/rad, got {turn_speed_loss!r}")
    for name, value in (("max_obs", max_obs), ("steps", steps)):
        if value is not None and not (isinstance(value, (int, np.integer)) and value >= 1):
            raise ValueError(f"{name} must be a positive integer or None, got {value!r}")
    subjects, landmarks, barcode_subject = _landmarks(folder)
    landmark_index = {int(s): i for i, s in enumerate(subjects)}
    files = []
    for r in robots:
        odo, meas, truth = _robot_files(folder, int(r))
        files.append((_follow_commands(odo, float(odometry_delay), float(turn_speed_loss)), meas, truth))
    t0 = max(max(odo[0, 0], truth[0, 0]) for odo, _, truth in files)
    t_end = min(min(odo[-1, 0], truth[-1, 0]) for odo, _, truth in files)
    available = int(math.floor((t_end - t0) / dt + 1e-9))
    if available < 1:
        raise ValueError(f"{folder}: the odometry and ground truth of robots {robots} share no span of {dt} s")
    if steps is not None and steps > available:
        raise ValueError(f"steps={steps} exceeds the {available} steps of {dt} s that robots {robots} cover")
    n_steps = available if steps is None else int(steps)
    grid = step_times(0.0, dt, n_steps)
    runs = []
    for r, (odo, meas, truth) in zip(robots, files):
        odo, meas, truth = _relative(odo, t0), _relative(meas, t0), _relative(truth, t0)
        controls = hold_means(odo[:, 0], odo[:, 1:3], 0.0, dt, n_steps)
        scans, counts = _measurements(meas, barcode_subject, landmark_index, dt, n_steps, max_obs)
        counts = {
            "robot": int(r),
            "odometry_records": int(odo.shape[0]),
            "odometry_max_gap": _max_gap(odo[:, 0], 0.0, grid[-1]),
            "truth_max_gap": _max_gap(truth[:, 0], 0.0, grid[-1]),
            **counts,
        }
        runs.append((controls, scans, _interp_pose(truth, np.concatenate([[0.0], grid])), counts))
    k = max(scans[0].shape[1] for _, scans, _, _ in runs)
    data = SimData(
        controls=np.stack([c for c, _, _, _ in runs]),
        z=np.stack([_pad_slots(s[0], k, 0.0) for _, s, _, _ in runs]),
        valid=np.stack([_pad_slots(s[1], k, False) for _, s, _, _ in runs]),
        label=np.stack([_pad_slots(s[2], k, -1) for _, s, _, _ in runs]),
        initial_pose=np.stack([p[0] for _, _, p, _ in runs]),
        truth_pose=np.stack([p[1:] for _, _, p, _ in runs]),
        landmarks=np.repeat(landmarks[None], len(robots), axis=0),
        dt=float(dt),
    )
    report = {
        "folder": os.path.basename(os.path.normpath(folder)),
        "t0": float(t0),
        "dt": float(dt),
        "steps": n_steps,
        "slots": k,
        "odometry_delay": float(odometry_delay),
        "turn_speed_loss": float(turn_speed_loss),
        "landmark_subjects": [int(s) for s in subjects],
        "runs": [counts for _, _, _, counts in runs],
    }
    name = "mrclam:" + report["folder"] + ":robot" + "+".join(str(int(r)) for r in robots)
    scale = math.sqrt(DEFAULT_DT / dt)
    noise = {**NOISE, "sigma_v": NOISE["sigma_v"] * scale, "sigma_w": NOISE["sigma_w"] * scale}
    meta = DataMeta(Unicycle(exact=True), RangeBearing(), noise, np.diag(np.square(INITIAL_SD)), name, {"dataset": "UTIAS MRCLAM", "report": report})
    return data, meta, report
