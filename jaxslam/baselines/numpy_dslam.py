"""D-SLAM in plain NumPy, one run at a time: the reference `jaxslam bench` times the JAX filter
against, and an independent check of it in the tests.

The same filter as `jaxslam.filters.dslam` (Wang, Huang, Dissanayake, "D-SLAM: decoupled
localization and mapping"; see that module for the algorithm and the choices), written the way
it is usually written by hand: a Python loop over steps with lists of the scan's observations,
the relative map's information matrix and vector in dense NumPy arrays grown in place, the
Jacobians of the recast and of the map measurement model written out analytically, the map
covariance by `np.linalg.inv` of the information matrix on its estimated entries, the mean by
`np.linalg.solve`, and the covariance-intersection weight by the same golden-section search.
Outputs are in the map frame (the JAX filter's frame="map"); the map's coordinates are
Cartesian or polar (the JAX filter's `coordinates`).

Models: `Unicycle` and `Bicycle` motion (`numpy_ekf.motion_step`), `RangeBearing` sensor.
"""

from __future__ import annotations

import functools

import math
from typing import NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int
from scipy.linalg import solve_triangular

from jaxslam.baselines.numpy_ekf import initialise, motion_step, observe, wrap_angle
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, SensorModel
from jaxslam.baselines.runs import each_run

GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)


class DSLAMRun(NamedTuple):
    """pose_mean (T, 3), pose_cov (T, 3, 3) in the map frame; the final relative map rel (L, 2), its
    info_matrix (2L, 2L) and info_vector (2L,), active (L,) and anchors (f1, f2) (or None)."""

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    rel: np.ndarray
    info_matrix: np.ndarray
    info_vector: np.ndarray
    active: np.ndarray
    anchors: tuple[int, int] | None


def _angle_grad(v):
    return np.array([-v[1], v[0]]) / (v @ v)


def _recast(points, robot=True):
    """(z_new (m, 2), d z_new / d points (2m, 2m)) of points (m, 2), reference points 0 and 1.
    Without `robot` the robot entries (rows 0-2) are left zero (points may then sit at the origin)."""
    m = len(points)
    z, jac = np.zeros((m, 2)), np.zeros((2 * m, 2 * m))
    p1, p2 = points[0], points[1]
    v12 = p2 - p1
    axis, g12 = math.atan2(v12[1], v12[0]), _angle_grad(v12)
    if robot:
        z[0] = wrap_angle(math.atan2(-p1[1], -p1[0]) - axis), math.hypot(*p1)
        jac[0, 0:2], jac[0, 2:4] = -_angle_grad(-p1) + g12, -g12
        jac[1, 0:2] = p1 / z[0, 1]
        z[1, 0] = wrap_angle(-axis)
        jac[2, 0:2], jac[2, 2:4] = g12, -g12
    for j in range(1, m):
        v = points[j] - p1
        d = math.hypot(*v)
        z[j, 1] = d
        jac[2 * j + 1, 2 * j : 2 * j + 2] += v / d
        jac[2 * j + 1, 0:2] -= v / d
        if j >= 2:
            g = _angle_grad(v)
            z[j, 0] = wrap_angle(math.atan2(v[1], v[0]) - axis)
            jac[2 * j, 2 * j : 2 * j + 2] += g
            jac[2 * j, 0:2] += -g + g12
            jac[2 * j, 2:4] -= g12
    return z, jac


def _polar(rel):
    return rel[1] * np.array([math.cos(rel[0]), math.sin(rel[0])])


def _polar_jacobian(rel):
    c, s = math.cos(rel[0]), math.sin(rel[0])
    return np.array([[-rel[1] * s, c], [rel[1] * c, s]])


def _point(coords, coordinates):
    """The common-frame point of a feature's coordinates (Cartesian, or polar (alpha_i12, d_1i))."""
    return _polar(coords) if coordinates == "polar" else np.array(coords, float)


