"""Named, paper-faithful simulation set-ups (by name: `jaxslam.sim.catalog`).

A `Scenario` (jaxslam.types, whose docstring names the noise parameters)
holds everything needed to simulate runs: models, landmarks, the noise-free
control sequence and the true trajectory it produces (the truth is the same
in every run; the runs differ in control noise, sensor noise, detections and
clutter, as in Bailey's simulators), noise levels and sensor slots."""

from __future__ import annotations

import dataclasses
import math
from importlib import resources

import numpy as np
from jaxtyping import ArrayLike, Float

from jaxslam.linalg import wrap_angle
from jaxslam.models.motion import Bicycle, Unicycle
from jaxslam.models.sensors import RangeBearing
from jaxslam.sim.builders import clutter_slots, integrate
from jaxslam.types import Scenario


def follow_waypoints(
    waypoints: Float[ArrayLike, "W 2"],
    *,
    speed: float,
    dt: float,
    wheelbase: float,
    max_steer: float,
    max_steer_rate: float,
    at_waypoint: float = 1.0,
    loops: int = 1,
    initial_pose: Float[ArrayLike, " 3"] | tuple[float, float, float] = (0.0, 0.0, 0.0),
    max_steps: int = 200_000,
) -> tuple[Float[np.ndarray, "T 2"], Float[np.ndarray, "T 3"]]:
    """Bailey's waypoint follower for the bicycle model.

    At each control step the steering angle G turns toward the bearing of the
    current waypoint, by at most max_steer_rate * dt, clamped to +-max_steer;
    the next waypoint is taken within `at_waypoint` metres; stops after
    `loops` passes through the list. Returns (controls (T, 2) = (V, G), truth (T, 3)).
    """
    wp = np.asarray(waypoints, float)
    x = np.asarray(initial_pose, float)
    g, i, loop = 0.0, 0, 1
    controls, poses = [], []
    for _ in range(max_steps):
        if np.sum((wp[i] - x[:2]) ** 2) < at_waypoint**2:
            i += 1
            if i == len(wp):
                if loop == loops:
                    break
                i, loop = 0, loop + 1
        delta = float(wrap_angle(math.atan2(wp[i, 1] - x[1], wp[i, 0] - x[0]) - x[2] - g))
        delta = float(np.clip(delta, -max_steer_rate * dt, max_steer_rate * dt))
        g = float(np.clip(g + delta, -max_steer, max_steer))
        a = x[2] + g
        x = x + np.array([speed * dt * math.cos(a), speed * dt * math.sin(a), speed * dt * math.sin(g) / wheelbase])
        controls.append((speed, g))
        poses.append(x.copy())
    else:
        raise ValueError(f"waypoint follower did not finish within {max_steps} steps")
    return np.array(controls), np.array(poses)


def bench(steps: int = 1000, num_landmarks: int = 20) -> Scenario:
    """`bench`: the benchmark circuit of jaxslam.

    Landmarks on two rings around (0, 20) m: ceil(L/2) at radius 15 m at angles
    2 pi k / n1, the rest at radius 25 m at angles 2 pi k / n2 + pi / n2 (L = 20:
    10 and 10). The robot starts at (0, 0, 0) with v = 2 m/s and w = 0.1 rad/s
    (a circle of radius 20 m), dt = 0.1 s; range-bearing sensor with a 360 deg
    field of view and 10 m maximum range, at most K = 8 observations per step
    (nearest first); sigma_r = 0.1 m, sigma_b = 1 deg; control noise
    sigma_v = 0.1 m/s, sigma_w = 1 deg/s; initial pose known exactly; 1000 steps.
    """
    if num_landmarks < 2:
        raise ValueError("bench needs at least 2 landmarks")
    n1 = (num_landmarks + 1) // 2
    n2 = num_landmarks - n1
    a1 = 2 * np.pi * np.arange(n1) / n1
    a2 = 2 * np.pi * np.arange(n2) / n2 + np.pi / n2
    centre = np.array([0.0, 20.0])
    lms = np.concatenate([centre + 15.0 * np.stack([np.cos(a1), np.sin(a1)], 1), centre + 25.0 * np.stack([np.cos(a2), np.sin(a2)], 1)])
    dt = 0.1
    motion = Unicycle(exact=True)
    controls = np.tile([2.0, 0.1], (steps, 1))
    x0 = np.zeros(3)
    return Scenario(
        name="bench",
        motion=motion,
        sensor=RangeBearing(max_range=10.0),
        landmarks=lms,
        controls=controls,
        truth_pose=integrate(motion, x0, controls, dt),
        initial_pose=x0,
        initial_cov=np.zeros((3, 3)),
        dt=dt,
        sigma_v=0.1,
        sigma_w=math.radians(1.0),
        sigma_r=0.1,
        sigma_b=math.radians(1.0),
        max_obs=8,
    )


