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

from jaxslam.models.motion import Bicycle, Unicycle
from jaxslam.models.sensors import RangeBearing, RelativePosition
from jaxslam.sim.builders import clutter_slots, integrate, slots_needed
from jaxslam.types import Scenario


def _wrap(a: float) -> float:
    """`jaxslam.linalg.wrap_angle` of one Python float, in float64 (no array dispatch per step)."""
    return a - 2.0 * math.pi * math.ceil((a - math.pi) / (2.0 * math.pi))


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
        delta = _wrap(math.atan2(wp[i, 1] - x[1], wp[i, 0] - x[0]) - x[2] - g)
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


def rounded_square_controls(side: float, speed: float, turn_rate: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Controls (T, 2) = (v, w) of one counter-clockwise lap of a rounded square, and its start pose (3,).

    The lap starts in the middle of the bottom-left corner arc (heading -45 deg) and ends there:
    half a quarter turn, then four times a straight and a quarter turn, then the other half of the
    first. Corners are quarter circles of radius speed / turn_rate turned at `turn_rate` [rad/s]
    (`dt` must make a quarter turn a whole number of steps, (pi / 2) / (turn_rate dt)); the
    straights are the whole number of steps nearest to side - 2 radius [m], side being the
    square's outer width [m], whose bottom-left corner is the origin of the returned pose.
    """
    radius = speed / turn_rate
    turn = 0.5 * math.pi / (turn_rate * dt)
    if abs(turn - round(turn)) > 1e-9 or round(turn) % 2:
        raise ValueError(f"a quarter turn must take an even whole number of steps, got {turn:.6f}")
    turn, straight = int(round(turn)), int(round((side - 2.0 * radius) / (speed * dt)))
    if straight < 0:
        raise ValueError(f"the square ({side} m) is narrower than two corner radii ({2 * radius} m)")
    rates = [turn_rate] * (turn // 2) + ([0.0] * straight + [turn_rate] * turn) * 3 + [0.0] * straight + [turn_rate] * (turn // 2)
    controls = np.stack([np.full(len(rates), speed), np.array(rates)], axis=1)
    corner = radius * (1.0 - math.sqrt(0.5))
    return controls, np.array([corner, corner, -0.25 * math.pi])


DSLAM_GRID_SPEED = 2.0
"""Robot speed of `dslam_grid` [m/s] (chosen: the paper's value is illegible in the OCR text)."""


def dslam_grid(rows: int = 14, loops: int = 1) -> Scenario:
    """`dslam_grid`: the simulation of D-SLAM (Z. Wang, S. Huang, G. Dissanayake, "D-SLAM:
    decoupled localization and mapping", Sec. VI).

    From the paper: 196 point features on a 14 x 14 grid with 3 m between neighbours (x, y in
    0..39 m); the robot starts near the bottom-left corner, follows a circular-type trajectory
    and returns near its start; turn rate 0.2 rad/s; range-bearing sensor with a 180 deg field of
    view (+-90 deg) and 6 m maximum range.

    Chosen here (illegible or not given in the paper): speed 2 m/s (the OCR reads "20" followed
    by garbage, taken as 2.0 m/s with the decimal point lost: 20 m/s would cross the 45 m square in
    2 s, and at 0.2 m/s the 0.2 rad/s turns would have a 1 m radius, sharp corners rather than a
    circular path; at 2 m/s the turns have a 10 m radius). Trajectory: one counter-clockwise lap
    of a rounded square (`rounded_square_controls`) whose straights run 4.5 m inside the outer
    rows and columns, midway between the first and second row (so no feature lies on the path),
    with 10 m corner arcs turned at exactly 0.2 rad/s; it starts and ends in the middle of the
    bottom-left arc at (7.43, 7.43) m heading -45 deg and closes the loop over the first features
    seen. Unicycle (exact arc) with dt = pi / 16 s = 0.196 s, so that a quarter turn is 40 steps;
    straights of 25 steps (9.8 m); 260 steps (51 s, 102 m) a lap, `loops` laps; a scan at every
    step (5.1 Hz). About 136 features are seen in a lap: with 6 m range the centre of the grid
    stays out of view. (The paper's information matrix has 18841 = 137^2 entries, i.e. 70 mapped
    features, 2 x 70 - 3 = 137: its trajectory saw fewer; the trajectory here is the
    circular-type lap that keeps to the grid's outer rings with its 10 m turns.) Noise (the
    paper gives none): sigma_v = 0.1 m/s, sigma_w = 1 deg/s, sigma_r = 0.1 m, sigma_b = 1 deg.
    Initial pose known exactly. K holds every visible feature. rows: the grid is rows x rows
    (at least 11, so that the corners fit), 3 m apart.
    """
    if int(rows) != rows or rows < 11:
        raise ValueError(f"rows must be an integer of at least 11 (the 10 m turns need a 30 m grid), got {rows!r}")
    if int(loops) != loops or loops < 1:
        raise ValueError(f"loops must be a positive integer, got {loops!r}")
    spacing, inset, turn_rate, dt = 3.0, 4.5, 0.2, math.pi / 16.0
    coords = spacing * np.arange(int(rows))
    landmarks = np.array([(x, y) for y in coords for x in coords])
    lap, start = rounded_square_controls(coords[-1] - 2.0 * inset, DSLAM_GRID_SPEED, turn_rate, dt)
    controls = np.tile(lap, (int(loops), 1))
    x0 = start + np.array([inset, inset, 0.0])
    motion = Unicycle(exact=True)
    sensor = RangeBearing(max_range=6.0, fov_half_angle=0.5 * math.pi)
    scenario = Scenario(
        name="dslam_grid",
        motion=motion,
        sensor=sensor,
        landmarks=landmarks,
        controls=controls,
        truth_pose=integrate(motion, x0, controls, dt),
        initial_pose=x0,
        initial_cov=np.zeros((3, 3)),
        dt=dt,
        sigma_v=0.1,
        sigma_w=math.radians(1.0),
        sigma_r=0.1,
        sigma_b=math.radians(1.0),
        max_obs=1,
        truncate_nearest=False,
    )
    return dataclasses.replace(scenario, max_obs=slots_needed(scenario))


def random_motion_in_box(
    width: float, height: float, steps: int, dt: float, *, speeds: tuple[float, float], max_turn_rate: float, segment: tuple[float, float], margin: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Controls (T, 2) = (v [m/s], w [rad/s]) of a robot moving at random inside the box
    0 <= x <= width, 0 <= y <= height [m], and its start pose (3,): the centre, heading 0.

    Euler unicycle (x' = x + v dt cos th, th' = th + w dt). The motion is a sequence of segments,
    each lasting a duration uniform in `segment` [s] with a speed uniform in `speeds` [m/s] and a
    turn rate uniform in +-max_turn_rate [rad/s] (NumPy generator `seed`); where the next position
    would come within `margin` [m] of a wall, the robot instead turns toward the box's centre at
    max_turn_rate, moving on at the lower speed when it heads within 45 deg of the centre and that
    keeps it `margin` clear, else turning in place; so it never comes within `margin` of a wall.
    """
    rng = np.random.default_rng(seed)
    x = np.array([0.5 * width, 0.5 * height, 0.0])
    centre = x[:2].copy()

    def clear(u):
        ahead = x[:2] + u[0] * dt * np.array([math.cos(x[2]), math.sin(x[2])])
        return margin <= ahead[0] <= width - margin and margin <= ahead[1] <= height - margin

    controls, left, v, w = [], 0.0, 0.0, 0.0
    for _ in range(steps):
        if left <= 0.0:
            left, v, w = rng.uniform(*segment), rng.uniform(*speeds), rng.uniform(-max_turn_rate, max_turn_rate)
        u = (v, w)
        if not clear(u):
            toward = _wrap(math.atan2(centre[1] - x[1], centre[0] - x[0]) - x[2])
            u = (speeds[0] if abs(toward) < 0.25 * math.pi else 0.0, math.copysign(max_turn_rate, toward))
            u = u if clear(u) else (0.0, u[1])
        x = x + np.array([u[0] * dt * math.cos(x[2]), u[0] * dt * math.sin(x[2]), u[1] * dt])
        controls.append(u)
        left -= dt
    return np.array(controls), np.array([0.5 * width, 0.5 * height, 0.0])


def _dualmap_scenario(name: str, landmarks: np.ndarray, width: float, height: float, steps: int, seed: int, detection_prob: float) -> Scenario:
    """The set-up the dual-map scenarios share (their docstrings give the numbers)."""
    dt = 0.1
    controls, x0 = random_motion_in_box(width, height, steps, dt, speeds=(0.1, 0.3), max_turn_rate=0.5, segment=(1.0, 4.0), margin=0.5, seed=seed)
    motion = Unicycle(exact=False)
    truth = integrate(motion, x0, controls, dt)
    if not (np.all(truth[:, :2] >= 0.0) and np.all(truth[:, :2] <= [width, height])):
        raise ValueError(f"the random motion of {name} left its {width} x {height} m area")
    return Scenario(
        name=name,
        motion=motion,
        sensor=RelativePosition(frame="robot"),
        landmarks=landmarks,
        controls=controls,
        truth_pose=truth,
        initial_pose=x0,
        initial_cov=np.zeros((3, 3)),
        dt=dt,
        sigma_v=0.01,
        sigma_w=5e-3,
        sigma_r=0.15,
        sigma_b=0.15,
        max_obs=len(landmarks),
        truncate_nearest=False,
        detection_prob=detection_prob,
    )


def dualmap_square(steps: int = 1000, seed: int = 0) -> Scenario:
    """`dualmap_square`: the simulation of Fig. 1 of A. Mourikis and S. Roumeliotis, the
    analytic upper bounds on SLAM covariance (the dual-map filter against EKF-SLAM).

    From the paper: a robot moving at random in a square area of side 4 m observes four landmarks
    placed at random in the area, with direct relative-position measurements; Fig. 1 shows the
    first 100 s. Chosen here (the paper gives no other number for Fig. 1): the landmarks uniform in
    [0, 4] x [0, 4] m (NumPy generator `seed`), redrawn until every two are at least 1 m apart; the
    motion of `random_motion_in_box` from the centre (2, 2) m, heading 0: segments of 1-4 s at
    0.1-0.3 m/s turning at up to 0.5 rad/s, 0.5 m clear of the walls (generator `seed` + 1); Euler
    unicycle, the model of the paper's Eqs. 1-3; dt = 0.1 s, 1000 steps (100 s), a scan at every
    step; the noise of the paper's experiment (`dualmap_pioneer`): sigma_v = 0.01 m/s,
    sigma_w = 5e-3 rad/s, robot-frame relative positions with sigma_r = sigma_b = 0.15 m on x and
    y (R = 0.0225 I m^2); every landmark seen at every step (unlimited range, 360 deg; K = 4);
    initial pose known exactly.
    """
    rng = np.random.default_rng(seed)
    while True:
        landmarks = rng.uniform(0.0, 4.0, (4, 2))
        gaps = np.linalg.norm(landmarks[:, None] - landmarks[None], axis=-1)[np.triu_indices(4, 1)]
        if gaps.min() >= 1.0:
            break
    return _dualmap_scenario("dualmap_square", landmarks, 4.0, 4.0, steps, seed + 1, 1.0)


def dualmap_pioneer(steps: int = 3000, seed: int = 0) -> Scenario:
    """`dualmap_pioneer`: the Pioneer 3 experiment of A. Mourikis and S. Roumeliotis (Sec. V,
    Figs. 2-3), in simulation.

    From the paper: the robot moves at random in an area of about 10 m x 4 m whose four corners,
    detected in the laser scans (360 deg), are the landmarks; translational velocity measurements
    with sigma_v = 0.01 m/s, rotational ones with sigma_w = 5e-3 rad/s; each robot-to-landmark
    measurement has a standard deviation of at most about 0.15 m, R <= 0.0225 I m^2; the
    landmarks were detected in 94 % of the scans. Here: the landmarks at the corners (0, 0),
    (10, 0), (10, 4), (0, 4) m; robot-frame relative positions with sigma_r = sigma_b = 0.15 m on
    x and y (R = 0.0225 I m^2, the paper's bound itself); each landmark detected with probability
    0.94 at every scan, unlimited range, 360 deg (K = 4). Chosen (not in the paper): the motion of
    `random_motion_in_box` from the centre (5, 2) m, heading 0: segments of 1-4 s at 0.1-0.3 m/s
    turning at up to 0.5 rad/s, 0.5 m clear of the walls (NumPy generator `seed`); Euler unicycle
    (the paper's Eqs. 1-3); dt = 0.1 s (odometry at 10 Hz, a scan at every step), 3000 steps
    (300 s); initial pose known exactly.
    """
    landmarks = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [0.0, 4.0]])
    return _dualmap_scenario("dualmap_pioneer", landmarks, 10.0, 4.0, steps, seed, 0.94)
