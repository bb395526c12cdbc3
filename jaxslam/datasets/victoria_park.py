"""Loader of the Victoria Park data set (J. Guivant and E. Nebot, Australian
Centre for Field Robotics, University of Sydney): a car driven for about
26 minutes through a park, its laser scans turned into tree detections.

Sources: a folder holding `VictoriaParkSinSincronizar.mat` (time [s]; u
(2, N): encoder speed [m/s], steering angle [rad]; TLsr: scan times [s]; zt:
one (3, k) array per scan of range [m], bearing [rad] in 0..pi with pi/2
straight ahead, tree diameter [m]) and `aa3_gpsx.mat` (Lo_m, La_m [m],
timeGps [ms]), or an `.npz` copy of the same values written by
`write_victoria_park_raw` (jaxslam ships the whole run: `SHIPPED`).

On the uniform grid of `jaxslam.datasets.grid`, starting at the first
odometry sample: the control of a step is the time-weighted mean of the
held (speed, steering) samples over it (at the default dt, the odometry
period, exactly the sample at the step's start); each scan goes to the step
whose grid time is nearest (when two scans share a step the nearer in time
is kept), bearings turned into the vehicle frame (bearing - pi/2, left
positive) and detections beyond `max_range` dropped. Association is unknown
(label -1) and there is no ground truth; GPS is returned as a reference.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxslam.datafile import DataMeta
from jaxslam.datasets.grid import hold_means, nearest_step, pack_slots, scatter_slots
from jaxslam.files import write_npz
from jaxslam.models.motion import Ackermann
from jaxslam.models.sensors import RangeBearing
from jaxslam.types import SimData

WHEELBASE = 2.83
"""L [m]: rear axle to front axle."""
ENCODER_OFFSET = 0.76
"""H [m]: the speed encoder's distance left of the centre line."""
LASER_OFFSET = (3.78, 0.5)
"""(a + L, b) = (0.95 + 2.83, 0.5) [m]: the laser's position (forward, left) from the rear axle's centre."""
DEFAULT_DT = 0.025
"""The odometry period [s] (40 Hz); scans come every 0.213-0.215 s."""
MAX_RANGE = 30.0
"""Detections beyond this range [m] are dropped (as in the classic EKF runs)."""
NOISE = {"sigma_v": 0.5, "sigma_w": math.radians(3.0), "sigma_r": 0.5, "sigma_b": math.radians(1.5)}
"""Hand-set noise standard deviations: speed [m/s], steering [rad], range [m],
bearing [rad]. The same tree in successive scans (dead-reckoned over 0.21 s)
repeats to 0.06 m and 0.25 deg; the sensor values are several times larger
to cover tree centres that move with the viewpoint."""

SHIPPED = Path(__file__).resolve().parents[1] / "data" / "victoria_park.npz"
"""The whole run as an `.npz` of the raw values (see jaxslam/data/README.md)."""

MAT_FILES = ("VictoriaParkSinSincronizar.mat", "aa3_gpsx.mat")


class VictoriaParkRaw(NamedTuple):
    """The recorded values, as in the original files.

    time (N,) [s]; u (2, N): encoder speed [m/s], steering [rad];
    scan_time (S,) [s]; scan_size (S,) int: detections per scan;
    detections (3, D): range [m], bearing [rad] (0..pi, pi/2 ahead), tree
    diameter [m], the scans one after another; gps_time (G,) int [ms];
    gps (G, 2): Lo_m, La_m [m].
    """

    time: np.ndarray
    u: np.ndarray
    scan_time: np.ndarray
    scan_size: np.ndarray
    detections: np.ndarray
    gps_time: np.ndarray
    gps: np.ndarray


class GpsTrack(NamedTuple):
    """GPS fixes within the loaded steps: time (G,) [s, the odometry clock],
    step (G,) int (the step whose grid time is nearest), xy (G, 2) [m]
    (Lo_m, La_m, in the GPS frame, not the vehicle's start frame)."""

    time: np.ndarray
    step: np.ndarray
    xy: np.ndarray


