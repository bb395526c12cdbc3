"""The measurement-driven importance density of PHD-SLAM 2.0 / 3.0 in plain NumPy, for `numpy_rbphd`.

The pose of one RB-PHD particle drawn from the Gaussian mixture that one
scan gives (the same density as `jaxslam.filters.rbphd_proposal`, steps
(a)-(e) there), written the way it is usually written by hand:
- (a) the predicted pose N(m-, P-), P- = F Q_n F^T + G Q G^T;
- (b) the M heaviest in-view components of the predicted map and the
  assignment cost matrix of them against the scan's measurements, one row
  per component (a loop), vectorised over the measurements;
- (c) Murty's ranking of assignments over `scipy.optimize.linear_sum_assignment`,
  a heap of subproblems, each a copy of the cost matrix with its forced
  and forbidden pairs, stopped at J assignments or at one 1e3 times less
  likely than the best;
- (d) per kept assignment, the iterated posterior linearisation as a
  while loop (sequential Kalman updates of the prior by the assigned
  pairs linearised at the last pass's posterior, stopped when a pass is not
  positive definite, on a KL change below the tolerance, or after L passes),
  weighted by the pair terms at the final linearisation;
- (e) the mixture of the kept hypotheses and the prior (the all-missed
  hypothesis), a component drawn by the Gumbel-max rule, a Gaussian draw
  from it and the log-weight correction log N(x; m-, P-) - log q(x).

The draws come in pre-drawn (`ProposalNoise`): per step and particle the
Gumbel noise of the J + 1 mixture components (J the ranked assignments;
slot r is the r-th cheapest assignment, slot J the prior), the standard
normals of the Gaussian draw, and those of the draw from N(m-, P-) at a step
without a scan (with the jitter of `numpy_fastslam.sampling_factor`).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from jaxtyping import Float, Int
from scipy.optimize import linear_sum_assignment

from jaxslam.baselines.numpy_ekf import motion_step, observe, wrap_angle
from jaxslam.baselines.numpy_fastslam import _joseph, sampling_factor
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing

_LOG_2PI = math.log(2.0 * math.pi)


class ProposalNoise(NamedTuple):
    """The draws of the measurement-driven proposal: gumbels (T, N, J + 1),
    normals (T, N, D) of the draw from the chosen component, prior_normals
    (T, N, D) of the draw from N(m-, P-) at a step without a scan."""

    gumbels: np.ndarray
    normals: np.ndarray
    prior_normals: np.ndarray


class ProposalSettings(NamedTuple):
    """control_cov Q (m, m); pose_noise Q_n (D, D); meas_cov R (2, 2);
    detection_prob P_D in view; clutter_intensity c; gate on the squared
    Mahalanobis distance of a pair; hypotheses J; components M; passes L;
    tolerance [nats] of the KL stop; hypothesis_ratio (1e3)."""

    control_cov: np.ndarray
    pose_noise: np.ndarray
    meas_cov: np.ndarray
    detection_prob: float
    clutter_intensity: float
    gate: float
    hypotheses: int
    components: int
    passes: int
    tolerance: float
    hypothesis_ratio: float


def draw_noise(rng: np.random.Generator, steps: int, num_particles: int, hypotheses: int, dim: int = 3) -> ProposalNoise:
    """`ProposalNoise` for T steps, N particles and J hypotheses drawn from `rng`."""
    return ProposalNoise(
        rng.gumbel(size=(steps, num_particles, hypotheses + 1)),
        rng.standard_normal((steps, num_particles, dim)),
        rng.standard_normal((steps, num_particles, dim)),
    )


def predict_pose(
    motion: MotionModel, pose: Float[np.ndarray, " 3"], control: Float[np.ndarray, " m"], dt: float, settings: ProposalSettings
) -> tuple[Float[np.ndarray, " 3"], Float[np.ndarray, "3 3"]]:
    """(a) m- = f(pose, control) (3,) and P- = F Q_n F^T + G Q G^T (3, 3)."""
    mean, f, g = motion_step(motion, pose, control, dt)
    cov = f @ settings.pose_noise @ f.T + g @ settings.control_cov @ g.T
    return mean, 0.5 * (cov + cov.T)


def _log_normal(nu, s):
    """log N(nu; 0, S) of 2-vectors nu (..., 2), S (2, 2), and the squared Mahalanobis distance (...)."""
    nis = np.einsum("...i,ij,...j->...", nu, np.linalg.inv(s), nu)
    return -0.5 * (nis + math.log(np.linalg.det(s)) + 2.0 * _LOG_2PI), nis


def _pair(sensor, pose, pose_cov, mean, cov, r, z):
    """log N(z; h(pose, mean), Hm cov Hm^T + Hx pose_cov Hx^T + R) and the squared distance of measurements z (K, 2)."""
    zhat, hx, hm = observe(sensor, pose, mean)
    nu = z - zhat
    nu[:, 1] = wrap_angle(nu[:, 1])
    return _log_normal(nu, hm @ cov @ hm.T + hx @ pose_cov @ hx.T + r)


def murty(costs: Float[np.ndarray, "M C"], count: int, threshold: float) -> list[tuple[float, Int[np.ndarray, " M"]]]:
    """(c) The `count` cheapest assignments (cost, columns (M,)) of rows to distinct columns of `costs` (M, C),
    +inf forbidden, in increasing cost; those more than `threshold` above the best are left out."""

    def solve(c):
        try:
            rows, cols = linear_sum_assignment(c)
        except ValueError:  # no finite assignment
            return None
        total = float(c[rows, cols].sum())
        return (total, cols) if math.isfinite(total) else None

    first = solve(costs)
    if first is None:
        return []
    heap, ranked, pushed = [(first[0], 0, first[1], costs)], [], 1
    while heap and len(ranked) < count:
        cost, _, cols, c = heapq.heappop(heap)
        if cost > first[0] + threshold:
            break
        ranked.append((cost, cols))
        for row in range(len(cols)):  # child: rows before `row` keep their columns, `row` leaves its own
            child = c.copy()
            child[row, cols[row]] = np.inf
            for fixed in range(row):
                keep = child[fixed, cols[fixed]]
                child[fixed, :], child[:, cols[fixed]] = np.inf, np.inf
                child[fixed, cols[fixed]] = keep
            solved = solve(child)
            if solved is not None:
                heapq.heappush(heap, (solved[0], pushed, solved[1], child))
                pushed += 1
    return ranked


def _kl_divergence(old_mean, old_cov, new_mean, new_cov):
    """KL(N(old) || N(new)) of two D-dim Gaussians."""
    new_inv = np.linalg.inv(new_cov)
    d = new_mean - old_mean
    return 0.5 * (np.trace(new_inv @ old_cov) + d @ new_inv @ d - len(d) + np.linalg.slogdet(new_cov)[1] - np.linalg.slogdet(old_cov)[1])


def linearise(
    sensor: RangeBearing,
    prior_mean: Float[np.ndarray, " 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    r: Float[np.ndarray, "2 2"],
    passes: int,
    tolerance: float,
) -> tuple[Float[np.ndarray, " 3"], Float[np.ndarray, "3 3"]]:
    """(d) The iterated posterior linearisation (mean (3,), cov (3, 3)) of the pose given the assigned
    pairs [(landmark mean (2,), cov (2, 2), z (2,))] in the candidates' order, measurement noise r,
    at most `passes` passes, stopped on a KL change below `tolerance` [nats]."""
    lin_mean, lin_cov = prior_mean, prior_cov
    done = 0
    while done < passes:
        mean, cov = prior_mean, prior_cov
        for m, p, z in pairs:
            zhat, hx, hm = observe(sensor, lin_mean, m)
            omega = hm @ p @ hm.T + r
            nu = z - zhat - hx @ (mean - lin_mean)
            nu[1] = wrap_angle(nu[1])
            s = hx @ cov @ hx.T + omega
            gain = cov @ hx.T @ np.linalg.inv(0.5 * (s + s.T))
            mean, cov = mean + gain @ nu, _joseph(cov, gain, hx, omega)
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            break
        change = _kl_divergence(lin_mean, lin_cov, mean, cov) if done > 0 else math.inf
        lin_mean, lin_cov = mean, cov
        done += 1
        if change < tolerance:
            break
    return lin_mean, lin_cov


def _log_gaussian(x, mean, cov):
    """log N(x; mean, cov) of a D-vector."""
    factor = np.linalg.cholesky(cov)
    white = np.linalg.solve(factor, x - mean)
    return -0.5 * (white @ white + len(x) * _LOG_2PI) - np.sum(np.log(np.diag(factor)))


def propose(
    sensor: RangeBearing,
    prior_mean: Float[np.ndarray, " 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    predicted: tuple[Float[np.ndarray, " C"], Float[np.ndarray, "C 2"], Float[np.ndarray, "C 2 2"]],
    in_view: Callable[[np.ndarray], np.ndarray],
    scan: Float[np.ndarray, "K 2"],
    settings: ProposalSettings,
    gumbels: Float[np.ndarray, " J1"],
    normal: Float[np.ndarray, " 3"],
) -> tuple[Float[np.ndarray, " 3"], float]:
    """(b)-(e) for one particle: the pose (3,) drawn from the importance density of the scan (K, 2)
    given the prior N(m-, P-) and the predicted map (weights (C,), means (C, 2), covs (C, 2, 2), a
    `numpy_rbphd.Mixture`), and its log-weight correction.
    in_view(pose) (C,) bool: which components of the predicted map the sensor sees from pose (3,)."""
    w, map_means, map_covs = predicted
    visible = in_view(prior_mean)
    eligible = np.flatnonzero((w > 0) & visible & (settings.detection_prob > 0))
    rows = eligible[np.argsort(-w[eligible], kind="stable")][: settings.components]
    k, m = len(scan), len(rows)
    r, pd = settings.meas_cov, settings.detection_prob
    log_detect = math.log(pd) + np.log(w[rows]) - math.log(settings.clutter_intensity) if m else np.zeros(0)
    log_miss = (math.log1p(-pd) if pd < 1 else -math.inf) + np.log(w[rows])
    costs = np.full((m, k + m), np.inf)
    for i, row in enumerate(rows):
        log_lik, nis = _pair(sensor, prior_mean, prior_cov, map_means[row], map_covs[row], r, scan)
        costs[i, :k] = np.where(nis <= settings.gate, -(log_detect[i] + log_lik), np.inf)
        costs[i, k + i] = -log_miss[i]

    j = settings.hypotheses
    log_w, means, covs = np.full(j + 1, -math.inf), [prior_mean] * (j + 1), [prior_cov] * (j + 1)
    log_w[j] = np.sum(log_miss)
    ranked = murty(costs, j, math.log(settings.hypothesis_ratio)) if m else []
    for slot, (_, cols) in enumerate(ranked):
        detected = cols < k
        if not detected.any():  # the all-missed assignment: the prior stands for it
            continue
        pairs = [(map_means[rows[i]], map_covs[rows[i]], scan[cols[i]]) for i in np.flatnonzero(detected)]
        means[slot], covs[slot] = linearise(sensor, prior_mean, prior_cov, pairs, r, settings.passes, settings.tolerance)
        log_w[slot] = np.sum(np.where(detected, 0.0, log_miss)) + sum(
            log_detect[i] + _pair(sensor, means[slot], covs[slot], map_means[rows[i]], map_covs[rows[i]], r, scan[cols[i]][None])[0][0]
            for i in np.flatnonzero(detected)
        )
    present = np.isfinite(log_w)
    if present.any():
        top = log_w[present].max()
        log_w = log_w - (top + math.log(np.sum(np.exp(log_w[present] - top))))
    else:  # nothing kept and P_D = 1: the prior alone
        log_w[j], present[j] = 0.0, True

    chosen = int(np.argmax(log_w + gumbels))
    x = means[chosen] + np.linalg.cholesky(covs[chosen]) @ normal
    log_q = [log_w[c] + _log_gaussian(x, means[c], covs[c]) for c in np.flatnonzero(present)]
    top = max(log_q)
    return x, _log_gaussian(x, prior_mean, prior_cov) - (top + math.log(sum(math.exp(v - top) for v in log_q)))


def draw_pose(
    motion: MotionModel,
    sensor: RangeBearing,
    pose: Float[np.ndarray, " 3"],
    control: Float[np.ndarray, " m"],
    dt: float,
    predicted: tuple[Float[np.ndarray, " C"], Float[np.ndarray, "C 2"], Float[np.ndarray, "C 2 2"]],
    in_view: Callable[[np.ndarray], np.ndarray],
    scan: Float[np.ndarray, "K 2"],
    settings: ProposalSettings,
    noise: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[Float[np.ndarray, " 3"], float]:
    """One particle's pose after `control` and its log-weight correction: from the importance density of
    the scan (K, 2) with its predicted map (in_view as in `propose`), or from N(m-, P-) with no correction at a step without a scan.
    noise: (gumbels (J + 1,), normal (3,), prior normal (3,)) of this step and particle."""
    prior_mean, prior_cov = predict_pose(motion, pose, control, dt, settings)
    gumbels, normal, prior_normal = noise
    if len(scan) == 0:
        return prior_mean + sampling_factor(prior_cov) @ prior_normal, 0.0
    return propose(sensor, prior_mean, prior_cov, predicted, in_view, scan, settings, gumbels, normal)
