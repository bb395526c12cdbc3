"""Cluttered scenarios for RFS-SLAM: missed detections and Poisson clutter.

- `clutter_carpark`: a radar in a car park, after the experiment of the
  RFS-SLAM tutorial (Adams, Vo, Mahler, Mullane, "SLAM gets a PHD", Sec. VIII-IX);
- `phdslam3`: the synthetic set published with PHD-SLAM 3.0 (Kaltiokallio et
  al., IEEE T-RO 40, 2024), read from `jaxslam/data/phdslam3.npz`.

Both keep every visible landmark and the clutter tail in the K slots
(truncate_nearest=False; K from `slots_needed`).
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources

import numpy as np

from jaxslam.models.motion import Unicycle
from jaxslam.models.sensors import RangeBearing
from jaxslam.sim.builders import integrate, slots_needed
from jaxslam.types import Scenario

PHDSLAM3_FILE = "phdslam3.npz"
"""Package data: `landmarks` (160, 2) [m], `truth_pose` (4000, 3) [m, m, rad] and
`controls` (4000, 2) [m/s, rad/s], the published arrays unchanged."""


def _check_clutter(clutter_rate, detection_prob) -> tuple[float, float]:
    rate, pd = float(clutter_rate), float(detection_prob)
    if not (math.isfinite(rate) and rate >= 0.0):
        raise ValueError(f"clutter_rate must be a finite number >= 0 (mean clutter points per scan), got {clutter_rate!r}")
    if not 0.0 < pd <= 1.0:
        raise ValueError(f"detection_prob must lie in (0, 1], got {detection_prob!r}")
    return rate, pd


def _with_slots(scenario: Scenario, steps: int | None) -> Scenario:
    """The scenario with K = slots_needed over its whole run, then cut to `steps`."""
    return dataclasses.replace(scenario, max_obs=slots_needed(scenario)).truncated(steps)


def carpark_landmarks() -> np.ndarray:
    """The car park's landmarks (53, 2) [m]: rows of posts 6 m apart.

    Outer rows at y = -27 and 27 m, x = -36, -30, ..., 36 (13 each); inner rows
    at y = -12, 0 and 12 m, x = -24, -18, ..., 24 (9 each).
    """
    outer = [(x, y) for y in (-27.0, 27.0) for x in np.arange(-36.0, 36.1, 6.0)]
    inner = [(x, y) for y in (-12.0, 0.0, 12.0) for x in np.arange(-24.0, 24.1, 6.0)]
    return np.array(outer + inner)


def carpark_loop_controls(speed: float, dt: float, loops: int) -> tuple[np.ndarray, np.ndarray]:
    """Controls (T, 2) = (v, w) of the car park loop and its start pose (3,).

    Per loop: 360 steps straight (+x), 50 steps turning left at w = (pi/2) / (50 dt),
    200 straight, 50 turning, 360 straight, 50 turning, 200 straight, 50 turning:
    a rounded rectangle of 360 v dt by 200 v dt straights with corner radius
    v / w, centred at the origin and closed after each loop.
    """
    turn_steps = 50
    w = 0.5 * math.pi / (turn_steps * dt)
    radius = speed / w
    segments = [(360, 0.0), (turn_steps, w), (200, 0.0), (turn_steps, w)] * 2
    turn_rates = np.concatenate([np.full(n, rate) for n, rate in segments] * loops)
    controls = np.stack([np.full_like(turn_rates, speed), turn_rates], axis=1)
    start = np.array([-180.0 * speed * dt, -100.0 * speed * dt - radius, 0.0])
    return controls, start


def clutter_carpark(steps: int | None = None, clutter_rate: float = 5.0, detection_prob: float = 0.8, loops: int = 1) -> Scenario:
    """`clutter_carpark`: a radar-equipped vehicle driving loops of a car park.

    After the RFS-SLAM tutorial's car-park experiment (360 deg FMCW radar,
    30 m maximum range, vehicle at about 1.5 m/s, radar scans at 2.5 Hz, many
    false alarms). Unicycle (exact arc) at v = 1.5 m/s with controls every
    dt = 0.1 s and a radar scan every 4 steps (2.5 Hz); one loop is a rounded
    rectangle with 54 m and 30 m straights and 4.77 m corner radius
    (w = pi/10 rad/s in the corners), 198 m, 1320 steps (330 scans), started
    at (-27, -19.77, 0) heading +x and driven counter-clockwise `loops` times
    (`carpark_loop_controls`); 53 landmarks in five rows (`carpark_landmarks`).
    Range-bearing sensor with 30 m maximum range and 360 deg field of view,
    detection probability `detection_prob` (0.8), Poisson clutter with mean
    `clutter_rate` (5) points per scan uniform in range and bearing over the
    field of view (sweep it over 0..20). Noise (chosen here): sigma_v = 0.15 m/s,
    sigma_w = 2 deg/s, sigma_r = 0.25 m (the radar's range resolution),
    sigma_b = 1 deg; initial pose known exactly. K holds every visible
    landmark plus the clutter tail.
    """
    rate, pd = _check_clutter(clutter_rate, detection_prob)
    if int(loops) != loops or loops < 1:
        raise ValueError(f"loops must be a positive integer, got {loops!r}")
    dt = 0.1
    motion = Unicycle(exact=True)
    controls, x0 = carpark_loop_controls(speed=1.5, dt=dt, loops=int(loops))
    scenario = Scenario(
        name="clutter_carpark",
        motion=motion,
        sensor=RangeBearing(max_range=30.0),
        landmarks=carpark_landmarks(),
        controls=controls,
        truth_pose=integrate(motion, x0, controls, dt),
        initial_pose=x0,
        initial_cov=np.zeros((3, 3)),
        dt=dt,
        sigma_v=0.15,
        sigma_w=math.radians(2.0),
        sigma_r=0.25,
        sigma_b=math.radians(1.0),
        max_obs=1,
        obs_every=4,
        truncate_nearest=False,
        detection_prob=pd,
        clutter_rate=rate,
    )
    return _with_slots(scenario, steps)


def load_phdslam3() -> dict[str, np.ndarray]:
    """The published PHD-SLAM 3.0 arrays from the package (see `PHDSLAM3_FILE`)."""
    with resources.files("jaxslam.data").joinpath(PHDSLAM3_FILE).open("rb") as f, np.load(f, allow_pickle=False) as data:
        return {k: np.array(data[k]) for k in ("landmarks", "truth_pose", "controls")}


def phdslam3(steps: int | None = None, initial_scan: bool = False) -> Scenario:
    """`phdslam3`: the synthetic set-up of PHD-SLAM 3.0 (O. Kaltiokallio,
    R. Hostettler, Y. Ge, H. Kim, J. Talvitie, H. Wymeersch, M. Valkama, "A
    Multihypotheses Importance Density for SLAM in Cluttered Scenarios", IEEE
    T-RO 40, 2024), from `jaxslam/data/phdslam3.npz`.

    160 landmarks over about 900 m x 900 m; dt = 1 s; turn-rate motion model
    (Unicycle, exact arc: x+ = x + v/w (sin(th + w dt) - sin th), ...); range-
    bearing sensor with 150 m maximum range and +-90 deg field of view;
    detection probability 0.95; Poisson clutter with mean 5 per scan uniform
    in range and bearing over the field of view; Qu = diag(0.8^2, (0.5 deg)^2)
    (sigma_v = 0.8 m/s, sigma_w = 0.5 deg/s), R = diag(0.8^2, (0.3 deg)^2)
    (sigma_r = 0.8 m, sigma_b = 0.3 deg).

    The published trajectory's first entry is the pose at t = 0 (300, 400,
    -5 deg), taken as the initial pose, known exactly; entry t >= 1 follows
    from entry t - 1 by control t, so the first published control is unused
    and the scenario has 3999 steps: controls[t] = published control t + 1,
    truth_pose[t] = published pose t + 1 (heading unwrapped). The published
    poses follow the first-order form x+ = x + v dt cos th (to 1e-13 m), not
    the turn-rate arc: one arc step differs from them by at most 9 mm and
    integrating the published controls with the arc drifts up to 1.0 m over
    the run, so the published trajectory is the truth here (as the published
    measurements were made from it). The published single measurement
    realisation is not used; each run draws new control noise, detections
    and clutter.

    With `initial_scan` the scenario has a first step for the scan at t = 0
    (PHD-SLAM 3.0 filters one there, from the exact initial pose): its
    control is zero and its pose is the initial pose, so 4000 steps; a
    filter built with `initial_scan` (`jaxslam.filters.rbphd`) takes that
    scan without applying the step's control, others apply the zero control
    with its noise.
    """
    data = load_phdslam3()
    published = data["truth_pose"]
    first = 0 if initial_scan else 1
    truth = np.concatenate([published[first:, :2], np.unwrap(published[:, 2])[first:, None]], axis=1)
    controls = data["controls"][1:]
    if initial_scan:
        controls = np.concatenate([np.zeros((1, controls.shape[1])), controls])
    scenario = Scenario(
        name="phdslam3",
        motion=Unicycle(exact=True),
        sensor=RangeBearing(max_range=150.0, fov_half_angle=0.5 * math.pi),
        landmarks=data["landmarks"],
        controls=controls,
        truth_pose=truth,
        initial_pose=published[0].copy(),
        initial_cov=np.zeros((3, 3)),
        dt=1.0,
        sigma_v=0.8,
        sigma_w=math.radians(0.5),
        sigma_r=0.8,
        sigma_b=math.radians(0.3),
        max_obs=1,
        truncate_nearest=False,
        detection_prob=0.95,
        clutter_rate=5.0,
    )
    return _with_slots(scenario, steps)