def _check_raw(raw: VictoriaParkRaw, source: str) -> VictoriaParkRaw:
    n, s = raw.time.shape[0], raw.scan_time.shape[0]
    checks = (
        ("time", raw.time.ndim == 1 and n >= 2),
        ("u", raw.u.shape == (2, n)),
        ("scan_time", raw.scan_time.ndim == 1),
        ("scan_size", raw.scan_size.shape == (s,) and np.all(raw.scan_size >= 0)),
        ("detections", raw.detections.shape == (3, int(raw.scan_size.sum()))),
        ("gps_time", raw.gps_time.ndim == 1),
        ("gps", raw.gps.shape == (raw.gps_time.shape[0], 2)),
    )
    for name, ok in checks:
        if not ok:
            raise ValueError(f"{source}: {name} has an unexpected shape or content")
    for name in ("time", "u", "scan_time", "detections", "gps"):
        if not np.all(np.isfinite(getattr(raw, name))):
            raise ValueError(f"{source}: {name} contains NaN or infinite values")
    for name in ("time", "scan_time", "gps_time"):
        if np.any(np.diff(getattr(raw, name)) < 0):
            raise ValueError(f"{source}: {name} is not sorted")
    return raw


def _read_mat(folder: str) -> VictoriaParkRaw:
    from scipy import io

    content = {}
    for name in MAT_FILES:
        path = os.path.join(folder, name)
        if not os.path.isfile(path):
            raise ValueError(f"Victoria Park file {path!r} does not exist")
        try:
            content.update(io.loadmat(path))
        except (ValueError, OSError, TypeError) as err:
            raise ValueError(f"{path!r} is not a readable MATLAB file: {err}") from err
    missing = [k for k in ("time", "u", "TLsr", "zt", "Lo_m", "La_m", "timeGps") if k not in content]
    if missing:
        raise ValueError(f"{folder}: the .mat files lack {', '.join(missing)}")
    scans = [np.asarray(z, float) for z in np.asarray(content["zt"]).ravel()]
    for i, z in enumerate(scans):
        if z.size and (z.ndim != 2 or z.shape[0] != 3):
            raise ValueError(f"{folder}: zt scan {i} has shape {z.shape}, expected (3, k)")
    scans = [z if z.size else np.zeros((3, 0)) for z in scans]
    raw = VictoriaParkRaw(
        time=np.asarray(content["time"], float).ravel(),
        u=np.asarray(content["u"], float),
        scan_time=np.asarray(content["TLsr"], float).ravel(),
        scan_size=np.array([z.shape[1] for z in scans], np.int64),
        detections=np.concatenate(scans, axis=1),
        gps_time=np.asarray(content["timeGps"]).ravel(),
        gps=np.stack([np.asarray(content["Lo_m"], float).ravel(), np.asarray(content["La_m"], float).ravel()], axis=1),
    )
    return _check_raw(raw, folder)


def read_victoria_park_raw(source: str | os.PathLike) -> VictoriaParkRaw:
    """The raw values from a folder with the original `.mat` files or from
    an `.npz` written by `write_victoria_park_raw`."""
    source = os.fspath(source)
    if os.path.isdir(source):
        return _read_mat(source)
    if not os.path.isfile(source):
        raise ValueError(f"Victoria Park source {source!r} is neither a folder nor a file")
    try:
        with np.load(source, allow_pickle=False) as f:
            content = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise ValueError(f"{source!r} is not a readable .npz file: {err}") from err
    missing = [k for k in VictoriaParkRaw._fields if k not in content]
    if missing:
        raise ValueError(f"{source!r} lacks {', '.join(missing)}")
    return _check_raw(VictoriaParkRaw(**{k: content[k] for k in VictoriaParkRaw._fields}), source)


def write_victoria_park_raw(path: str | os.PathLike, raw: VictoriaParkRaw) -> None:
    """Write the raw values to a compressed `.npz` (read back by `read_victoria_park_raw`)."""
    _check_raw(raw, "raw")
    write_npz(path, raw._asdict(), compressed=True)


