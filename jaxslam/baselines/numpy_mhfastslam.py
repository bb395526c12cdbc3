"""MH-FastSLAM in plain NumPy, one run at a time: the reference `jaxslam bench mhfastslam` times the JAX filter against.

The same filter as `jaxslam.filters.mh_fastslam` (motion-model proposal; per
scan every hypothesis branches, observation by observation, into one child per
gated landmark not yet paired in the scan, a new-landmark child and a clutter
child; the M heaviest children are kept; N particles are drawn from the M
hypotheses by systematic resampling at every step and only the drawn ones are
made into maps, with FastSLAM's sightings, misses and deletion of tentative
landmarks), written the way it is usually written by hand: Python loops over
steps, particles, observations and drawn hypotheses; each particle's map in
NumPy arrays (means (L, 2), covs (L, 2, 2), active, seen, missed (L,)); the
gating and the landmark EKF updates of one particle vectorised over its active
landmarks and the scan's observations; the hypotheses of a scan as arrays over
the live hypotheses (parent, assignment, log-weight, NIS, paired landmarks),
the expansion by one observation vectorised over them, and the M heaviest
children chosen with `np.partition` and a stable sort (decreasing weight, the
lower child index h (L + 2) + c first on ties: the order of `jax.lax.top_k`).
Hypotheses of zero weight are not kept (the JAX filter carries them in its M
fixed slots behind the others). A hypothesis drawn several times is made into
a map once; map arrays are never modified in place, so particles share them.

Hypotheses of one parent that differ only in which observations are NEW and
which CLUTTER weigh the same in exact arithmetic, and their order (which of
them is kept and drawn) is decided by the last bit of their sums, which
differs between compiled programs (of the JAX filter too). The reference
therefore follows the JAX filter exactly until such a tie is ordered
differently; with new_landmark_weight equal to the clutter intensity the sums
are equal bit for bit, the ties are broken by index in both, and the two
agree to rounding over whole runs.

All randomness comes in pre-drawn, so that given the draws of the JAX filter
the two give the same estimates:
- init_noise (N, 3): standard normals of the initial poses mean + chol(cov) eps;
- step_noise (T, N, m): the control noise u + chol(Q) eps of each particle;
- resample_uniforms (T,): the uniform U of systematic resampling of N
  particles from the hypotheses, u_k = (k + U) / N, at every step.
Cholesky factors get the jitter of the JAX filter (`numpy_fastslam.sampling_factor`).

Models: the motion models of `jaxslam.baselines.numpy_ekf` and the
range-bearing sensor (field of view, range limits, mounting offset; clutter
needs a finite max_range).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from jaxtyping import Bool, Float, Int
from scipy import stats

from jaxslam.baselines.numpy_ekf import motion_step, wrap_angle
from jaxslam.baselines.numpy_fastslam import _weighted_pose, sampling_factor
from jaxslam.baselines.numpy_rbphd import _inverse_2x2, _observe_all, birth, draw_noise
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, SensorModel

NEW = -1  # the observation starts a landmark
CLUTTER = -2  # the observation is clutter
_LOG_2PI = math.log(2.0 * math.pi)
_NEW_LANDMARK_GATE = 25.0  # squared Mahalanobis distance of the default new-landmark factor p0


class MHFastSLAMResult(NamedTuple):
    """Per step: pose_mean (T, 3), pose_cov (T, 3, 3) of the weighted hypotheses
    before resampling, log_likelihood (T,) log sum_h W_h w_h, ess (T,) of the
    hypothesis weights, nis (T,) and nis_dof (T,) of the heaviest hypothesis.
    Final state (after resampling): poses (N, 3); maps means (N, L, 2), covs
    (N, L, 2, 2), active (N, L) bool, seen and missed (N, L) int (free slots
    zero); map_index: the drawn particle of highest hypothesis weight;
    overflow: new landmarks dropped for lack of a free slot (per step, the
    most any drawn hypothesis dropped)."""

    pose_mean: np.ndarray
    pose_cov: np.ndarray
    log_likelihood: np.ndarray
    ess: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    poses: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    active: np.ndarray
    seen: np.ndarray
    missed: np.ndarray
    map_index: int
    overflow: int


class LandmarkMap(NamedTuple):
    """One particle's map: means (L, 2) [m], covs (L, 2, 2), active (L,) bool, seen and missed (L,) int."""

    means: np.ndarray
    covs: np.ndarray
    active: np.ndarray
    seen: np.ndarray
    missed: np.ndarray