def huang_circle(steps: int = 2500, seed: int = 0) -> Scenario:
    """`huang_circle`: the simulation of the FEJ-EKF studies (G. Huang, A. Mourikis,
    S. Roumeliotis, "Analysis and improvement of the consistency of extended
    Kalman filter based SLAM", ICRA 2008; "Observability-based rules for
    designing consistent EKF SLAM estimators", IJRR 29(5), 2010).

    dt = 1 s; v = 0.25 m/s, w = 0.025 rad/s (a circle of radius 10 m centred at
    (0, 10), robot from (0, 0, 0)); 20 landmarks placed uniformly at random
    (numpy seed `seed`) at a distance of 0.5-5 m inside or outside the circle;
    range-bearing sensing over 0.5-5 m, 360 deg; odometry noise sigma = 0.05 v
    with sigma_v = sigma / sqrt(2) = 8.84 mm/s and sigma_w = 2 sqrt(2) sigma =
    0.0354 rad/s; measurement noise sigma_r = 0.1 m, sigma_b = 2 deg (chosen
    here; the published values are not restated). The bearing std sets how far
    a landmark's first estimate lies from the truth, and FEJ keeps its
    Jacobians there for good: at 5 deg its innovations outgrow their predicted
    covariance (ANIS/dof about 7 over 500 steps) while at 1-3 deg it behaves as
    the papers report. Initial pose known exactly; 2500 steps. Every visible
    landmark is observed (K = 20).
    """
    rng = np.random.default_rng(seed)
    v, w, dt = 0.25, 0.025, 1.0
    offset = rng.uniform(0.5, 5.0, 20) * rng.choice([-1.0, 1.0], 20)
    angle = rng.uniform(0, 2 * np.pi, 20)
    radius = v / w + offset
    lms = np.array([0.0, v / w]) + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    sigma = 0.05 * v
    motion = Unicycle(exact=True)
    controls = np.tile([v, w], (steps, 1))
    x0 = np.zeros(3)
    return Scenario(
        name="huang_circle",
        motion=motion,
        sensor=RangeBearing(min_range=0.5, max_range=5.0),
        landmarks=lms,
        controls=controls,
        truth_pose=integrate(motion, x0, controls, dt),
        initial_pose=x0,
        initial_cov=np.zeros((3, 3)),
        dt=dt,
        sigma_v=sigma / math.sqrt(2.0),
        sigma_w=2.0 * math.sqrt(2.0) * sigma,
        sigma_r=0.1,
        sigma_b=math.radians(2.0),
        max_obs=20,
        truncate_nearest=False,
    )


def _read_csv(name: str) -> np.ndarray:
    text = resources.files("jaxslam.data").joinpath(name).read_text()
    return np.loadtxt(text.splitlines(), delimiter=",", skiprows=1)


def webmap(loops: int = 1, steps: int | None = None, detection_prob: float = 1.0, clutter_rate: float = 0.0) -> Scenario:
    """`webmap`: the demo world of Tim Bailey's ekfslam/fastslam simulators
    (35 landmarks, 17 waypoints; `jaxslam/data/webmap_*.csv`) with his
    configuration (configfile.m): bicycle vehicle, V = 3 m/s, wheelbase 4 m,
    max steer 30 deg, steer rate 20 deg/s, controls every 0.025 s, observations
    every 0.2 s (8 control steps), range-bearing sensor with 30 m maximum range
    and 360 deg field of view, sigma_V = 0.3 m/s, sigma_G = 3 deg (steering;
    stored as sigma_v, sigma_w), sigma_r = 0.1 m, sigma_b = 1 deg, waypoints
    switched within 1 m, one loop; initial pose (0, 0, 0) known exactly. Every
    visible landmark is observed (K holds the most ever visible) unless
    detection_prob < 1; clutter_rate: Poisson clutter points per scan, uniform
    in range-bearing over the field of view. Unknown association uses Bailey's
    gates (pair below 4.0, new landmark above 25.0).
    """
    dt, wheelbase = 0.025, 4.0
    controls, truth = follow_waypoints(
        _read_csv("webmap_waypoints.csv"),
        speed=3.0,
        dt=dt,
        wheelbase=wheelbase,
        max_steer=math.radians(30.0),
        max_steer_rate=math.radians(20.0),
        loops=loops,
    )
    lms = _read_csv("webmap_landmarks.csv")
    sensor = RangeBearing(max_range=30.0)
    visible = np.linalg.norm(truth[7::8, None, :2] - lms[None], axis=-1) <= sensor.max_range
    scenario = Scenario(
        name="webmap",
        motion=Bicycle(wheelbase=wheelbase),
        sensor=sensor,
        landmarks=lms,
        controls=controls,
        truth_pose=truth,
        initial_pose=np.zeros(3),
        initial_cov=np.zeros((3, 3)),
        dt=dt,
        sigma_v=0.3,
        sigma_w=math.radians(3.0),
        sigma_r=0.1,
        sigma_b=math.radians(1.0),
        max_obs=int(visible.sum(1).max()) + clutter_slots(clutter_rate),
        obs_every=8,
        truncate_nearest=False,
        detection_prob=detection_prob,
        clutter_rate=clutter_rate,
        gates=(4.0, 25.0),
    )
    return scenario.truncated(steps)


def webmap_clutter(loops: int = 1, steps: int | None = None) -> Scenario:
    """`webmap_clutter`: `webmap` with missed detections and clutter, the
    data-association stress test: P_D = 0.9 per visible landmark and scan, and
    Poisson clutter with a mean of 5 points per scan, uniform over 0-30 m and
    360 deg (about 0.8 points per 100 m^2 near the vehicle); all else as `webmap`.
    """
    return dataclasses.replace(webmap(loops, steps, detection_prob=0.9, clutter_rate=5.0), name="webmap_clutter")
