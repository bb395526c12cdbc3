"""Gaussian-mixture PHD of a static landmark map seen from one known pose.

The PHD (first moment) of the map's random finite set is the mixture
v(m) = sum_j w_j N(m; mu_j, P_j) (Adams, Vo, Mahler and Mullane, "SLAM gets
a PHD", Eq. 17); its mass sum_j w_j is the expected number of landmarks. A
mixture has a fixed capacity C: weights (C,), means (C, 2) [m], covs
(C, 2, 2) [m^2]; a zero weight marks an empty slot (its mean and cov are
zero and never produce NaN, in values or gradients).

The pieces of the GM-PHD filter (Vo and Ma 2006) for one pose X, in the
vocabulary of multi-object tracking (predict, update, reduce):
- birth (`birth_mixture`): one component per measurement z of a scan, weight
  `birth_weight`, mean from the inverse sensor model, cov Gz R Gz^T. The map
  is static, so the prediction is the previous mixture plus the birth
  (tutorial Eq. 20, `concatenate`).
- update (`update`, tutorial Eq. 21): with P_D,j the detection probability at
  the component mean (the field of view and range of the sensor) and
  q_j(z) = N(z; h(X, mu_j), S_j), S_j = Hm P_j Hm^T + R, the updated PHD is
  the undetected part (1 - P_D,j) w_j N(m; mu_j, P_j) plus, per measurement z,
  the EKF-updated components with weights
      P_D,j w_j q_j(z) / (c(z) + sum_i P_D,i w_i q_i(z)),
  c(z) the clutter intensity. With a gate G, q_j(z) is taken as 0 for the
  pairs with squared Mahalanobis distance nu^T S_j^-1 nu > G (ellipsoidal
  gating; G = inf keeps every pair); a measurement that no in-view
  component gates is unassociated (the birth of RB-PHD-SLAM). Its predicted
  and updated masses weight the trajectory particles of RB-PHD-SLAM.
- reduction (`reduce`, Vo and Ma's Table II): prune components of weight
  <= `prune_threshold`; greedy merge: take the heaviest remaining component
  j, merge every remaining i with (mu_i - mu_j)^T P^-1 (mu_i - mu_j) <=
  `merge_threshold` into one component of the summed weight, the weighted
  mean and the weighted covariance (spread included), repeat until none is
  left; keep the `capacity` heaviest merged components. P is the
  candidate's covariance P_i (merge_metric="candidate", Vo and Ma) or the
  cluster head's P_j (merge_metric="head", as PHD-SLAM 3.0's
  `hypothesisReductionAlgorithm.m`, lines 82-88, does).
The greedy choice of clusters runs in a `lax.while_loop` on stop-gradient
values (an integer decision, constant almost everywhere) until every
survivor is merged, so it equals the plain algorithm; the merged
components are then weighted sums of the inputs, so gradients flow through
weights, means and covariances.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp
from jax.typing import DTypeLike
from jaxtyping import Array, ArrayLike, Bool, Float

from jaxslam.linalg import joseph_update, safe_inverse_2x2, symmetrize
from jaxslam.models.sensors import SensorModel, detection_probability
from jaxslam.particles.landmarks import landmark_init, log_normal_2d

MERGE_METRICS = ("candidate", "head")
"""Whose covariance measures the merge distance: each candidate's P_i, or the cluster head's P_j."""

LANDMARK_WEIGHT = 0.5
"""A merged component of at least this weight stands for a landmark
(Vo and Ma's state extraction threshold); the cap dropping one is overflow."""


class GaussianMixture(NamedTuple):
    """A PHD over the plane: weights (C,), means (C, 2) [m], covs (C, 2, 2); weight 0 = empty."""

    weights: jax.Array
    means: jax.Array
    covs: jax.Array


class PHDUpdate(NamedTuple):
    """The updated PHD of one scan (before reduction) and the masses of the particle weights.

    mixture: J (1 + K) components, the J undetected ones first, then J per
    measurement slot (slot-major); predicted_mass (): sum of the J predicted
    weights (m_k|k-1); updated_mass (): sum of the updated weights (m_k|k);
    detected_mass (): sum_j P_D,j w_j, the expected number of landmark
    detections; denominators (K,): c(z) + sum_j P_D,j w_j q_j(z) per slot
    (1 at an empty slot); associated (K,) bool: valid slots that some
    in-view component of positive weight gates.
    """

    mixture: GaussianMixture
    predicted_mass: jax.Array
    updated_mass: jax.Array
    detected_mass: jax.Array
    denominators: jax.Array
    associated: jax.Array


class Reduction(NamedTuple):
    """A reduced mixture (capacity components, heaviest first, then empty slots).

    capped_mass (): total weight of the merged components the capacity cap
    dropped; capped_landmarks () int32: how many of them weighed at least
    `LANDMARK_WEIGHT`; capped_components () int32: how many there were.
    """

    mixture: GaussianMixture
    capped_mass: jax.Array
    capped_landmarks: jax.Array
    capped_components: jax.Array


def empty_mixture(capacity: int, dtype: DTypeLike = float) -> GaussianMixture:
    """A mixture of `capacity` empty slots."""
    return GaussianMixture(jnp.zeros(capacity, dtype), jnp.zeros((capacity, 2), dtype), jnp.zeros((capacity, 2, 2), dtype))


def mixture_mass(mixture: GaussianMixture) -> Float[Array, "*batch"]:
    """() the expected number of landmarks, sum of the weights."""
    return jnp.sum(mixture.weights, axis=-1)


def concatenate(*mixtures: GaussianMixture) -> GaussianMixture:
    """The components of all `mixtures` in order (the sum of their PHDs)."""
    return GaussianMixture(*(jnp.concatenate(leaves, axis=0) for leaves in zip(*mixtures)))


def _safe_log(x):
    """log x with log 0 = -inf and finite gradients at 0."""
    positive = x > 0
    return jnp.where(positive, jnp.log(jnp.where(positive, x, 1.0)), -jnp.inf)


def birth_mixture(
    sensor: SensorModel,
    pose: Float[Array, " D"],
    z: Float[Array, "K 2"],
    valid: Bool[Array, " K"],
    meas_cov: Float[Array, "2 2"],
    birth_weight: Float[ArrayLike, ""],
) -> GaussianMixture:
    """Birth PHD of a scan taken at `pose` (D,): z (K, 2), valid (K,) -> K components.

    Component k: weight `birth_weight` (0 for an empty slot), mean
    sensor.inverse(pose, z_k), cov Gz R Gz^T (R = meas_cov (2, 2)).
    """
    means, covs = jax.vmap(functools.partial(landmark_init, sensor, pose, meas_cov))(z)
    weights = jnp.where(valid, birth_weight, 0.0).astype(means.dtype)
    return GaussianMixture(weights, means * valid[:, None], covs * valid[:, None, None])


def detection_probabilities(sensor: SensorModel, pose: Float[Array, " D"], means: Float[Array, "C 2"], detection_prob: Float[ArrayLike, ""]) -> Float[Array, " C"]:
    """(C,) P_D at each component mean from `pose`: `detection_prob` in view, 0 outside."""
    return jax.vmap(lambda m: detection_probability(sensor, pose, m, detection_prob))(means)


def measurement_log_likelihood(
    sensor: SensorModel, pose: Float[Array, " D"], m: Float[Array, " 2"], z: Float[Array, " 2"], meas_cov: Float[Array, "2 2"]
) -> Float[Array, ""]:
    """() log g(z | m, X) = log N(residual(z, h(X, m)); 0, R) of one measurement z (2,)."""
    r_inv, det = safe_inverse_2x2(meas_cov)
    nu = sensor.residual(z, sensor.h(pose, m))
    return log_normal_2d(nu @ r_inv @ nu, jnp.log(det))


def update(
    sensor: SensorModel,
    pose: Float[Array, " D"],
    predicted: GaussianMixture,
    z: Float[Array, "K 2"],
    valid: Bool[Array, " K"],
    meas_cov: Float[Array, "2 2"],
    detection_prob: Float[ArrayLike, ""],
    clutter_intensity: Float[ArrayLike, ""],
    gate: float = math.inf,
) -> PHDUpdate:
    """GM-PHD update of the predicted mixture (J components) with one scan at a known pose.

    pose (D,); z (K, 2), valid (K,); meas_cov R (2, 2); detection_prob P_D
    inside the field of view; clutter_intensity c(z) [1 / measurement-space
    volume], constant over the field of view (0 is allowed: a measurement no
    component explains then adds nothing); gate G: the pairs with squared
    Mahalanobis distance > G get q_j(z) = 0 (inf: none). EKF linearisation
    at each component mean, Joseph-form covariances.
    """
    w, mu, p = predicted
    pd = detection_probabilities(sensor, pose, mu, detection_prob)
    zhat = jax.vmap(sensor.h, (None, 0))(pose, mu)  # (J, 2)
    hm = jax.vmap(lambda m: sensor.jacobians(pose, m)[1])(mu)  # (J, 2, 2)
    s = symmetrize(hm @ p @ jnp.swapaxes(hm, -1, -2) + meas_cov)
    s_inv, det = safe_inverse_2x2(s)
    gain = p @ jnp.swapaxes(hm, -1, -2) @ s_inv  # (J, 2, 2)
    p_upd = jax.vmap(joseph_update, (0, 0, 0, None))(p, gain, hm, meas_cov)
    nu = jax.vmap(lambda zh: jax.vmap(lambda zk: sensor.residual(zk, zh))(z))(zhat)  # (J, K, 2)
    maha = jnp.einsum("jki,jil,jkl->jk", nu, s_inv, nu)
    log_q = log_normal_2d(maha, jnp.log(det)[:, None])
    inside = maha <= gate  # (J, K)
    numer = jnp.where(inside, (pd * w)[:, None] * jnp.exp(log_q), 0.0)  # (J, K)
    associated = valid & jnp.any(inside & (pd * w > 0)[:, None], axis=0)
    denom = clutter_intensity + jnp.sum(numer, axis=0)  # (K,)
    use = valid & (denom > 0)
    w_det = jnp.where(use[None, :], numer / jnp.where(use, denom, 1.0)[None, :], 0.0)
    mu_det = mu[:, None, :] + jnp.einsum("jil,jkl->jki", gain, nu)  # (J, K, 2)
    j, k = w.shape[0], z.shape[0]
    detected = GaussianMixture(
        w_det.T.reshape(k * j),
        jnp.swapaxes(mu_det, 0, 1).reshape(k * j, 2),
        jnp.broadcast_to(p_upd, (k, j, 2, 2)).reshape(k * j, 2, 2),
    )
    mixture = concatenate(GaussianMixture((1.0 - pd) * w, mu, p), detected)
    return PHDUpdate(mixture, jnp.sum(w), jnp.sum(mixture.weights), jnp.sum(pd * w), jnp.where(valid, denom, 1.0), associated)


def log_density(mixture: GaussianMixture, x: Float[Array, " 2"]) -> Float[Array, ""]:
    """log v(x) of the PHD at a point x (2,); -inf for an empty mixture."""
    w, mu, p = mixture
    present = w > 0
    p_safe = jnp.where(present[:, None, None], p, jnp.eye(2, dtype=p.dtype))
    p_inv, det = safe_inverse_2x2(p_safe)
    d = x - mu
    log_n = log_normal_2d(jnp.einsum("ci,cij,cj->c", d, p_inv, d), _safe_log(det))
    terms = jnp.where(present, _safe_log(w) + log_n, -jnp.inf)
    anything = jnp.any(present)
    return jnp.where(anything, logsumexp(jnp.where(anything, terms, 0.0)), -jnp.inf)


class _Clusters(NamedTuple):
    """Result of the greedy clustering of n components, keeping the heaviest `capacity` clusters.

    pick (n,) int32: the cluster (pick index) of each component, -1 if pruned;
    kept_pick (capacity,) int32: the kept clusters, heaviest first (on ties the
    earlier pick), -1 for an empty slot; kept_weight (capacity,); kept_centre
    (capacity, 2): mean of each kept cluster's first component; total ():
    weight of all clusters; heavy () int32: clusters of weight >= LANDMARK_WEIGHT;
    count () int32: clusters.
    """

    pick: jax.Array
    kept_pick: jax.Array
    kept_weight: jax.Array
    kept_centre: jax.Array
    total: jax.Array
    heavy: jax.Array
    count: jax.Array


def _greedy_clusters(weights, means, p_inv, remaining, merge_threshold, capacity: int, head_metric: bool) -> _Clusters:
    """Vo and Ma's greedy clustering of the `remaining` of n components (stop-gradient inputs).

    The heaviest remaining component j (the first on ties) opens the next
    cluster and takes every remaining i with (mu_i - mu_j)^T P^-1
    (mu_i - mu_j) <= merge_threshold (p_inv (n, 2, 2) the P_i^-1; P = P_j
    with `head_metric`, else P_i); repeat
    until none remains. The `capacity` heaviest clusters are kept on the way:
    a new cluster replaces the lightest kept one (the latest among equals)
    when it is strictly heavier, which keeps the same set as a stable sort.
    """
    n, dtype = weights.shape[0], weights.dtype
    a, b, c = p_inv[:, 0, 0], p_inv[:, 0, 1], p_inv[:, 1, 1]
    x, y = means[:, 0], means[:, 1]
    index = jnp.arange(n)
    slots = jnp.arange(capacity)

    def body(carry):
        remaining, pick, kept_pick, kept_weight, kept_centre, total, heavy, count = carry
        j = jnp.argmax(jnp.where(remaining, weights, -jnp.inf))
        dx, dy = x - x[j], y - y[j]
        ma, mb, mc = (a[j], b[j], c[j]) if head_metric else (a, b, c)
        close = ma * dx * dx + 2.0 * mb * dx * dy + mc * dy * dy <= merge_threshold
        members = remaining & (close | (index == j))
        weight = jnp.sum(jnp.where(members, weights, 0.0))
        # the lightest kept slot, the latest pick among equals (an empty slot has weight -1)
        lightest = jnp.argmax(jnp.where(kept_weight == jnp.min(kept_weight), jnp.where(kept_pick < 0, n, kept_pick), -1))
        replace = (slots == lightest) & (weight > kept_weight[lightest])
        kept_pick = jnp.where(replace, count, kept_pick)
        kept_weight = jnp.where(replace, weight, kept_weight)
        kept_centre = jnp.where(replace[:, None], means[j], kept_centre)
        return (remaining & ~members, jnp.where(members, count, pick), kept_pick, kept_weight, kept_centre,
                total + weight, heavy + (weight >= LANDMARK_WEIGHT), count + 1)

    init = (
        remaining,
        jnp.full(n, -1, jnp.int32),
        jnp.full(capacity, -1, jnp.int32),
        jnp.full(capacity, -1.0, dtype),
        jnp.zeros((capacity, 2), means.dtype),
        jnp.zeros((), dtype),
        jnp.zeros((), jnp.int32),
        jnp.zeros((), jnp.int32),
    )
    _, pick, kept_pick, kept_weight, kept_centre, total, heavy, count = lax.while_loop(lambda carry: jnp.any(carry[0]), body, init)
    order = jnp.lexsort((jnp.where(kept_pick < 0, n, kept_pick), -kept_weight))
    kept_pick, kept_weight, kept_centre = kept_pick[order], jnp.maximum(kept_weight[order], 0.0), kept_centre[order]
    return _Clusters(pick, kept_pick, kept_weight, kept_centre, total, heavy, count)


def _slots(clusters: _Clusters, capacity: int):
    """(n,) int32 kept slot of each component, -1 when its cluster is not kept (or it was pruned)."""
    n = clusters.pick.shape[0]
    slot_of_pick = jnp.full(n, -1, jnp.int32).at[clusters.kept_pick].set(jnp.arange(capacity, dtype=jnp.int32), mode="drop")
    return jnp.where(clusters.pick >= 0, slot_of_pick[jnp.maximum(clusters.pick, 0)], -1)


def reduce(mixture: GaussianMixture, capacity: int, prune_threshold: float, merge_threshold: float, merge_metric: str = "candidate") -> Reduction:
    """Prune, greedy-merge and cap a mixture of M components to `capacity` slots.

    Vo and Ma's reduction: the components of weight > `prune_threshold` are
    clustered greedily (`merge_threshold` on the squared Mahalanobis distance
    in the metric of the candidate's covariance, or with merge_metric="head"
    of the cluster head's); the merged component of a
    cluster L has weight W = sum_L w_i, mean sum_L w_i mu_i / W and cov
    sum_L w_i (P_i + (mu - mu_i)(mu - mu_i)^T) / W; the `capacity` heaviest
    are kept (on ties the earlier pick), heaviest first, then empty slots.
    The clustering runs on stop-gradient values; when at most 2 capacity
    components survive the pruning it runs on those alone (gathered in index
    order: the same picks on shorter arrays), otherwise on all M. Sums are
    taken about each cluster's first mean, so float32 keeps the covariances'
    digits.
    """
    if merge_metric not in MERGE_METRICS:
        raise ValueError(f"merge_metric must be one of {MERGE_METRICS}, got {merge_metric!r}")
    head = merge_metric == "head"
    m = mixture.weights.shape[0]
    if m < capacity:
        mixture = concatenate(mixture, empty_mixture(capacity - m, mixture.weights.dtype))
        m = capacity
    w, mu, p = jax.tree.map(lax.stop_gradient, mixture)
    survivors = w > prune_threshold
    p_inv, _ = safe_inverse_2x2(jnp.where(survivors[:, None, None], p, jnp.eye(2, dtype=p.dtype)))
    buffer = min(2 * capacity, m)
    if buffer == m:
        clusters = _greedy_clusters(w, mu, p_inv, survivors, merge_threshold, capacity, head)
        slot = _slots(clusters, capacity)
    else:
        fits = jnp.sum(survivors) <= buffer
        index = jnp.nonzero(survivors, size=buffer, fill_value=m)[0]
        gather = jnp.minimum(index, m - 1)
        short = _greedy_clusters(w[gather], mu[gather], p_inv[gather], (index < m) & fits, merge_threshold, capacity, head)
        full = _greedy_clusters(w, mu, p_inv, survivors & ~fits, merge_threshold, capacity, head)  # no pass when it fits
        slot_short = jnp.full(m, -1, jnp.int32).at[index].set(_slots(short, capacity), mode="drop")
        slot = jnp.where(fits, slot_short, _slots(full, capacity))
        clusters = jax.tree.map(lambda a, b: jnp.where(fits, a, b), short._replace(pick=None), full._replace(pick=None))
    centre = clusters.kept_centre
    capped_mass = clusters.total - jnp.sum(clusters.kept_weight)
    heavy = (clusters.heavy - jnp.sum(clusters.kept_weight >= LANDMARK_WEIGHT)).astype(jnp.int32)
    dropped = (clusters.count - jnp.sum(clusters.kept_pick >= 0)).astype(jnp.int32)

    # differentiable merge of the kept clusters, about their (constant) centres
    w, mu, p = mixture
    d = mu - centre[jnp.maximum(slot, 0)]
    segment = jnp.where(slot >= 0, slot, capacity)
    sums = jax.ops.segment_sum(
        jnp.concatenate([w[:, None], w[:, None] * d, (w[:, None, None] * (p + d[:, :, None] * d[:, None, :])).reshape(m, 4)], axis=1),
        segment,
        capacity + 1,
    )[:capacity]
    weight = sums[:, 0]
    used = weight > 0
    safe = jnp.where(used, weight, 1.0)[:, None]
    delta = sums[:, 1:3] / safe
    mean = jnp.where(used[:, None], centre + delta, 0.0)
    second = (sums[:, 3:] / safe).reshape(capacity, 2, 2)
    cov = symmetrize(second - delta[:, :, None] * delta[:, None, :]) * used[:, None, None]
    return Reduction(GaussianMixture(weight, mean, cov), capped_mass, heavy, dropped)


def extract(mixture: GaussianMixture) -> Bool[Array, " C"]:
    """(C,) bool: the round(mass) heaviest non-empty components (on ties the first).

    The landmark estimate of a PHD: as many landmarks as its rounded mass,
    at the means of the heaviest components.
    """
    w = lax.stop_gradient(mixture.weights)
    count = jnp.round(jnp.sum(w))
    order = jnp.argsort(-w, stable=True)
    rank = jnp.zeros(w.shape[0], jnp.int32).at[order].set(jnp.arange(w.shape[0], dtype=jnp.int32))
    return (rank < count) & (w > 0)
