"""The information of D-SLAM's recast scans in the map's EIF, and the buffer of past scans that
relinearises it.

One scan's map measurement z_map (the robot-independent part of the recast scan,
`jaxslam.filters.dslam_geometry`) adds to the information of the map, linearised at map
coordinates X0 of the scan's features,

    Y += H^T R^-1 H,   y += H^T R^-1 (z_map - H_map(X0) + H X0),   H = d H_map / d X at X0

(Eq. 10). The paper's static EIF linearises each scan once, at the estimate of its own step.
When the mean later moves far (a loop closure), those linearisation points are stale and Y
holds information the scans do not carry: the filter is overconfident. The buffer keeps each
scan (its z_new, the whitener of its z_map covariance, labels, usable slots, the coordinates it
was last linearised at and its term in Y and y there), so that a scan whose features moved more
than a threshold can be relinearised at the current estimate: its old term is taken out of Y
and y and its term at the current estimate put in. Relinearising every scan and recovering the mean is one
Gauss-Newton iteration of the batch least-squares problem of all the scans' z_map; the entries
of Y touched are those the scan touched before, so Y keeps the co-observation pattern.

Shapes: B buffer capacity, K observation slots, L map capacity; lengths [m], angles [rad].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import DTypeLike
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxslam.filters.dslam_geometry import (
    coordinates_jacobian,
    coordinates_to_point,
    map_rows,
    placeholder_points,
    relative_jacobian,
    relative_measurements,
)
from jaxslam.linalg import cholesky, solve_lower, wrap_angle


class ScanBuffer(NamedTuple):
    """The scans kept for relinearisation (the first B used for mapping, in order).

    z_new (B, K, 2) each ordered scan recast; whitener (B, 2K, 2K) `map_whitener` of its
    covariance; labels (B, K) int32; valid (B, K) its usable slots; lin (B, K, 2) the map
    coordinates of each slot's feature at which the scan's term in Y and y was last linearised;
    matrix (B, 2K, 2K), vector (B, 2K) that term (`scan_information`); scans () int32 the scans
    used for mapping so far (those beyond B stay linearised once); relinearised () int32 scan
    relinearisations so far.
    """

    z_new: jax.Array
    whitener: jax.Array
    labels: jax.Array
    valid: jax.Array
    lin: jax.Array
    matrix: jax.Array
    vector: jax.Array
    scans: jax.Array
    relinearised: jax.Array


def empty_buffer(capacity: int, slots: int, dtype: DTypeLike) -> ScanBuffer:
    """A buffer of `capacity` scans of `slots` slots holding none."""
    b, k = capacity, slots
    return ScanBuffer(
        z_new=jnp.zeros((b, k, 2), dtype),
        whitener=jnp.broadcast_to(jnp.eye(2 * k, dtype=dtype), (b, 2 * k, 2 * k)),
        labels=jnp.zeros((b, k), jnp.int32),
        valid=jnp.zeros((b, k), bool),
        lin=jnp.zeros((b, k, 2), dtype),
        matrix=jnp.zeros((b, 2 * k, 2 * k), dtype),
        vector=jnp.zeros((b, 2 * k), dtype),
        scans=jnp.zeros((), jnp.int32),
        relinearised=jnp.zeros((), jnp.int32),
    )


def block_diagonal(blocks: Float[Array, "K a b"]) -> Float[Array, "Ka Kb"]:
    """The block-diagonal matrix (K a, K b) of K blocks (a, b)."""
    k, a, b = blocks.shape
    return jnp.einsum("kab,kl->kalb", blocks, jnp.eye(k, dtype=blocks.dtype)).reshape(k * a, k * b)


def map_whitener(cov: Float[ArrayLike, "2K 2K"], valid: Bool[ArrayLike, " K"]) -> Float[Array, "2K 2K"]:
    """W = C^-1 (2K, 2K), C the lower Cholesky factor of the z_map rows of a recast scan's
    covariance cov (2K, 2K) with usable slots valid (K,), identity on the other rows (all of
    them without two slots): W^T W = R_map^-1, and W e is a whitened residual. Computed once per
    scan by substitution, so that every linearisation of the scan whitens by a matrix product."""
    rows = map_rows(valid).reshape(-1)
    eye = jnp.eye(rows.shape[0], dtype=jnp.result_type(cov, float))
    return solve_lower(cholesky(jnp.where(rows[:, None] & rows[None, :], jnp.asarray(cov), eye)), eye)


def entry_index(labels: Int[ArrayLike, " K"], valid: Bool[ArrayLike, " K"], estimated: Bool[ArrayLike, "L 2"]) -> Int[Array, " 2K"]:
    """The entries of the map's Y and y (2K,) of a scan's slots (row-major: slot k's x or alpha at
    2k); 2L (out of range: dropped by a scatter) for unusable slots and the entries the frame fixes."""
    labels, estimated = jnp.asarray(labels), jnp.asarray(estimated, bool)
    cols = (estimated[labels] & jnp.asarray(valid, bool)[:, None]).reshape(-1)
    return jnp.where(cols, (2 * labels[:, None] + jnp.arange(2)).reshape(-1), 2 * estimated.shape[0])


def scan_information(
    z_new: Float[ArrayLike, "K 2"],
    whitener: Float[ArrayLike, "2K 2K"],
    labels: Int[ArrayLike, " K"],
    valid: Bool[ArrayLike, " K"],
    coords: Float[ArrayLike, "K 2"],
    estimated: Bool[ArrayLike, "L 2"],
    coordinates: str,
) -> tuple[Float[Array, "2K 2K"], Float[Array, " 2K"]]:
    """One scan's term (H^T R^-1 H (2K, 2K), H^T R^-1 (z_map - H_map(X0) + H X0) (2K,)) in the
    map's Y and y, over the entries `entry_index` gives, linearised at the map coordinates X0 =
    coords (K, 2) of its slots' features (`coordinates` "cartesian" or "polar").

    z_new (K, 2) the ordered recast scan, whitener (2K, 2K) `map_whitener` of its covariance,
    labels (K,), valid (K,) its usable slots (fewer than two: a zero term), estimated (L, 2)
    the map's estimated entries (`dslam.entry_mask`). Angle residuals are wrapped.
    """
    z_new, coords, valid = jnp.asarray(z_new), jnp.asarray(coords), jnp.asarray(valid, bool)
    k = z_new.shape[0]
    rows = map_rows(valid).reshape(-1)
    cols = (jnp.asarray(estimated, bool)[jnp.asarray(labels)] & valid[:, None]).reshape(-1)
    points = placeholder_points(coordinates_to_point(coords, coordinates), valid)
    jac = relative_jacobian(points) @ block_diagonal(coordinates_jacobian(coords, coordinates))
    h = jnp.where(rows[:, None] & cols[None, :], jac, 0.0)
    residual = (z_new - relative_measurements(points)).reshape(k, 2)
    residual = jnp.where(rows, residual.at[:, 0].set(wrap_angle(residual[:, 0])).reshape(-1), 0.0)
    whitened = jnp.asarray(whitener) @ jnp.concatenate([h, (residual + h @ coords.reshape(-1))[:, None]], 1)
    a, b = whitened[:, :-1], whitened[:, -1]
    return a.T @ a, a.T @ b


def add_information(
    info_matrix: Float[Array, "2L 2L"], info_vector: Float[Array, " 2L"], index: Int[Array, "*scans 2K"], matrix: Float[Array, "*scans 2K 2K"], vector: Float[Array, "*scans 2K"]
) -> tuple[Float[Array, "2L 2L"], Float[Array, " 2L"]]:
    """(Y, y) with the terms (matrix, vector) of one or more scans added at their entries `index` (`entry_index`)."""
    index = index.reshape(-1, index.shape[-1])
    matrix = matrix.reshape((-1,) + matrix.shape[-2:])
    info_matrix = info_matrix.at[index[:, :, None], index[:, None, :]].add(matrix, mode="drop")
    return info_matrix, info_vector.at[index.reshape(-1)].add(vector.reshape(-1), mode="drop")


def push(buffer: ScanBuffer, scan: ScanBuffer, used: Bool[Array, ""]) -> ScanBuffer:
    """The buffer with a scan appended when it is `used` for mapping; `scan` holds its fields
    z_new .. vector without the buffer axis (its term in Y and y at lin). Counted, but not kept
    once the buffer is full."""
    slot = jnp.where(used, buffer.scans, buffer.labels.shape[0])  # out of range: dropped
    kept = [a.at[slot].set(v, mode="drop") for a, v in zip(buffer[:7], scan[:7])]
    return ScanBuffer(*kept, buffer.scans + used.astype(jnp.int32), buffer.relinearised)


def moved_scans(buffer: ScanBuffer, rel: Float[ArrayLike, "L 2"], threshold: float, coordinates: str) -> Bool[Array, " B"]:
    """Which kept scans (B,) have a feature whose point in the common frame at the map's current
    coordinates rel (L, 2) lies more than `threshold` [m] from its point at the scan's linearisation."""
    kept = jnp.arange(buffer.labels.shape[0]) < buffer.scans
    now = coordinates_to_point(jnp.asarray(rel)[buffer.labels], coordinates)
    shift = jnp.sum((now - coordinates_to_point(buffer.lin, coordinates)) ** 2, -1)
    return kept & jnp.any(buffer.valid & (shift > threshold**2), -1)


