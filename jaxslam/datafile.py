"""The `.npz` data interchange format of jaxslam (written by `jaxslam simulate`,
by the data-set loaders, read by `jaxslam run`).

Arrays (R runs, T steps, K slots, L landmarks):
  controls (R, T, m), z (R, T, K, 2), valid (R, T, K) bool, label (R, T, K) int
  (true landmark index, -1 for clutter or unknown), initial_pose (R, 3), dt ();
  where known: truth_pose (R, T, 3), landmarks (R, L, 2).
Step t applies controls[:, t] and then observes z[:, t] at truth_pose[:, t].
Metadata: motion_model and sensor_model (names) with motion_params and
sensor_params (JSON objects), the noise standard deviations sigma_v,
sigma_w, sigma_r, sigma_b, initial_cov (3, 3), and scenario (a name).
"""

from __future__ import annotations

import json
import os
import zipfile
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from jaxslam.files import write_npz
from jaxslam.models.motion import MotionModel, make_motion_model
from jaxslam.models.sensors import SensorModel, make_sensor_model
from jaxslam.types import SimData
from jaxslam.validation import as_finite_array, check_covariance, check_positive_number, where_first

NOISE_NAMES = ("sigma_v", "sigma_w", "sigma_r", "sigma_b")
RUN_STEP_SLOT = ("run", "step", "slot")
"""Names of the leading axes of the per-scan arrays, for error messages."""
REQUIRED = ("controls", "z", "valid", "label", "initial_pose", "dt", "motion_model", "motion_params", "sensor_model", "sensor_params")


@dataclass
class DataMeta:
    """What a data file says about how it was made."""

    motion: MotionModel
    sensor: SensorModel
    noise: dict[str, float]
    initial_cov: np.ndarray
    scenario: str = "data"
    extra: dict = field(default_factory=dict)


def save_data(path: str | os.PathLike, data: SimData, meta: DataMeta) -> None:
    """Write `data` and `meta` to an `.npz` file (atomically: a temporary file is renamed)."""
    validate_data(data)
    check_noise({name: meta.noise[name] for name in NOISE_NAMES})
    arrays = {
        "controls": data.controls,
        "z": data.z,
        "valid": data.valid.astype(bool),
        "label": data.label.astype(np.int32),
        "initial_pose": data.initial_pose,
        "dt": np.float64(data.dt),
        "initial_cov": np.asarray(meta.initial_cov, float),
        "scenario": np.str_(meta.scenario),
        "extra": np.str_(json.dumps(meta.extra)),
    }
    if data.truth_pose is not None:
        arrays["truth_pose"] = data.truth_pose
    if data.landmarks is not None:
        arrays["landmarks"] = data.landmarks
    motion, sensor = meta.motion.to_dict(), meta.sensor.to_dict()
    arrays["motion_model"] = np.str_(motion.pop("motion_model"))
    arrays["motion_params"] = np.str_(json.dumps(motion))
    arrays["sensor_model"] = np.str_(sensor.pop("sensor_model"))
    arrays["sensor_params"] = np.str_(json.dumps(sensor))
    for name in NOISE_NAMES:
        arrays[name] = np.float64(meta.noise[name])
    write_npz(path, arrays, compressed=True)