class ScanTable(NamedTuple):
    """One particle's scan at its sampled pose, for its K' valid observations.

    log_factor (K', L + 2): log factor of pairing with each slot (-inf: not
    gated or inactive), of NEW and of CLUTTER; nis (K', L) of the gated
    pairings; updated_means (K', L, 2) and updated_covs (L, 2, 2): each
    landmark's EKF posterior after pairing; new_means (K', 2), new_covs
    (K', 2, 2): the landmark each observation starts; in_view (L,) of the
    active landmarks.
    """

    log_factor: np.ndarray
    nis: np.ndarray
    updated_means: np.ndarray
    updated_covs: np.ndarray
    new_means: np.ndarray
    new_covs: np.ndarray
    in_view: np.ndarray


def scan_table(
    sensor: RangeBearing,
    pose: Float[np.ndarray, " 3"],
    landmarks: LandmarkMap,
    z: Float[np.ndarray, "K_valid 2"],
    r: Float[np.ndarray, "2 2"],
    gate: float,
    log_pd: float,
    log_new: float,
    log_clutter: float,
) -> ScanTable:
    """The `ScanTable` of observations z (K', 2) for the map `landmarks` at pose (3,).

    gate: squared Mahalanobis pairing gate; log_pd, log_new, log_clutter: log
    P_D and the log factors of a new landmark and of clutter.
    """
    num_landmarks, k = len(landmarks.active), len(z)
    act = np.flatnonzero(landmarks.active)
    mu, p = landmarks.means[act], landmarks.covs[act]
    zhat, hm, visible = _observe_all(sensor, pose, mu)
    hmt = np.swapaxes(hm, -1, -2)
    s_inv, det = _inverse_2x2(hm @ p @ hmt + r)
    gain = p @ hmt @ s_inv
    a = np.eye(2) - gain @ hm
    p_upd = a @ p @ np.swapaxes(a, -1, -2) + gain @ r @ np.swapaxes(gain, -1, -2)
    nu = z[:, None, :] - zhat[None, :, :]  # (K', J, 2)
    nu[..., 1] = wrap_angle(nu[..., 1])
    nis = np.einsum("kji,jil,kjl->kj", nu, s_inv, nu)
    gated = nis < gate
    log_factor = np.full((k, num_landmarks + 2), -np.inf)
    log_factor[:, act] = np.where(gated, log_pd + -0.5 * (nis + np.log(det) + 2.0 * _LOG_2PI), -np.inf)
    log_factor[:, num_landmarks], log_factor[:, num_landmarks + 1] = log_new, log_clutter
    pair_nis = np.zeros((k, num_landmarks))
    pair_nis[:, act] = np.where(gated, nis, 0.0)
    updated_means = np.zeros((k, num_landmarks, 2))
    updated_means[:, act] = mu + np.einsum("jil,kjl->kji", gain, nu)
    updated_covs = np.zeros((num_landmarks, 2, 2))
    updated_covs[act] = 0.5 * (p_upd + np.swapaxes(p_upd, -1, -2))
    _, new_means, new_covs = birth(sensor, pose, z, r, 1.0)  # the inverse sensor model and Gz R Gz^T
    in_view = np.zeros(num_landmarks, bool)
    in_view[act] = visible
    return ScanTable(log_factor, pair_nis, updated_means, updated_covs, new_means, new_covs, in_view)