def relinearise(
    info_matrix: Float[Array, "2L 2L"],
    info_vector: Float[Array, " 2L"],
    buffer: ScanBuffer,
    rel: Float[Array, "L 2"],
    estimated: Bool[Array, "L 2"],
    moved: Bool[Array, " B"],
    coordinates: str,
) -> tuple[Float[Array, "2L 2L"], Float[Array, " 2L"], ScanBuffer]:
    """(Y, y, buffer) with the `moved` (B,) kept scans relinearised at the map's coordinates rel
    (L, 2): each one's term at its linearisation point replaced by its term at rel, and rel taken
    as its new linearisation point. The other scans' terms are untouched (exactly)."""
    now = rel[buffer.labels]
    matrix, vector = jax.vmap(scan_information, (0, 0, 0, 0, 0, None, None))(buffer.z_new, buffer.whitener, buffer.labels, buffer.valid, now, estimated, coordinates)
    index = jax.vmap(entry_index, (0, 0, None))(buffer.labels, buffer.valid, estimated)
    index = jnp.where(moved[:, None], index, 2 * rel.shape[0])  # the scans not moved add nothing
    info_matrix, info_vector = add_information(info_matrix, info_vector, index, matrix - buffer.matrix, vector - buffer.vector)
    keep = lambda new, old: jnp.where(moved.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)  # noqa: E731
    buffer = buffer._replace(
        lin=keep(now, buffer.lin), matrix=keep(matrix, buffer.matrix), vector=keep(vector, buffer.vector),
        relinearised=buffer.relinearised + jnp.sum(moved).astype(jnp.int32),
    )  # fmt: skip
    return info_matrix, info_vector, buffer