def load_data(path: str | os.PathLike) -> tuple[SimData, DataMeta]:
    """Read and validate a data file; every problem is a ValueError naming it."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"data file {path!r} does not exist")
    try:
        with np.load(path, allow_pickle=False) as f:
            content = {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise ValueError(f"{path!r} is not a readable .npz data file: {err}") from err
    missing = [k for k in REQUIRED if k not in content]
    if missing:
        raise ValueError(f"data file {path!r} is missing {', '.join(missing)}")
    try:
        motion = make_motion_model(str(content["motion_model"]), **json.loads(str(content["motion_params"])))
        sensor = make_sensor_model(str(content["sensor_model"]), **json.loads(str(content["sensor_params"])))
        extra = json.loads(str(content["extra"])) if "extra" in content else {}
    except json.JSONDecodeError as err:
        raise ValueError(f"data file {path!r} has malformed model parameters: {err}") from err
    noise = {k: float(content[k]) for k in NOISE_NAMES if k in content}
    check_noise(noise, path)
    initial_cov = content.get("initial_cov", np.zeros((3, 3)))
    data = SimData(
        controls=content["controls"],
        z=content["z"],
        valid=content["valid"],
        label=content["label"],
        initial_pose=content["initial_pose"],
        truth_pose=content.get("truth_pose"),
        landmarks=content.get("landmarks"),
        dt=float(content["dt"]),
    )
    validate_data(data, source=path)
    data = data._replace(z=np.where(data.valid[..., None], data.z, 0.0))
    check_covariance(f"{path}: initial_cov", initial_cov, dim=3, allow_semidefinite=True)
    scenario = str(content["scenario"]) if "scenario" in content else os.path.basename(path)
    return data, DataMeta(motion, sensor, noise, initial_cov, scenario, extra)


def _runs_and_steps(source: str, arrays: dict) -> tuple[int, int]:
    """(R, T), the leading axes that most of `arrays` (name -> array (R, T, ...)) agree
    on; ValueError naming the first array that differs."""
    lead = {name: np.shape(a)[:2] for name, a in arrays.items()}
    (r, t), _ = Counter(lead.values()).most_common(1)[0]
    for name, shape in lead.items():
        if shape != (r, t):
            agree = ", ".join(n for n, s in lead.items() if s == (r, t))
            raise ValueError(f"{source}: {name} has shape {np.shape(arrays[name])}, but {agree} have {r} runs x {t} steps")
    return r, t


def check_noise(noise: dict, source: str = "data") -> None:
    """Every noise standard deviation given (sigma_v, ...) must be a finite positive number."""
    for name, value in noise.items():
        check_positive_number(f"{source}: {name}", float(value))


def validate_data(data: SimData, source: str = "data") -> None:
    """Check shapes, types and finiteness of a `SimData` (ValueError on any problem,
    naming the array and, for bad values, the first run, step and slot)."""
    steps = {"controls": data.controls, "z": data.z, "valid": data.valid, "label": data.label}
    if data.truth_pose is not None:
        steps["truth_pose"] = data.truth_pose
    r, t = _runs_and_steps(source, steps)
    as_finite_array(f"{source}: controls", data.controls, ndim=3, axes=RUN_STEP_SLOT[:2])
    z = np.asarray(data.z)
    if z.ndim != 4 or z.shape[3] != 2:
        raise ValueError(f"{source}: z must have shape ({r}, {t}, K, 2), got {z.shape}")
    k = z.shape[2]
    valid = np.asarray(data.valid)
    label = np.asarray(data.label)
    if valid.shape != (r, t, k):
        raise ValueError(f"{source}: valid must have shape ({r}, {t}, {k}), got {valid.shape}")
    if valid.dtype != bool:
        raise ValueError(f"{source}: valid must be boolean, got {valid.dtype}")
    if label.shape != (r, t, k) or label.dtype.kind not in "iu":
        raise ValueError(f"{source}: label must be an integer array of shape ({r}, {t}, {k}), got {label.dtype} {label.shape}")
    bad = valid & ~np.all(np.isfinite(z), axis=-1)
    if np.any(bad):
        raise ValueError(f"{source}: z is NaN or infinite in {int(bad.sum())} valid slots (first at {where_first(bad, RUN_STEP_SLOT)})")
    bad = valid & (label < -1)
    if np.any(bad):
        raise ValueError(f"{source}: labels must be >= -1 (-1 = clutter/unknown), got {label[bad][0]} at {where_first(bad, RUN_STEP_SLOT)}")
    lab = np.sort(np.where(valid, label, -1), axis=-1)
    repeated = (lab[..., 1:] == lab[..., :-1]) & (lab[..., 1:] >= 0)
    if np.any(repeated):
        run, step, slot = np.argwhere(repeated)[0]
        raise ValueError(f"{source}: landmark label {lab[run, step, slot + 1]} appears twice in the scan of run {run}, step {step}")
    as_finite_array(f"{source}: initial_pose", data.initial_pose, shape=(r, 3), axes=RUN_STEP_SLOT[:1])
    if not (np.isfinite(data.dt) and data.dt > 0):
        raise ValueError(f"{source}: dt must be a positive number, got {data.dt}")
    if data.truth_pose is not None:
        as_finite_array(f"{source}: truth_pose", data.truth_pose, shape=(r, t, 3), axes=RUN_STEP_SLOT[:2])
    if data.landmarks is not None:
        lms = as_finite_array(f"{source}: landmarks", data.landmarks, shape=(r, None, 2), axes=("run", "landmark"))
        bad = valid & (label >= lms.shape[1])
        if np.any(bad):
            raise ValueError(f"{source}: labels exceed the {lms.shape[1]} landmarks in the file (first at {where_first(bad, RUN_STEP_SLOT)})")