def heaviest(values: Float[np.ndarray, " V"], m: int) -> Int[np.ndarray, " _"]:
    """Positions of the m largest of values (V,), by decreasing value, the lower position first on ties (all V when V <= m)."""
    if len(values) > m:
        threshold = np.partition(values, len(values) - m)[len(values) - m]
        above = np.flatnonzero(values > threshold)
        at = np.flatnonzero(values == threshold)[: m - len(above)]
        chosen = np.sort(np.concatenate([above, at]))
    else:
        chosen = np.arange(len(values))
    return chosen[np.argsort(-values[chosen], kind="stable")]


class Hypotheses(NamedTuple):
    """The H <= M live hypotheses of a scan: parent (H,) particle, assignment (H, K') (a slot, NEW or CLUTTER per valid observation), log_weight (H,), nis (H,)."""

    parent: np.ndarray
    assignment: np.ndarray
    log_weight: np.ndarray
    nis: np.ndarray


def hypotheses(log_weights: Float[np.ndarray, " N"], tables: list[ScanTable], max_hypotheses: int) -> Hypotheses:
    """Expand the particles (log_weights (N,), their `ScanTable`s) by the scan's observations in order, keeping the M heaviest children."""
    num_landmarks = tables[0].nis.shape[1]
    children = num_landmarks + 2
    log_factor = np.stack([tb.log_factor for tb in tables])  # (N, K', L + 2)
    pair_nis = np.stack([tb.nis for tb in tables])
    n, k = log_factor.shape[:2]
    parent, log_w, nis = np.arange(n), np.asarray(log_weights, float), np.zeros(n)
    assignment, used = np.zeros((n, 0), int), np.zeros((n, num_landmarks), bool)
    codes = np.concatenate([np.arange(num_landmarks), [NEW, CLUTTER]])
    for obs in range(k):
        candidates = log_w[:, None] + log_factor[parent, obs]
        candidates[:, :num_landmarks][used] = -np.inf  # mutual exclusion within the scan
        flat = np.flatnonzero(candidates > -np.inf)
        values = candidates.ravel()[flat]
        order = heaviest(values, max_hypotheses)
        h, c = np.divmod(flat[order], children)
        parent, log_w = parent[h], values[order]
        pairing = c < num_landmarks
        nis = nis[h] + np.where(pairing, pair_nis[parent, obs, np.minimum(c, num_landmarks - 1)], 0.0)
        assignment = np.concatenate([assignment[h], codes[c][:, None]], axis=1)
        used = used[h]
        used[np.flatnonzero(pairing), c[pairing]] = True
    return Hypotheses(parent, assignment, log_w, nis)


def apply_assignment(
    landmarks: LandmarkMap, table: ScanTable, assignment: Int[np.ndarray, " K_valid"], max_misses: int, min_seen: int
) -> tuple[LandmarkMap, int]:
    """The map after one hypothesis (assignment (K',) over the K' >= 1 valid observations); returns (map, dropped new landmarks).

    Pairings take their EKF posteriors, the NEW observations the free slots in
    slot order; then sightings, misses and deletion (min_seen = 0: none).
    """
    means, covs = landmarks.means.copy(), landmarks.covs.copy()
    paired = np.flatnonzero(assignment >= 0)
    slots = assignment[paired]
    means[slots], covs[slots] = table.updated_means[paired, slots], table.updated_covs[slots]
    wants_new = np.flatnonzero(assignment == NEW)
    free = np.flatnonzero(~landmarks.active)[: len(wants_new)]
    means[free], covs[free] = table.new_means[wants_new[: len(free)]], table.new_covs[wants_new[: len(free)]]
    hit = np.zeros(len(means), bool)
    hit[slots] = hit[free] = True
    created = hit & ~landmarks.active
    active = landmarks.active | hit
    seen = np.where(created, 1, landmarks.seen + hit)
    missed = landmarks.missed
    if min_seen > 0:
        missed = np.where(created, 0, missed + (landmarks.active & table.in_view & ~hit))
        gone = active & (missed >= max_misses) & (seen < min_seen)
        if gone.any():
            active, seen, missed = active & ~gone, np.where(gone, 0, seen), np.where(gone, 0, missed)
            means[gone], covs[gone] = 0.0, 0.0
    return LandmarkMap(means, covs, active, seen, missed), len(wants_new) - len(free)