def _coordinates(point, coordinates):
    return np.array([math.atan2(point[1], point[0]), math.hypot(*point)]) if coordinates == "polar" else np.array(point, float)


def _point_jacobian(coords, coordinates):
    return _polar_jacobian(coords) if coordinates == "polar" else np.eye(2)


def _robot_from_recast(z_rob, p1, p2):
    beta = math.atan2(p2[1] - p1[1], p2[0] - p1[0])
    a = beta + z_rob[0]
    return np.array([p1[0] + z_rob[1] * math.cos(a), p1[1] + z_rob[1] * math.sin(a), beta + z_rob[2]])


def _ci_cost(info1, info2, w, criterion):
    m = w * info1 + (1.0 - w) * info2
    if criterion == "det":
        return -2.0 * np.sum(np.log(np.diag(np.linalg.cholesky(m))))
    return np.trace(np.linalg.inv(m))


def _scan_term(scan, rel, coordinates):
    """(H^T R^-1 H, H^T R^-1 (z_map - H_map(X) + H X)) over the estimated entries of one scan =
    (labels, entries, z_map, R_map) (entries: the estimated entries of its features), linearised
    at the map rel (L, 2)."""
    labels, entries, z_map, r_map = scan
    m = len(labels)
    rows = [3] + list(range(4, 2 * m))
    zhat, dz = _recast(np.array([_point(rel[i], coordinates) for i in labels]), robot=False)
    dpoint = np.zeros((2 * m, 2 * m))
    for i, lm in enumerate(labels):
        dpoint[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = _point_jacobian(rel[lm], coordinates)
    local = [2 * i + c for i, lm in enumerate(labels) for c in (0, 1) if 2 * lm + c in entries]
    h = (dz @ dpoint)[np.ix_(rows, local)]
    res = z_map - zhat.reshape(-1)[rows]
    angles = [i for i, row in enumerate(rows) if row % 2 == 0]
    res[angles] = wrap_angle(res[angles])
    r_inv_h = np.linalg.solve(r_map, h)
    return h.T @ r_inv_h, r_inv_h.T @ (res + h @ rel.reshape(-1)[entries])


def covariance_intersection(
    x1: Float[np.ndarray, " 3"], p1: Float[np.ndarray, "3 3"], x2: Float[np.ndarray, " 3"], p2: Float[np.ndarray, "3 3"], criterion: str = "det", iterations: int = 40
) -> tuple[Float[np.ndarray, " 3"], Float[np.ndarray, "3 3"], float]:
    """(x (3,), P (3, 3), w) of covariance intersection, w by golden-section search on [0, 1]."""
    info1, info2 = np.linalg.inv(p1), np.linalg.inv(p2)
    lo, hi = 0.0, 1.0
    c, d = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fc, fd = _ci_cost(info1, info2, c, criterion), _ci_cost(info1, info2, d, criterion)
    for _ in range(iterations):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - GOLDEN * (hi - lo)
            fc = _ci_cost(info1, info2, c, criterion)
        else:
            lo, c, fc = c, d, fd
            d = lo + GOLDEN * (hi - lo)
            fd = _ci_cost(info1, info2, d, criterion)
    candidates = [0.5 * (lo + hi), 0.0, 1.0]
    w = candidates[int(np.argmin([_ci_cost(info1, info2, c, criterion) for c in candidates]))]
    cov = np.linalg.inv(w * info1 + (1.0 - w) * info2)
    cov = 0.5 * (cov + cov.T)
    diff = x1 - x2
    diff[2] = wrap_angle(diff[2])
    return x2 + cov @ (w * info1 @ diff), cov, w


def dslam(
    controls: Float[np.ndarray, "T 2"],
    z: Float[np.ndarray, "T K 2"],
    valid: Bool[np.ndarray, "T K"],
    label: Int[np.ndarray, "T K"],
    prior_mean: Float[np.ndarray, " 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "2 2"],
    meas_cov: Float[np.ndarray, "2 2"],
    *,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
    ci_criterion: str = "det",
    localisation_iterations: int = 2,
    ci_iterations: int = 40,
    coordinates: str = "cartesian",
    scan_buffer: int = 0,
    relinearise_threshold: float = 0.0,
    relinearise_iterations: int = 2,
) -> DSLAMRun:
    """D-SLAM on one run: controls (T, 2), scans z (T, K, 2), valid, label (T, K); L = num_landmarks;
    coordinates: the map's, "cartesian" (x_i, y_i) or "polar" (alpha_i12, d_1i) in the common frame;
    scan_buffer: how many scans (the first used for mapping) are kept and relinearised when one of
    their features has moved farther than relinearise_threshold [m] from where the scan was last
    linearised, relinearise_iterations times a step (each followed by a solve for the mean)."""
    if not isinstance(sensor, RangeBearing):
        raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (range-bearing only)")
    L = num_landmarks
    info, vec = np.zeros((2 * L, 2 * L)), np.zeros(2 * L)
    rel = np.zeros((L, 2))
    active = np.zeros(L, bool)
    anchors = None
    map_cov = np.zeros((2 * L, 2 * L))  # covariance of the map's entries
    second = 1 if coordinates == "polar" else 0  # f2's estimated entry: d_12 (polar) or x (Cartesian)
    x, p = np.array(prior_mean, float), np.array(prior_cov, float)
    kept = []  # [scan, the coordinates of its features at its last linearisation]
    steps = len(controls)
    pose_mean, pose_cov = np.zeros((steps, 3)), np.zeros((steps, 3, 3))

    def estimated(i):
        """The estimated entry indices of feature i (f1 has none, f2 only its distance from f1)."""
        if anchors is not None and i == anchors[0]:
            return []
        if anchors is not None and i == anchors[1]:
            return [2 * i + second]
        return [2 * i, 2 * i + 1]

    for t in range(steps):
        x2, f, g = motion_step(motion, x, controls[t], dt)
        p2 = f @ p @ f.T + g @ control_cov @ g.T
        seen = [k for k in range(z.shape[1]) if valid[t, k] and 0 <= label[t, k] < L]
        old = [k for k in seen if active[label[t, k]]]
        order = old + [k for k in seen if not active[label[t, k]]]
        labels = [int(label[t, k]) for k in order]
        first = anchors is None and len(order) >= 2
        mapping = first or (anchors is not None and len(old) >= 2)
        x, p = x2, p2
        if len(order) >= 2:
            points, dpoints = [], np.zeros((2 * len(order), 2 * len(order)))
            for i, k in enumerate(order):
                pt, _, gz = initialise(sensor, np.zeros(3), z[t, k])
                points.append(pt)
                dpoints[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = gz
            z_new, jac = _recast(np.array(points))
            jac = jac @ dpoints
            r_new = jac @ np.kron(np.eye(len(order)), meas_cov) @ jac.T
            z_rob = np.array([z_new[0, 0], z_new[0, 1], z_new[1, 0]])
        if first:
            x = _robot_from_recast(z_rob, np.zeros(2), np.array([1.0, 0.0]))
            a, d = z_rob[0], z_rob[1]
            jr = np.array([[-d * math.sin(a), math.cos(a), 0.0], [d * math.cos(a), math.sin(a), 0.0], [0.0, 0.0, 1.0]])
            p = jr @ r_new[:3, :3] @ jr.T
        elif anchors is not None and len(old) >= 2:
            # estimate 1: the pose from the mapped features' measurements and the previous map
            mapped = [labels[i] for i in range(len(old))]
            pts = [_point(rel[i], coordinates) for i in mapped]
            cols = [2 * i + c for i in mapped for c in (0, 1)]
            pm = map_cov[np.ix_(cols, cols)]
            pose = _robot_from_recast(z_rob, pts[0], pts[1])
            n = len(mapped)
            for _ in range(localisation_iterations):
                hx, hs, res = np.zeros((2 * n, 3)), np.zeros((2 * n, 2 * n)), np.zeros(2 * n)
                for i, lm in enumerate(mapped):
                    zhat, hx[2 * i : 2 * i + 2], hm = observe(sensor, pose, pts[i])
                    hs[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = hm @ _point_jacobian(rel[lm], coordinates)
                    res[2 * i : 2 * i + 2] = z[t, old[i]] - zhat
                    res[2 * i + 1] = wrap_angle(res[2 * i + 1])
                s = np.kron(np.eye(n), meas_cov) + hs @ pm @ hs.T
                chol = np.linalg.cholesky(0.5 * (s + s.T))
                a_ = solve_triangular(chol, hx, lower=True)
                b_ = solve_triangular(chol, res, lower=True)
                cov1 = np.linalg.inv(a_.T @ a_)
                cov1 = 0.5 * (cov1 + cov1.T)
                pose = pose + cov1 @ (a_.T @ b_)
            x, p, _ = covariance_intersection(pose, cov1, x2, p2, ci_criterion, ci_iterations)
        if mapping:
            if first:
                anchors = (labels[0], labels[1])
                rel[labels[1]] = _coordinates(np.array([z_new[1, 1], 0.0]), coordinates)
                active[labels[0]] = active[labels[1]] = True
            pts = [_point(rel[i], coordinates) for i in labels[:2]]
            beta = math.atan2(pts[1][1] - pts[0][1], pts[1][0] - pts[0][0])
            for j in range(2, len(order)):
                if not active[labels[j]]:
                    placed = pts[0] + z_new[j, 1] * np.array([math.cos(beta + z_new[j, 0]), math.sin(beta + z_new[j, 0])])
                    rel[labels[j]] = _coordinates(placed, coordinates)
                    active[labels[j]] = True
            # the EIF update with z_map: rows d_12 and (alpha_j12, d_1j), j >= 2
            m = len(order)
            rows = [3] + list(range(4, 2 * m))
            entries = [e for lm in labels for e in estimated(lm)]
            scan = (labels, entries, z_new.reshape(-1)[rows], r_new[np.ix_(rows, rows)])
            lin = [rel[i].copy() for i in labels]
            block, part = _scan_term(scan, rel, coordinates)
            info[np.ix_(entries, entries)] += block
            vec[entries] += part
            if len(kept) < scan_buffer:
                kept.append([scan, lin])
        if mapping or kept:  # the kept scans are relinearised at every step once the map exists
            keep = [e for lm in np.flatnonzero(active) for e in estimated(lm)]
            for _ in range(relinearise_iterations if scan_buffer else 1):
                for held in kept:  # relinearise the kept scans whose features moved
                    (scan_labels, scan_entries, _, _), old = held
                    moved = max(math.dist(_point(rel[i], coordinates), _point(c, coordinates)) for i, c in zip(scan_labels, old))
                    if moved > relinearise_threshold:
                        was = rel.copy()
                        was[scan_labels] = old
                        block_old, part_old = _scan_term(held[0], was, coordinates)
                        block, part = _scan_term(held[0], rel, coordinates)
                        info[np.ix_(scan_entries, scan_entries)] += block - block_old
                        vec[scan_entries] += part - part_old
                        held[1] = [rel[i].copy() for i in scan_labels]
                flat = np.zeros(2 * L)
                flat[keep] = np.linalg.solve(info[np.ix_(keep, keep)], vec[keep])
                rel = flat.reshape(L, 2)
            map_cov = np.zeros((2 * L, 2 * L))
            map_cov[np.ix_(keep, keep)] = np.linalg.inv(info[np.ix_(keep, keep)])
        pose_mean[t], pose_cov[t] = x, p
    return DSLAMRun(pose_mean, pose_cov, rel, info, vec, active, anchors)


filter_runs = functools.partial(each_run, dslam)
"""`dslam` on each run in turn (`jaxslam.baselines.runs.each_run`): the run inputs with a leading run axis R, prior_means (R, 3), then `dslam`'s keywords."""
