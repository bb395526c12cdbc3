"""EKF-SLAM with unknown data association: from the filter's state to labels.

After the prediction, every active landmark's predicted observation zhat_i,
its Jacobians and the cross-covariance C[i, j] = H_i P H_j^T of all predicted
observations are formed from the EKF state; nearest neighbour or JCBB
(`jaxslam.association`) assigns the scan; the assignment becomes the labels
that EKF-SLAM's known-association update and augmentation consume:
a paired observation gets its landmark's slot, a NEW one the next free slot
(counted as overflow when the map is full), a rejected one -1.

Landmark management for non-static scenes (SLAM lecture notes, "Non-static
environment": delete landmarks that have a measurement prediction but are not
matched for a while), both rules optional:
- a landmark predicted inside the field of view on a scan (a step with at
  least one observation) but not matched counts a miss; a match resets the
  count; after `max_misses` consecutive misses it is deleted;
- a landmark is tentative until it has been matched `confirm_after` times;
  a tentative landmark is deleted at its first miss.
Deleted landmarks free their slot (zero mean, zero covariance rows).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PyTree

from jaxslam.association import BAILEY_GATE_AUGMENT, NEW, chi2_gate, jcbb, nearest_neighbour, pairwise_mahalanobis_sq, unpaired_labels
from jaxslam.models.sensors import SensorModel
from jaxslam.types import Observations

GATE_ACCEPT_99 = chi2_gate(0.99)
"""chi2.ppf(0.99, 2) = 9.21: the default pairing gate."""


@dataclasses.dataclass(frozen=True)
class AssociationConfig:
    """Static choices of the association step.

    method: "nn" (nearest neighbour with mutual exclusion) or "jcbb";
    gate_accept: squared Mahalanobis gate for pairing (default the 99 %
    chi-square quantile with 2 dof, 9.21; Bailey's simulator, and `webmap`'s
    default, 4.0, which turns away 13.5 % of correct pairings);
    gate_new: an unpaired observation farther than this from every landmark
    creates one (25.0, as Bailey's), otherwise it is ignored;
    jcbb_confidence: joint-compatibility chi-square confidence; jcbb_max_nodes:
    search effort bound per scan; jcbb_candidates: JCBB searches only the
    landmarks individually compatible with some observation of the scan, at
    most this many (those of smallest distance); the result is exact while no
    more are compatible, and a scan with more counts as truncated; max_misses (0 = never delete) and
    confirm_after (0 = no tentative stage): landmark management, see module doc.
    """

    method: str = "nn"
    gate_accept: float = GATE_ACCEPT_99
    gate_new: float = BAILEY_GATE_AUGMENT
    jcbb_confidence: float = 0.99
    jcbb_max_nodes: int = 5000
    jcbb_candidates: int = 24
    max_misses: int = 0
    confirm_after: int = 0

    def __post_init__(self):
        if self.method not in ("nn", "jcbb"):
            raise ValueError(f"association method must be 'nn' or 'jcbb', got {self.method!r}")
        if not 0 < self.gate_accept <= self.gate_new:
            raise ValueError(f"gates must satisfy 0 < gate_accept <= gate_new, got {self.gate_accept}, {self.gate_new}")
        if self.max_misses < 0 or self.confirm_after < 0 or self.jcbb_max_nodes < 1 or self.jcbb_candidates < 1:
            raise ValueError("max_misses and confirm_after must be >= 0, jcbb_max_nodes and jcbb_candidates >= 1")


def _observation_jacobians(mean, active, sensor, d: int, num_landmarks: int):
    """zhat (L, 2), Hx (L, 2, D), Hm (L, 2, 2) of every map slot at `mean` (zero Jacobians for inactive slots)."""
    x = mean[:d]
    m = mean[d:].reshape(num_landmarks, 2)
    zhat = jax.vmap(sensor.h, (None, 0))(x, m)
    hx, hm = jax.vmap(sensor.jacobians, (None, 0))(x, m)  # (L, 2, D), (L, 2, 2)
    w = active.astype(mean.dtype)[:, None, None]
    return zhat, hx * w, hm * w


def own_innovation_covariances(
    hx: Float[Array, "M 2 D"],
    hm: Float[Array, "M 2 2"],
    slots: Int[Array, " M"],
    cov: Float[Array, "n n"],
    vehicle_rows: Float[Array, "D n"],
    d: int,
    num_landmarks: int,
) -> Float[Array, "M 2 2"]:
    """H_i P H_i^T (M, 2, 2) of M predicted observations without the cross terms, O(M D^2).

    hx (M, 2, D), hm (M, 2, 2): their Jacobians; slots (M,) int: the map
    slots they observe; cov (n, n) whose vehicle rows are vehicle_rows (D, n)
    (a prediction written lazily: the map block is cov's own).
    """
    p_vv = vehicle_rows[:, :d]
    p_vm = vehicle_rows[:, d:].reshape(d, num_landmarks, 2)[:, slots].transpose(1, 0, 2)  # (M, D, 2)
    p_mm = cov[d:, d:].reshape(num_landmarks, 2, num_landmarks, 2)[slots, :, slots, :]  # (M, 2, 2)
    cross = jnp.einsum("iad,idb,icb->iac", hx, p_vm, hm)
    return jnp.einsum("iad,de,ice->iac", hx, p_vv, hx) + cross + cross.transpose(0, 2, 1) + jnp.einsum("iab,ibe,ice->iac", hm, p_mm, hm)


def innovation_blocks(
    mean: Float[Array, " n"],
    cov: Float[Array, "n n"],
    active: Bool[Array, " L"],
    sensor: SensorModel,
    d: int,
    num_landmarks: int,
    vehicle_rows: Float[Array, "D n"] | None = None,
) -> tuple[Float[Array, "L 2"], Float[Array, "L 2 2"]]:
    """Predicted observations and their own covariances without the cross terms, O(L D^2).

    cov (n, n) whose vehicle rows are `vehicle_rows` (D, n) when given (a
    prediction written lazily). Returns zhat (L, 2) and C_ii (L, 2, 2) = H_i P H_i^T.
    """
    zhat, hx, hm = _observation_jacobians(mean, active, sensor, d, num_landmarks)
    rows = cov[:d] if vehicle_rows is None else vehicle_rows
    return zhat, own_innovation_covariances(hx, hm, jnp.arange(num_landmarks), cov, rows, d, num_landmarks)


def map_predictions(
    mean: Float[Array, " n"],
    cov: Float[Array, "n n"],
    active: Bool[Array, " L"],
    sensor: SensorModel,
    d: int,
    num_landmarks: int,
    vehicle_rows: Float[Array, "D n"] | None = None,
    index: Int[Array, " M"] | None = None,
) -> tuple[Float[Array, "M 2"], Float[Array, "M M 2 2"]]:
    """Predicted observations of map slots and their cross-covariance.

    cov (n, n) whose vehicle rows are `vehicle_rows` (D, n) when given;
    index (M,) int: the slots to predict (default all L), O(M n D + M^2).
    Returns zhat (M, 2) and C (M, M, 2, 2) = H_i P H_j^T (zero for inactive slots).
    """
    zhat, hx, hm = _observation_jacobians(mean, active, sensor, d, num_landmarks)
    index = jnp.arange(num_landmarks) if index is None else index
    zhat, hx, hm = zhat[index], hx[index], hm[index]
    m, n = index.shape[0], cov.shape[0]
    rows = cov[:d] if vehicle_rows is None else vehicle_rows
    map_rows = cov[d:].reshape(num_landmarks, 2, n)[index]  # (M, 2, n)
    if vehicle_rows is not None:
        map_rows = map_rows.at[:, :, :d].set(vehicle_rows[:, d:].reshape(d, num_landmarks, 2)[:, index].transpose(1, 2, 0))
    # rows H_i P (M, 2, n), then C_ij = (H_i P)_vehicle Hx_j^T + (H_i P)_landmark j Hm_j^T
    hp = jnp.einsum("iad,dn->ian", hx, rows) + jnp.einsum("iab,ibn->ian", hm, map_rows)
    hp_map = hp[:, :, d:].reshape(m, 2, num_landmarks, 2)[:, :, index]  # (M, 2, M, 2)
    c = jnp.einsum("iad,jcd->iajc", hp[:, :, :d], hx) + jnp.einsum("iajb,jcb->iajc", hp_map, hm)
    return zhat, c.transpose(0, 2, 1, 3)


def _jcbb_candidates(d2, gate_accept: float, size: int):
    """The `size` slots (size,) closest to any observation (by D2 (K, L)), and
    whether more than `size` are individually compatible with some observation."""
    closest = jnp.min(d2, axis=0, initial=jnp.inf)
    _, index = jax.lax.top_k(-closest, size)
    return index, jnp.sum(closest < gate_accept) > size


def assignment(
    params: PyTree,
    mean: Float[Array, " n"],
    cov: Float[Array, "n n"],
    active: Bool[Array, " L"],
    obs: Observations,
    sensor: SensorModel,
    d: int,
    num_landmarks: int,
    acfg: AssociationConfig,
    vehicle_rows: Float[Array, "D n"] | None = None,
) -> tuple[Int[Array, " K"], Bool[Array, ""]]:
    """The assignment (K,) of the scan `obs` (labels ignored) to the map (a slot, NEW or REJECT), and truncated ().

    cov (n, n) whose vehicle rows are `vehicle_rows` (D, n) when given (the
    prediction); `labels_from_assignment` turns the assignment into labels
    (paired -> landmark slot, NEW -> next free slot, rejected or no room -> -1). Nearest neighbour needs only each landmark's own
    innovation covariance (O(L)); JCBB the cross-covariances of its
    candidates (`AssociationConfig.jcbb_candidates`). `truncated` is True
    when JCBB's search was cut short or it had too many candidates.
    """
    r = params.meas_cov
    zhat, c_diag = innovation_blocks(mean, cov, active, sensor, d, num_landmarks, vehicle_rows)
    d2 = pairwise_mahalanobis_sq(obs.z, obs.valid, zhat, c_diag + r, active, sensor.residual)
    if acfg.method == "nn":
        assoc = nearest_neighbour(d2, obs.valid, acfg.gate_accept, acfg.gate_new)
        truncated = jnp.zeros((), bool)
    else:
        index, too_many = _jcbb_candidates(d2, acfg.gate_accept, min(acfg.jcbb_candidates, num_landmarks))
        zhat_c, c = map_predictions(mean, cov, active, sensor, d, num_landmarks, vehicle_rows, index)
        res = jcbb(
            obs.z,
            obs.valid,
            zhat_c,
            active[index],
            c,
            r,
            residual=sensor.residual,
            confidence=acfg.jcbb_confidence,
            gate_accept=acfg.gate_accept,
            gate_new=acfg.gate_new,
            max_nodes=acfg.jcbb_max_nodes,
        )
        # NEW versus REJECT from the distances to every landmark, not only the candidates
        assoc = jnp.where(res.assoc >= 0, index[jnp.maximum(res.assoc, 0)], unpaired_labels(d2, obs.valid, acfg.gate_new))
        truncated = res.truncated | too_many
    return assoc, truncated


def labels_from_assignment(assoc: Int[Array, " K"], active: Bool[Array, " L"]) -> tuple[Int[Array, " K"], Int[Array, ""]]:
    """Map NN/JCBB output (K,) to slots: NEW observations take free slots in order; (labels (K,), overflow ())."""
    is_new = assoc == NEW
    free = jnp.nonzero(~active, size=active.shape[0], fill_value=active.shape[0])[0]  # free slots, ascending
    rank = jnp.cumsum(is_new) - 1
    slot = free[jnp.clip(rank, 0, active.shape[0] - 1)]
    fits = is_new & (rank < jnp.sum(~active))
    labels = jnp.where(assoc >= 0, assoc, jnp.where(fits, slot, -1)).astype(jnp.int32)
    overflow = jnp.sum(is_new & ~fits).astype(jnp.int32)
    return labels, overflow


def landmark_bookkeeping(
    matches: Int[Array, " L"],
    misses: Int[Array, " L"],
    active: Bool[Array, " L"],
    predicted_in_view: Bool[Array, " L"],
    matched: Bool[Array, " L"],
    scan: Bool[Array, ""],
    acfg: AssociationConfig,
) -> tuple[Int[Array, " L"], Int[Array, " L"], Bool[Array, " L"]]:
    """Update the per-landmark counters; returns (matches, misses, delete (L,) bool)."""
    missed = scan & active & predicted_in_view & ~matched
    matches = jnp.where(matched, matches + 1, matches)
    misses = jnp.where(matched, 0, jnp.where(missed, misses + 1, misses))
    delete = jnp.zeros_like(active)
    if acfg.max_misses > 0:
        delete = delete | (active & (misses >= acfg.max_misses))
    if acfg.confirm_after > 0:
        delete = delete | (missed & (matches < acfg.confirm_after))
    matches = jnp.where(delete, 0, matches)
    misses = jnp.where(delete, 0, misses)
    return matches, misses, delete
