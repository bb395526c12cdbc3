"""RB-PHD-SLAM in plain NumPy, one run at a time: the reference `jaxslam bench rbphd` times the JAX filter against.

The same filter as `jaxslam.filters.rbphd` with the cluster or the empty-map
weighting (motion sampling or the measurement-driven proposal of
`numpy_rbphd_proposal`, birth from the previous scan's measurements that
no in-view component gated, or from all of them, at the pose where it was
taken, GM-PHD update with the pairs gated, prune / greedy merge in the
candidate's or the cluster head's metric / cap at `capacity`,
particle weight exp(-lambda - sum_j P_D,j w_j) prod_z (c + sum_j P_D,j w_j q_j(z))
or prod_z c exp(m_k|k - m_k|k-1 - lambda), ESS-adaptive systematic resampling), written the
way it is usually written by hand: Python loops over steps and particles,
each particle's PHD a variable-length Gaussian mixture (weights (J,), means
(J, 2), covs (J, 2, 2)) holding only its components, the GM-PHD update of
one particle vectorised over its components and the scan's valid
measurements, the greedy merge a loop over clusters (each pass vectorised
over the components). Mixture arrays are never modified in place, so resampled
particles share them.

All randomness comes in pre-drawn, so that given the draws of the JAX filter
the two give the same estimates:
- init_noise (N, 3): standard normals of the initial poses mean + chol(cov) eps;
- step_noise (T, N, m): the control noise u + chol(Q) eps of each particle
  (with proposal="measurement" a `numpy_rbphd_proposal.ProposalNoise`: the
  draws of the measurement-driven importance density);
- resample_uniforms (T,): the uniform U of systematic resampling
  u_k = (k + U) / N, used at the steps where ESS < ess_threshold N.
Cholesky factors get the jitter of the JAX filter (`numpy_fastslam.sampling_factor`).

Models: the motion models of `jaxslam.baselines.numpy_ekf` and the
range-bearing sensor (with its field of view, range limits and mounting
offset; clutter needs a finite max_range).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import numpy as np
from jaxtyping import Bool, Float

from jaxslam.baselines import numpy_rbphd_proposal
from jaxslam.baselines.numpy_ekf import motion_step, wrap_angle
from jaxslam.baselines.numpy_fastslam import _systematic, _weighted_pose, sampling_factor
from jaxslam.baselines.numpy_rbphd_proposal import ProposalNoise
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, SensorModel

_LOG_2PI = math.log(2.0 * math.pi)

WEIGHTINGS = ("cluster", "empty_map")
"""The particle weights the reference has (those of `jaxslam.filters.rbphd`; not single_feature)."""

PROPOSALS = ("motion", "measurement")
"""The pose proposals of `jaxslam.filters.rbphd`, both in the reference."""


class Mixture(NamedTuple):
    """A variable-length Gaussian mixture: weights (J,), means (J, 2) [m], covs (J, 2, 2)."""

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray


class RBPHDResult(NamedTuple):
    """Per step: pose_mean (T, 3), pose_cov (T, 3, 3) of the weighted particles
    before resampling, log_likelihood (T,) log sum_i W_i g_i, resampled (T,)
    bool. Final state (after resampling): poses (N, 3), log_weights (N,), and
    the PHDs padded to the capacity C (heaviest first, then empty slots):
    weights (N, C), means (N, C, 2), covs (N, C, 2, 2)."""

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    log_likelihood: np.ndarray
    resampled: np.ndarray
    poses: np.ndarray
    log_weights: np.ndarray
    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray


def _empty_mixture() -> Mixture:
    return Mixture(np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2, 2)))


def _inverse_2x2(s):
    """Inverse (J, 2, 2) and determinant (J,) of symmetric 2x2 matrices (J, 2, 2), closed form."""
    a, b, c = s[:, 0, 0], 0.5 * (s[:, 0, 1] + s[:, 1, 0]), s[:, 1, 1]
    det = a * c - b * b
    adj = np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2)
    return adj / np.where(det > 0, det, 1.0)[:, None, None], det


def _sensor_position(sensor: RangeBearing, pose: Float[np.ndarray, " 3"]) -> Float[np.ndarray, " 2"]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    fw, left = sensor.offset
    return pose[:2] + np.array([c * fw - s * left, s * fw + c * left])


def _observe_all(
    sensor: RangeBearing, pose: Float[np.ndarray, " 3"], means: Float[np.ndarray, "J 2"]
) -> tuple[Float[np.ndarray, "J 2"], Float[np.ndarray, "J 2 2"], Bool[np.ndarray, " J"]]:
    """Predicted measurements (J, 2), Jacobians dh/dm (J, 2, 2) and in-view flags (J,) of points means (J, 2)."""
    d = means - _sensor_position(sensor, pose)
    q = np.sum(d * d, axis=1)
    ok = q > 0
    q_safe = np.where(ok, q, 1.0)
    r_safe = np.sqrt(q_safe)
    rng = np.where(ok, r_safe, 0.0)
    bearing = wrap_angle(np.arctan2(d[:, 1], np.where(ok, d[:, 0], 1.0)) - pose[2])
    hm = np.stack([np.stack([d[:, 0] / r_safe, d[:, 1] / r_safe], -1), np.stack([-d[:, 1] / q_safe, d[:, 0] / q_safe], -1)], -2)
    hm = hm * ok[:, None, None]
    visible = (rng >= sensor.min_range) & (rng <= sensor.max_range) & (np.abs(bearing) <= sensor.fov_half_angle)
    return np.stack([rng, bearing], -1), hm, visible


def _in_view(sensor: RangeBearing, means: Float[np.ndarray, "J 2"], pose: Float[np.ndarray, " 3"]) -> Bool[np.ndarray, " J"]:
    """(J,) bool: the points means (J, 2) in the field of view from pose (3,)."""
    return _observe_all(sensor, pose, means)[2]


def birth(sensor: RangeBearing, pose: Float[np.ndarray, " 3"], z: Float[np.ndarray, "K 2"], meas_cov: Float[np.ndarray, "2 2"], birth_weight: float) -> Mixture:
    """Birth PHD of the measurements z (K, 2) taken at pose (3,): weight `birth_weight`,
    mean at the inverse sensor model, cov Gz R Gz^T."""
    a = pose[2] + z[:, 1]
    ca, sa = np.cos(a), np.sin(a)
    means = _sensor_position(sensor, pose) + z[:, :1] * np.stack([ca, sa], -1)
    gz = np.stack([np.stack([ca, -z[:, 0] * sa], -1), np.stack([sa, z[:, 0] * ca], -1)], -2)
    covs = gz @ meas_cov @ np.swapaxes(gz, -1, -2)
    return Mixture(np.full(len(z), float(birth_weight)), means, 0.5 * (covs + np.swapaxes(covs, -1, -2)))


def phd_update(
    sensor: RangeBearing,
    pose: Float[np.ndarray, " 3"],
    predicted: Mixture,
    z: Float[np.ndarray, "K 2"],
    meas_cov: Float[np.ndarray, "2 2"],
    detection_prob: float,
    clutter_intensity: float,
    gate: float = math.inf,
) -> tuple[Mixture, float, float, float, float, np.ndarray]:
    """GM-PHD update of the predicted mixture (J components) with the measurements z (K, 2) at pose (3,),
    q_j(z) = 0 for the pairs with squared Mahalanobis distance > gate.

    Returns (updated mixture: the J undetected components, then J per
    measurement, measurement-major; predicted mass; updated mass; detected
    mass sum_j P_D,j w_j; sum_z log(c + sum_j P_D,j w_j q_j(z)); associated
    (K,) bool: some in-view component gates the measurement).
    """
    w, mu, p = predicted
    zhat, hm, visible = _observe_all(sensor, pose, mu)
    pd = np.where(visible, detection_prob, 0.0)
    hmt = np.swapaxes(hm, -1, -2)
    s = hm @ p @ hmt + meas_cov
    s_inv, det = _inverse_2x2(0.5 * (s + np.swapaxes(s, -1, -2)))
    gain = p @ hmt @ s_inv
    a = np.eye(2) - gain @ hm
    p_upd = a @ p @ np.swapaxes(a, -1, -2) + gain @ meas_cov @ np.swapaxes(gain, -1, -2)
    p_upd = 0.5 * (p_upd + np.swapaxes(p_upd, -1, -2))
    nu = z[None, :, :] - zhat[:, None, :]  # (J, K, 2)
    nu[..., 1] = wrap_angle(nu[..., 1])
    maha = np.einsum("jki,jil,jkl->jk", nu, s_inv, nu)
    inside = (maha <= gate) & (pd > 0)[:, None]
    numer = np.where(inside, (pd * w)[:, None] * np.exp(-0.5 * (maha + np.log(det)[:, None] + 2.0 * _LOG_2PI)), 0.0)  # (J, K)
    denom = clutter_intensity + numer.sum(axis=0)
    w_det = np.where(denom > 0, numer / np.where(denom > 0, denom, 1.0), 0.0)
    mu_det = mu[:, None, :] + np.einsum("jil,jkl->jki", gain, nu)
    j, k = len(w), len(z)
    updated = Mixture(
        np.concatenate([(1.0 - pd) * w, w_det.T.reshape(k * j)]),
        np.concatenate([mu, np.swapaxes(mu_det, 0, 1).reshape(k * j, 2)]),
        np.concatenate([p, np.broadcast_to(p_upd, (k, j, 2, 2)).reshape(k * j, 2, 2)]),
    )
    return updated, float(w.sum()), float(updated.weights.sum()), float(np.sum(pd * w)), float(np.sum(np.log(denom))), inside.any(axis=0)


def reduce_mixture(mixture: Mixture, capacity: int, prune_threshold: float, merge_threshold: float, merge_metric: str = "candidate") -> Mixture:
    """Vo and Ma's reduction: drop weights <= prune_threshold; greedy merge (the heaviest
    remaining component j, the first on ties, takes every remaining i with
    (mu_i - mu_j)^T P^-1 (mu_i - mu_j) <= merge_threshold, P = P_i, or P_j with
    merge_metric="head"); keep the `capacity` heaviest merged components (the
    earlier cluster on ties), heaviest first.

    A merged component of the cluster L has weight W = sum_L w_i, mean
    mu_j + delta and cov sum_L w_i (P_i + d_i d_i^T) / W - delta delta^T with
    d_i = mu_i - mu_j and delta = sum_L w_i d_i / W (sums about the first mean).
    """
    keep = mixture.weights > prune_threshold
    w, mu, p = mixture.weights[keep], mixture.means[keep], mixture.covs[keep]
    p_inv, _ = _inverse_2x2(p)
    a, b, c = p_inv[:, 0, 0], p_inv[:, 0, 1], p_inv[:, 1, 1]
    cluster = np.empty(len(w), np.intp)
    firsts = []
    left = np.arange(len(w))
    while left.size:
        j = left[np.argmax(w[left])]
        dx, dy = mu[left, 0] - mu[j, 0], mu[left, 1] - mu[j, 1]
        metric = j if merge_metric == "head" else left
        close = a[metric] * dx * dx + 2.0 * b[metric] * dx * dy + c[metric] * dy * dy <= merge_threshold
        close[left == j] = True
        cluster[left[close]] = len(firsts)
        firsts.append(j)
        left = left[~close]
    count = len(firsts)
    kept = np.argsort(-np.bincount(cluster, w, count), kind="stable")[:capacity]
    slot = np.full(count, len(kept))  # len(kept): a dropped cluster
    slot[kept] = np.arange(len(kept))
    slot = slot[cluster]
    centre = mu[np.asarray(firsts, np.intp)[kept]]
    d = mu - np.concatenate([centre, np.zeros((1, 2))])[slot]
    second = w[:, None] * (p + d[:, :, None] * d[:, None, :]).reshape(-1, 4)
    sums = [np.bincount(slot, v, len(kept) + 1)[: len(kept)] for v in (w, w * d[:, 0], w * d[:, 1], *second.T)]
    weights = sums[0]
    delta = np.stack(sums[1:3], -1) / weights[:, None]
    cov = np.stack(sums[3:], -1).reshape(-1, 2, 2) / weights[:, None, None] - delta[:, :, None] * delta[:, None, :]
    return Mixture(weights, centre + delta, 0.5 * (cov + np.swapaxes(cov, -1, -2)))


def _pad(mixture: Mixture, capacity: int) -> Mixture:
    """The mixture in `capacity` slots (empty slots of zeros after its components)."""
    j = len(mixture.weights)
    w, mu, p = np.zeros(capacity), np.zeros((capacity, 2)), np.zeros((capacity, 2, 2))
    w[:j], mu[:j], p[:j] = mixture
    return Mixture(w, mu, p)


def rbphd(controls: Float[np.ndarray, "T m"], z: Float[np.ndarray, "T K 2"], valid: Bool[np.ndarray, "T K"],
          prior_mean: Float[np.ndarray, " 3"], prior_cov: Float[np.ndarray, "3 3"], control_cov: Float[np.ndarray, "m m"],
          meas_cov: Float[np.ndarray, "2 2"], detection_prob: float, clutter_rate: float, birth_weight: float,
          init_noise: Float[np.ndarray, "N 3"], step_noise: Float[np.ndarray, "T N m"], resample_uniforms: Float[np.ndarray, " T"], *,
          motion: MotionModel, sensor: SensorModel, dt: float, capacity: int,
          prune_threshold: float = 1e-5, merge_threshold: float = 4.0, ess_threshold: float = 0.75,
          weighting: str = "cluster", births: str = "unassociated", gate: float = -2.0 * math.log(1e-9),
          merge_metric: str = "candidate", initial_scan: bool = False, proposal: str = "motion", hypotheses: int = 50,
          proposal_components: int = 10, linearisation_passes: int = 5, pose_noise: tuple[float, ...] = (1e-9, 1e-9, 1e-18),
          tolerance: float = 1e-3, hypothesis_ratio: float = 1e3) -> RBPHDResult:  # fmt: skip
    """Filter one run: controls (T, m), z (T, K, 2), valid (T, K); noise as in the module docstring.

    detection_prob: P_D in the field of view; clutter_rate: mean clutter points
    per scan (> 0); birth_weight: weight of each birth component; capacity: C
    components kept per particle; weighting: "cluster" or "empty_map";
    births: "unassociated" or "all"; gate: squared Mahalanobis gate of the
    pairs; merge_metric: "candidate" or "head"; initial_scan: the first
    step's control is not applied; proposal: "motion" or "measurement"
    (`numpy_rbphd_proposal`; step_noise is then a `ProposalNoise`), with
    hypotheses J, proposal_components M, linearisation_passes L, pose_noise
    the diagonal of Q_n, tolerance of the KL stop [nats] and
    hypothesis_ratio. Returns an `RBPHDResult`.
    """
    if not isinstance(sensor, RangeBearing):
        raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (range_bearing)")
    if not (math.isfinite(clutter_rate) and clutter_rate > 0):
        raise ValueError(f"clutter_rate must be a finite number > 0, got {clutter_rate!r}")
    if weighting not in WEIGHTINGS:
        raise ValueError(f"the NumPy reference has the weightings {', '.join(WEIGHTINGS)}, got {weighting!r}")
    if proposal not in PROPOSALS:
        raise ValueError(f"the NumPy reference has the proposals {', '.join(PROPOSALS)}, got {proposal!r}")
    if (proposal == "measurement") != isinstance(step_noise, ProposalNoise):
        raise ValueError(f"proposal={proposal!r} takes step_noise as {'a ProposalNoise' if proposal == 'measurement' else 'an array (T, N, m)'}")
    n = len(step_noise[0][0]) if proposal == "measurement" else len(step_noise[0])
    q, r = np.asarray(control_cov, float), np.asarray(meas_cov, float)
    kappa = clutter_rate / sensor.measurement_space_volume()
    log_kappa = math.log(kappa)
    chol_q = sampling_factor(q)
    settings = numpy_rbphd_proposal.ProposalSettings(
        q, np.diag(np.asarray(pose_noise, float)), r, detection_prob, kappa, gate, hypotheses, proposal_components, linearisation_passes, tolerance, hypothesis_ratio
    )
    poses = np.asarray(prior_mean, float) + init_noise @ sampling_factor(np.asarray(prior_cov, float)).T
    scan_poses = poses.copy()
    phds = [_empty_mixture() for _ in range(n)]
    births_of = [np.zeros((0, 2))] * n  # each particle's birth measurements of the last scan
    log_w = np.full(n, -math.log(n))
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    log_lik, resampled = np.zeros(steps), np.zeros(steps, bool)
    for t in range(steps):
        scan = np.asarray(z[t])[np.asarray(valid[t], bool)]
        predicted = [Mixture(*(np.concatenate(pair) for pair in zip(phds[i], birth(sensor, scan_poses[i], births_of[i], r, birth_weight)))) for i in range(n)]
        corrections = np.zeros(n)
        for i in range(n):
            if t == 0 and initial_scan:
                continue
            if proposal == "motion":
                poses[i] = motion_step(motion, poses[i], controls[t] + chol_q @ step_noise[t, i], dt)[0]
            else:
                in_view = functools.partial(_in_view, sensor, predicted[i].means)
                noise = tuple(draws[t, i] for draws in step_noise)
                poses[i], corrections[i] = numpy_rbphd_proposal.draw_pose(motion, sensor, poses[i], controls[t], dt, predicted[i], in_view, scan, settings, noise)
        if len(scan):
            for i in range(n):
                updated, predicted_mass, updated_mass, detected_mass, log_denominators, associated = phd_update(
                    sensor, poses[i], predicted[i], scan, r, detection_prob, kappa, gate
                )
                log_w[i] += corrections[i]
                births_of[i] = scan[~associated] if births == "unassociated" else scan
                if weighting == "cluster":
                    log_w[i] += log_denominators - clutter_rate - detected_mass
                else:
                    log_w[i] += len(scan) * log_kappa - clutter_rate + updated_mass - predicted_mass
                phds[i] = reduce_mixture(updated, capacity, prune_threshold, merge_threshold, merge_metric)
            scan_poses = poses.copy()
        top = log_w.max()
        log_lik[t] = top + math.log(np.sum(np.exp(log_w - top)))
        log_w -= log_lik[t]
        w = np.exp(log_w)
        pose_mean[t], pose_cov[t] = _weighted_pose(poses, np.zeros((n, 3, 3)), w, int(np.argmax(log_w)))
        if 1.0 / np.sum(w * w) < ess_threshold * n:
            ancestors = _systematic(log_w, resample_uniforms[t])
            poses, scan_poses = poses[ancestors], scan_poses[ancestors]
            phds = [phds[a] for a in ancestors]
            births_of = [births_of[a] for a in ancestors]
            log_w = np.full(n, -math.log(n))
            resampled[t] = True
    padded = [_pad(phd, capacity) for phd in phds]
    return RBPHDResult(pose_mean, pose_cov, log_lik, resampled, poses, log_w, *(np.stack(leaves) for leaves in zip(*padded)))


def draw_noise(
    rng: np.random.Generator, steps: int, num_particles: int, control_dim: int = 2, hypotheses: int | None = None
) -> tuple[Float[np.ndarray, "N 3"], Float[np.ndarray, "T N m"] | ProposalNoise, Float[np.ndarray, " T"]]:
    """(init_noise (N, 3), step_noise (T, N, m), resample_uniforms (T,)) drawn from `rng`; with
    `hypotheses` J, step_noise is the `ProposalNoise` of the measurement-driven proposal."""
    init = rng.standard_normal((num_particles, 3))
    if hypotheses is None:
        return init, rng.standard_normal((steps, num_particles, control_dim)), rng.random(steps)
    return init, numpy_rbphd_proposal.draw_noise(rng, steps, num_particles, hypotheses), rng.random(steps)


def filter_runs(
    controls: Float[np.ndarray, "R T m"],
    z: Float[np.ndarray, "R T K 2"],
    valid: Bool[np.ndarray, "R T K"],
    prior_means: Float[np.ndarray, "R 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "m m"],
    meas_cov: Float[np.ndarray, "2 2"],
    *,
    detection_prob: float,
    clutter_rate: float,
    birth_weight: float,
    num_particles: int,
    seed: int = 0,
    **options: Any,
) -> tuple[Float[np.ndarray, "R T 3"], Float[np.ndarray, "R T 3 3"]]:
    """`rbphd` on each run in turn (inputs with a leading run axis R, prior_means (R, 3)), noise from NumPy's generator with `seed`.

    options: the keyword options of `rbphd` (motion, sensor, dt, capacity, ...).
    Returns (pose_mean (R, T, 3), pose_cov (R, T, 3, 3)).
    """
    rng = np.random.default_rng(seed)
    outs = []
    for i in range(len(controls)):
        hypotheses = options.get("hypotheses", 50) if options.get("proposal") == "measurement" else None
        noise = draw_noise(rng, len(controls[i]), num_particles, np.shape(controls)[-1], hypotheses)
        outs.append(rbphd(controls[i], z[i], valid[i], prior_means[i], prior_cov, control_cov, meas_cov, detection_prob, clutter_rate, birth_weight, *noise, **options))
    return np.stack([o.pose_mean for o in outs]), np.stack([o.pose_cov for o in outs])