def _systematic_draws(log_w, uniform, n: int):
    """Indices (n,) into log_w (H,) by systematic resampling, u_k = (k + U) / n (inverse cdf, as in `jaxslam.particles`)."""
    cdf = np.cumsum(np.exp(log_w - log_w.max()))
    cdf /= cdf[-1]
    u = np.minimum((np.arange(n) + uniform) / n, np.nextafter(1.0, 0.0))
    return np.minimum(np.searchsorted(cdf, u, side="right"), len(log_w) - 1)


def mh_fastslam(controls: Float[np.ndarray, "T m"], z: Float[np.ndarray, "T K 2"], valid: Bool[np.ndarray, "T K"],
                prior_mean: Float[np.ndarray, " 3"], prior_cov: Float[np.ndarray, "3 3"], control_cov: Float[np.ndarray, "m m"],
                meas_cov: Float[np.ndarray, "2 2"], init_noise: Float[np.ndarray, "N 3"], step_noise: Float[np.ndarray, "T N m"],
                resample_uniforms: Float[np.ndarray, " T"], *,
                motion: MotionModel, sensor: SensorModel, num_landmarks: int, dt: float, max_hypotheses: int, gate_confidence: float = 0.99,
                detection_prob: float = 1.0, clutter_rate: float = 0.0, new_landmark_weight: float | None = None, max_misses: int = 3,
                min_seen: int = 3) -> MHFastSLAMResult:  # fmt: skip
    """Filter one run: controls (T, m), z (T, K, 2), valid (T, K); noise as in the module docstring.

    Options as in `jaxslam.filters.mh_fastslam.MHFastSLAMConfig` (systematic
    resampling): num_landmarks L per particle, max_hypotheses M >= N,
    gate_confidence of the chi-square pairing gate (2 dof), detection_prob
    P_D, clutter_rate (mean points per scan), new_landmark_weight (None:
    N(d; 0, R) at d^T R^-1 d = 25), max_misses and min_seen. Returns an `MHFastSLAMResult`.
    """
    if not isinstance(sensor, RangeBearing):
        raise ValueError(f"the NumPy reference has no {type(sensor).__name__} sensor (range_bearing)")
    n = len(step_noise[0])
    if max_hypotheses < n:
        raise ValueError(f"max_hypotheses ({max_hypotheses}) must be at least the number of particles ({n})")
    if not 0.0 < detection_prob <= 1.0:
        raise ValueError(f"detection_prob must lie in (0, 1], got {detection_prob!r}")
    if not (math.isfinite(clutter_rate) and clutter_rate >= 0.0):
        raise ValueError(f"clutter_rate must be a finite number >= 0, got {clutter_rate!r}")
    q, r = np.asarray(control_cov, float), np.asarray(meas_cov, float)
    gate = float(stats.chi2.ppf(gate_confidence, 2))
    if new_landmark_weight is None:
        # log N(d; 0, R) at d^T R^-1 d = 25, the constants summed first (the rounding of the compiled JAX filter)
        log_new = -0.5 * (math.log(r[0, 0] * r[1, 1] - (0.5 * (r[0, 1] + r[1, 0])) ** 2) + (_NEW_LANDMARK_GATE + 2.0 * _LOG_2PI))
    else:
        log_new = math.log(new_landmark_weight)
    log_clutter = -math.inf if clutter_rate == 0.0 else math.log(clutter_rate / sensor.measurement_space_volume())
    log_pd = math.log(detection_prob)
    chol_q = sampling_factor(q)
    poses = np.asarray(prior_mean, float) + init_noise @ sampling_factor(np.asarray(prior_cov, float)).T
    empty = LandmarkMap(np.zeros((num_landmarks, 2)), np.zeros((num_landmarks, 2, 2)), np.zeros(num_landmarks, bool), np.zeros(num_landmarks, int), np.zeros(num_landmarks, int))
    maps = [empty] * n
    log_w = np.full(n, -math.log(n))
    map_index, overflow = 0, 0
    steps = len(controls)
    pose_mean, pose_cov = np.empty((steps, 3)), np.empty((steps, 3, 3))
    log_lik, ess, nis, nis_dof = np.empty(steps), np.empty(steps), np.empty(steps), np.empty(steps)
    for t in range(steps):
        for i in range(n):
            poses[i] = motion_step(motion, poses[i], controls[t] + chol_q @ step_noise[t, i], dt)[0]
        scan = np.asarray(z[t])[np.asarray(valid[t], bool)]
        if len(scan):
            tables = [scan_table(sensor, poses[i], maps[i], scan, r, gate, log_pd, log_new, log_clutter) for i in range(n)]
            hyp = hypotheses(log_w, tables, max_hypotheses)
        else:
            hyp = Hypotheses(np.arange(n), np.zeros((n, 0), int), log_w, np.zeros(n))
        top = hyp.log_weight.max()
        log_lik[t] = top + math.log(np.sum(np.exp(hyp.log_weight - top)))
        hyp_log_w = hyp.log_weight - log_lik[t]
        w = np.exp(hyp_log_w)
        best = int(np.argmax(hyp_log_w))
        pose_mean[t], pose_cov[t] = _weighted_pose(poses[hyp.parent], np.broadcast_to(np.zeros((3, 3)), (len(w), 3, 3)), w, best)
        ess[t], nis[t], nis_dof[t] = 1.0 / np.sum(w * w), hyp.nis[best], 2.0 * np.sum(hyp.assignment[best] >= 0)

        ancestors = _systematic_draws(hyp_log_w, resample_uniforms[t], n)
        map_index = int(np.argmax(hyp_log_w[ancestors]))
        built, most_dropped = {}, 0
        for a in np.unique(ancestors):
            parent = hyp.parent[a]
            if len(scan):
                built[a], dropped = apply_assignment(maps[parent], tables[parent], hyp.assignment[a], max_misses, min_seen)
                most_dropped = max(most_dropped, dropped)
            else:
                built[a] = maps[parent]  # no observation: no sighting, no miss, nothing to delete
        overflow += most_dropped
        maps = [built[a] for a in ancestors]
        poses = poses[hyp.parent[ancestors]]
        log_w = np.full(n, -math.log(n))
    final = [np.stack(leaves) for leaves in zip(*maps)]
    return MHFastSLAMResult(pose_mean, pose_cov, log_lik, ess, nis, nis_dof, poses, *final, map_index, overflow)