def load_victoria_park(
    source: str | os.PathLike = SHIPPED, dt: float = DEFAULT_DT, steps: int | None = None, max_range: float = MAX_RANGE
) -> tuple[SimData, DataMeta, GpsTrack]:
    """Load the run onto a uniform grid.

    source: a folder with the `.mat` files or an `.npz` of the raw values
    (default: the shipped copy); dt [s]: grid spacing; steps: keep the first
    `steps` steps; max_range [m]: drop farther detections (math.inf keeps
    all). Returns (SimData with R = 1, controls (1, T, 2) = (speed [m/s],
    steering [rad]), z (1, T, K, 2) = (range [m], bearing [rad], vehicle
    frame), labels -1, initial pose 0, no truth; DataMeta with
    Ackermann(WHEELBASE, ENCODER_OFFSET), RangeBearing(LASER_OFFSET,
    max_range, fov pi/2), `NOISE`, initial_cov 0, and in `extra` the counts
    of kept and dropped scans and detections and "scan_step", the step of
    each raw scan (-1 = dropped); a GpsTrack).
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    if not (isinstance(max_range, (int, float)) and max_range > 0):
        raise ValueError(f"max_range must be a positive number of metres, got {max_range!r}")
    if steps is not None and not (isinstance(steps, (int, np.integer)) and steps >= 1):
        raise ValueError(f"steps must be a positive integer or None, got {steps!r}")
    raw = read_victoria_park_raw(source)
    t0 = float(raw.time[0])
    available = int(math.floor((raw.time[-1] - t0) / dt + 1e-9))
    if available < 1:
        raise ValueError(f"the odometry spans less than one step of {dt} s")
    if steps is not None and steps > available:
        raise ValueError(f"steps={steps} exceeds the {available} steps of {dt} s in the odometry")
    n_steps = available if steps is None else int(steps)
    controls = hold_means(raw.time - t0, raw.u.T, 0.0, dt, n_steps)

    scan_step = nearest_step(raw.scan_time - t0, 0.0, dt, n_steps)
    outside = scan_step < 0
    lag = np.abs(raw.scan_time - t0 - dt * (scan_step + 1))
    order = np.lexsort((lag, scan_step))
    shared = np.zeros(scan_step.size, bool)
    shared[order[1:]] = (scan_step[order[1:]] == scan_step[order[:-1]]) & (scan_step[order[1:]] >= 0)
    scan_step = np.where(shared, -1, scan_step)

    scan_of = np.repeat(np.arange(raw.scan_size.size), raw.scan_size)
    rng, bearing = raw.detections[0], raw.detections[1] - 0.5 * np.pi
    in_kept_scan = scan_step[scan_of] >= 0
    far = in_kept_scan & (rng > max_range)
    det_step = np.where(in_kept_scan & ~far, scan_step[scan_of], -1)
    slot, k = pack_slots(det_step, np.arange(det_step.size), n_steps, None)
    z, valid, label = scatter_slots(det_step, slot, np.stack([rng, bearing], axis=1), np.full(det_step.size, -1), n_steps, k)

    data = SimData(
        controls=controls[None],
        z=z[None],
        valid=valid[None],
        label=label[None],
        initial_pose=np.zeros((1, 3)),
        truth_pose=None,
        landmarks=None,
        dt=float(dt),
    )
    gps_time = raw.gps_time / 1000.0
    gps_step = nearest_step(gps_time - t0, 0.0, dt, n_steps)
    on_grid = gps_step >= 0
    gps = GpsTrack(time=gps_time[on_grid], step=gps_step[on_grid], xy=raw.gps[on_grid])
    extra = {
        "dataset": "Victoria Park (ACFR)",
        "t0": t0,
        "max_range": float(max_range),
        "scans": int(scan_step.size),
        "scans_kept": int(np.sum(scan_step >= 0)),
        "scans_outside_span": int(outside.sum()),
        "scans_sharing_step": int(shared.sum()),
        "detections": int(rng.size),
        "detections_kept": int(np.sum(slot >= 0)),
        "detections_in_dropped_scans": int(np.sum(~in_kept_scan)),
        "beyond_max_range": int(far.sum()),
        "scan_step": [int(s) for s in scan_step],
    }
    motion = Ackermann(wheelbase=WHEELBASE, encoder_offset=ENCODER_OFFSET)
    sensor = RangeBearing(max_range=float(max_range), fov_half_angle=0.5 * math.pi, offset=LASER_OFFSET)
    meta = DataMeta(motion, sensor, dict(NOISE), np.zeros((3, 3)), "victoria_park", extra)
    return data, meta, gps