def filter_runs(
    controls: Float[np.ndarray, "R T m"],
    z: Float[np.ndarray, "R T K 2"],
    valid: Bool[np.ndarray, "R T K"],
    prior_means: Float[np.ndarray, "R 3"],
    prior_cov: Float[np.ndarray, "3 3"],
    control_cov: Float[np.ndarray, "m m"],
    meas_cov: Float[np.ndarray, "2 2"],
    *,
    num_particles: int,
    seed: int = 0,
    **options: Any,
) -> tuple[Float[np.ndarray, "R T 3"], Float[np.ndarray, "R T 3 3"]]:
    """`mh_fastslam` on each run in turn (inputs with a leading run axis R, prior_means (R, 3)), noise from NumPy's generator with `seed`.

    options: the keyword options of `mh_fastslam` (motion, sensor,
    num_landmarks, dt, max_hypotheses, ...). Returns (pose_mean (R, T, 3), pose_cov (R, T, 3, 3)).
    """
    rng = np.random.default_rng(seed)
    outs = []
    for i in range(len(controls)):
        noise = draw_noise(rng, len(controls[i]), num_particles, np.shape(controls)[-1])
        outs.append(mh_fastslam(controls[i], z[i], valid[i], prior_means[i], prior_cov, control_cov, meas_cov, *noise, **options))
    return np.stack([o.pose_mean for o in outs]), np.stack([o.pose_cov for o in outs])
