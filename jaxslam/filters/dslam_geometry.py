"""The geometry of D-SLAM: the compact relative map (Eq. 7), its absolute form in the
common frame, and the recast scan (Eqs. 3-6) with its covariance (Sec. IV-B).

Z. Wang, S. Huang, G. Dissanayake, "D-SLAM: decoupled localization and mapping".

The common frame has its origin at feature f1 and its x-axis toward feature f2,
the first two features the robot observes. A feature's relative coordinates
are its polar coordinates in that frame, (alpha_i12 [rad], d_1i [m]): the
angle at f1 from the direction f1 -> f2 and the distance from f1. Over a
fixed capacity of L features the relative map is an (L, 2) array (D-SLAM's map estimates either
these or the Cartesian coordinates in the same frame: `COORDINATES`), row i =
(alpha_i12, d_1i) of the feature labelled i. Three of its entries are fixed by
the frame and are not estimated: both entries of f1 (the origin) and the angle
of f2 (0), which leaves the 2n - 3 quantities of Eq. 7 for n features
(d12, alpha312, d13, ...; here in label order, row by row).

A scan of K slots, ordered so that its two reference features come first, is
recast into z_new (K, 2): slot 0 holds (alpha_r12, d_1r), slot 1 (phi_r12,
d_12), slot j >= 2 (alpha_j12, d_1j), where r is the robot (the origin of the
robot frame), alpha_r12 the angle at f_k1 from f_k1 -> f_k2 to f_k1 -> robot,
d_1r the distance from f_k1 to the robot, and phi_r12 the robot heading
relative to f_k1 -> f_k2. z_rob = (alpha_r12, d_1r, phi_r12) depends on the robot
pose; z_map = (d_12, alpha_312, d_13, ...) (2m - 3 entries for m features) is a
function of the robot-frame points of the features only, so it does not
depend on where the robot is. `recast` applied to map-frame points is the
map measurement model H_map (Eq. 9): its z_map entries are the same
distances and angles among the features.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxslam.analysis.consistency import nees
from jaxslam.linalg import wrap_angle
from jaxslam.models.sensors import RangeBearing, RelativePosition, SensorModel
from jaxslam.types import MapEstimate


def check_sensor(sensor: SensorModel) -> None:
    """ValueError unless the sensor measures robot-frame geometry that `scan_points` can invert
    (RangeBearing with any mounting offset, RelativePosition with frame="robot")."""
    if isinstance(sensor, RangeBearing) or (isinstance(sensor, RelativePosition) and sensor.frame == "robot"):
        return
    raise ValueError(f"D-SLAM recasts robot-frame measurements: it needs a RangeBearing or a robot-frame RelativePosition sensor, got {sensor!r}")


# -- points, polar coordinates, frames ---------------------------------------------


def _direction(v: Float[Array, "*batch 2"]) -> Float[Array, "*batch"]:
    return jnp.arctan2(v[..., 1], v[..., 0])


def _length(v: Float[Array, "*batch 2"]) -> Float[Array, "*batch"]:
    return jnp.sqrt(jnp.sum(v * v, axis=-1))


def _rotation(angle: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch 2 2"]:
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


def polar_to_point(rel: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Points (..., 2) [m] of polar coordinates rel (..., 2) = (angle [rad], distance [m])."""
    rel = jnp.asarray(rel)
    return rel[..., 1:2] * jnp.stack([jnp.cos(rel[..., 0]), jnp.sin(rel[..., 0])], -1)


def polar_jacobian(rel: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2 2"]:
    """d point / d (angle, distance) (..., 2, 2) of `polar_to_point` at rel (..., 2)."""
    rel = jnp.asarray(rel)
    c, s, d = jnp.cos(rel[..., 0]), jnp.sin(rel[..., 0]), rel[..., 1]
    return jnp.stack([jnp.stack([-d * s, c], -1), jnp.stack([d * c, s], -1)], -2)


def point_to_polar(p: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Polar coordinates (angle [rad], distance [m]) (..., 2) of points p (..., 2); (0, 0) at the origin."""
    p = jnp.asarray(p)
    zero = jnp.all(p == 0, axis=-1)
    safe = jnp.where(zero[..., None], jnp.ones_like(p), p)
    return jnp.where(zero[..., None], 0.0, jnp.stack([_direction(safe), _length(safe)], -1))


COORDINATES = ("cartesian", "polar")
"""The coordinates of a feature in the common frame that the map's EIF estimates: "cartesian"
(x_i, y_i) [m], or "polar" (alpha_i12 [rad], d_1i [m]), the relative map of Eq. 7."""


def check_coordinates(coordinates: str) -> None:
    """ValueError unless `coordinates` is one of COORDINATES."""
    if coordinates not in COORDINATES:
        raise ValueError(f"coordinates must be one of {', '.join(map(repr, COORDINATES))}, got {coordinates!r}")


def coordinates_to_point(coords: Float[ArrayLike, "*batch 2"], coordinates: str) -> Float[Array, "*batch 2"]:
    """Points (..., 2) [m] in the common frame of feature coordinates (..., 2) of the kind `coordinates`."""
    return polar_to_point(coords) if coordinates == "polar" else jnp.asarray(coords)


def point_to_coordinates(p: Float[ArrayLike, "*batch 2"], coordinates: str) -> Float[Array, "*batch 2"]:
    """Feature coordinates (..., 2) of the kind `coordinates` of points p (..., 2) [m] in the common frame."""
    return point_to_polar(p) if coordinates == "polar" else jnp.asarray(p)


def coordinates_jacobian(coords: Float[ArrayLike, "*batch 2"], coordinates: str) -> Float[Array, "*batch 2 2"]:
    """d point / d coordinates (..., 2, 2) of `coordinates_to_point` at coords (..., 2)."""
    coords = jnp.asarray(coords)
    if coordinates == "polar":
        return polar_jacobian(coords)
    return jnp.broadcast_to(jnp.eye(2, dtype=coords.dtype), coords.shape + (2,))


def second_entry(coordinates: str) -> int:
    """The estimated entry of f2 (on the +x axis): its distance d_12 (entry 1) in polar
    coordinates, its x (entry 0) in Cartesian ones; the other is fixed at 0."""
    return 1 if coordinates == "polar" else 0


def frame_of(p1: Float[ArrayLike, " 2"], p2: Float[ArrayLike, " 2"]) -> Float[Array, " 3"]:
    """The frame (3,) = (x [m], y [m], heading [rad]) with origin p1 (2,) and x-axis toward p2 (2,)."""
    p1, p2 = jnp.asarray(p1), jnp.asarray(p2)
    return jnp.concatenate([p1, _direction(p2 - p1)[None]])


def points_to_frame(frame: Float[ArrayLike, " 3"], points: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Points (..., 2) given in the outer frame, expressed in `frame` (3,) (a pose in the outer frame)."""
    frame = jnp.asarray(frame)
    return (jnp.asarray(points) - frame[:2]) @ _rotation(frame[2])


def points_from_frame(frame: Float[ArrayLike, " 3"], points: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Points (..., 2) given in `frame` (3,), expressed in the outer frame (inverse of `points_to_frame`)."""
    frame = jnp.asarray(frame)
    return jnp.asarray(points) @ _rotation(frame[2]).T + frame[:2]


def pose_from_frame(frame: Float[ArrayLike, " 3"], pose: Float[ArrayLike, "*batch 3"], cov: Float[ArrayLike, "*batch 3 3"]) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3 3"]]:
    """A pose (..., 3) and its covariance (..., 3, 3) given in `frame` (3,), expressed in the outer frame."""
    frame, pose, cov = jnp.asarray(frame), jnp.asarray(pose), jnp.asarray(cov)
    rot = jnp.zeros((3, 3), cov.dtype).at[:2, :2].set(_rotation(frame[2])).at[2, 2].set(1.0)
    mean = jnp.concatenate([points_from_frame(frame, pose[..., :2]), (pose[..., 2] + frame[2])[..., None]], -1)
    return mean, rot @ cov @ rot.T


def relative_from_absolute(points: Float[ArrayLike, "L 2"], first: Int[ArrayLike, ""], second: Int[ArrayLike, ""]) -> Float[Array, "L 2"]:
    """The relative map (L, 2) of rows (alpha_i12 [rad], d_1i [m]) of absolute points (L, 2) [m],
    with f1 = points[first] and f2 = points[second] (f1's row is (0, 0), f2's (0, d_12))."""
    points = jnp.asarray(points)
    local = points_to_frame(frame_of(points[first], points[second]), points)
    rel = point_to_polar(local)
    return rel.at[first].set(0.0).at[second, 0].set(0.0)


def absolute_from_relative(rel: Float[ArrayLike, "L 2"]) -> Float[Array, "L 2"]:
    """The points (L, 2) [m] of the relative map rel (L, 2) in the common frame (f1 at the origin,
    f2 on the +x axis); the inverse of `relative_from_absolute` up to that frame."""
    return polar_to_point(rel)


# -- maps in the common frame ----------------------------------------------------------


def _marginals(joint: Float[Array, "2L 2L"], num: int) -> Float[Array, "L 2 2"]:
    return jnp.einsum("iaib->iab", joint.reshape(num, 2, num, 2))


def common_frame_map(estimate: MapEstimate, first: Int[ArrayLike, ""], second: Int[ArrayLike, ""]) -> MapEstimate:
    """An absolute map with a joint covariance (e.g. EKF-SLAM's `final_map`, in its world frame)
    expressed in the common frame of its landmarks `first` (f1, the origin) and `second` (x-axis
    toward it), as D-SLAM's: means (L, 2), joint_cov (2L, 2L) by the Jacobian of the transform
    at the means, its marginal blocks as covs (L, 2, 2); active and weights unchanged.
    f1's block is zero and f2's has rank 1 (its y is 0 by construction).
    """
    if estimate.joint_cov is None:
        raise ValueError("the map needs its joint covariance (joint_cov (2L, 2L)) to be transformed into the common frame")
    means = jnp.asarray(estimate.means)
    num = means.shape[0]

    def transform(flat):
        pts = flat.reshape(num, 2)
        return points_to_frame(frame_of(pts[first], pts[second]), pts).reshape(-1)

    flat = means.reshape(-1)
    jac = jax.jacfwd(transform)(flat)
    mask = jnp.repeat(jnp.asarray(estimate.active, bool), 2)
    joint = jnp.where(mask[:, None] & mask[None, :], jac @ jnp.asarray(estimate.joint_cov) @ jac.T, 0.0)
    return MapEstimate(transform(flat).reshape(num, 2), _marginals(joint, num), estimate.active, joint, estimate.weights)


def common_frame_nees(
    estimate: MapEstimate, truth: Float[ArrayLike, "L 2"], first: Int[ArrayLike, ""], second: Int[ArrayLike, ""]
) -> tuple[Float[Array, ""], Int[Array, ""]]:
    """(NEES, dof) of a map in the common frame (means (L, 2), joint_cov (2L, 2L)) against the true
    landmarks (L, 2) in the same frame (`points_to_frame(frame_of(true[first], true[second]), true)`).

    The frame fixes three coordinates exactly (f1's x and y, f2's y): they are left out, so dof =
    2n - 3 for the n active landmarks, and the NEES is that of the other coordinates under
    their joint covariance (a Cholesky solve). Active must include f1 and f2.
    """
    if estimate.joint_cov is None:
        raise ValueError("the common-frame NEES needs the map's joint covariance (joint_cov (2L, 2L))")
    means, truth = jnp.asarray(estimate.means), jnp.asarray(truth)
    num = means.shape[0]
    keep = jnp.repeat(jnp.asarray(estimate.active, bool), 2).at[2 * first].set(False).at[2 * first + 1].set(False).at[2 * second + 1].set(False)
    error = jnp.where(keep, (means - truth).reshape(-1), 0.0)
    cov = jnp.where(keep[:, None] & keep[None, :], jnp.asarray(estimate.joint_cov), jnp.eye(2 * num, dtype=means.dtype))
    return nees(error, cov), jnp.sum(keep).astype(jnp.int32)


# -- the recast scan -----------------------------------------------------------------


def scan_points(sensor: SensorModel, z: Float[ArrayLike, "K 2"]) -> Float[Array, "K 2"]:
    """Robot-frame Cartesian points (K, 2) [m] of the measurements z (K, 2) (Eq. 4): the
    sensor's inverse model at the identity pose (for range-bearing x = r cos(theta), y = r sin(theta))."""
    z = jnp.asarray(z)
    origin = jnp.zeros(3, z.dtype)
    return jax.vmap(lambda zk: sensor.inverse(origin, zk))(z)


def _angle_gradient(v: Float[Array, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """d atan2(v_y, v_x) / d v (..., 2)."""
    return jnp.stack([-v[..., 1], v[..., 0]], -1) / jnp.sum(v * v, axis=-1, keepdims=True)


def _relative_terms(points: Float[Array, "K 2"], robot: bool) -> tuple[Float[Array, "K 2"], Float[Array, "K 2 K 2"]]:
    """(z (K, 2), dz / d points (K, 2, K, 2)): z_new of `recast` with `robot`, else of
    `relative_measurements`. Slot j depends on points 0, 1 and j only: with v = q_j - p1 and
    w = p2 - p1, alpha = angle(v) - angle(w) and d = |v| have d alpha / d q = g(v), d alpha / d p1
    = g(w) - g(v), d alpha / d p2 = -g(w), d d / d q = v / |v| = -d d / d p1, with g(v) =
    (-v_y, v_x) / |v|^2 the gradient of the angle; phi = -angle(w) has g(w) and -g(w)."""
    k = points.shape[0]
    p1, p2 = points[0], points[1]
    own = jnp.arange(k) >= 1
    # slot 0: the robot, at the origin of the frame (without `robot`: p2, a finite placeholder)
    v = jnp.where(own[:, None], points, 0.0 if robot else p2) - p1
    w = p2 - p1
    length = _length(v)
    terms = jnp.stack([wrap_angle(_direction(v) - _direction(w)), length], -1)
    g_v, g_w, u_v = _angle_gradient(v), _angle_gradient(w), v / length[:, None]
    d1 = jnp.stack([g_w - g_v, -u_v], 1)
    d2 = jnp.stack([jnp.broadcast_to(-g_w, (k, 2)), jnp.zeros((k, 2), points.dtype)], 1)
    dq = jnp.stack([g_v, u_v], 1) * own[:, None, None]
    eye = jnp.eye(k, dtype=points.dtype)
    jac = jnp.einsum("jab,l->jalb", d1, eye[0]) + jnp.einsum("jab,l->jalb", d2, eye[1]) + jnp.einsum("jab,jl->jalb", dq, eye)
    if robot:
        terms = terms.at[1, 0].set(wrap_angle(-_direction(w)))
        jac = jac.at[1, 0].set(jnp.outer(eye[0], g_w) - jnp.outer(eye[1], g_w))
    else:
        terms = terms.at[0].set(0.0).at[1, 0].set(0.0)
        jac = jac.at[0].set(0.0).at[1, 0].set(0.0)
    return terms, jac


def relative_measurements(points: Float[ArrayLike, "K 2"]) -> Float[Array, "K 2"]:
    """The distances and angles among points (K, 2) [m] relative to points 0 and 1: row j >= 1 is
    (alpha_j12 [rad], d_1j [m]), the angle at point 0 from the direction 0 -> 1 to 0 -> j (wrapped)
    and the distance from point 0 (row 1: (0, d_12)); row 0 is zero. Independent of the frame of
    the points; needs point j != point 0. The map measurement model H_map (Eq. 9) on map-frame points."""
    return _relative_terms(jnp.asarray(points), robot=False)[0]


def relative_jacobian(points: Float[ArrayLike, "K 2"]) -> Float[Array, "2K 2K"]:
    """d relative_measurements / d points (2K, 2K) at points (K, 2), row-major entries."""
    k = jnp.shape(points)[0]
    return _relative_terms(jnp.asarray(points), robot=False)[1].reshape(2 * k, 2 * k)


def recast(points: Float[ArrayLike, "K 2"]) -> Float[Array, "K 2"]:
    """z_new (K, 2) of points (K, 2) [m] in a frame whose origin and x-axis are the robot's
    (module docstring: slot 0 (alpha_r12, d_1r), slot 1 (phi_r12, d_12), slot j (alpha_j12, d_1j));
    the reference features are points 0 and 1. Angles wrapped to (-pi, pi]. Needs K >= 2 and
    distinct points, none at the origin."""
    return _relative_terms(jnp.asarray(points), robot=True)[0]


def placeholder_points(points: Float[Array, "K 2"], valid: Bool[Array, " K"]) -> Float[Array, "K 2"]:
    """Points with the invalid slots replaced by distinct points away from the origin and from
    every valid one, so that the recast and its Jacobian stay finite (callers mask those rows)."""
    k = points.shape[0]
    far = 1.0 + jnp.max(jnp.where(valid[:, None], jnp.abs(points), 0.0))
    filler = far * jnp.stack([2.0 + jnp.arange(k, dtype=points.dtype), 1.0 + 0.5 * jnp.arange(k, dtype=points.dtype) ** 2], -1)
    return jnp.where(valid[:, None], points, filler)


def recast_scan(
    sensor: SensorModel, z: Float[ArrayLike, "K 2"], valid: Bool[ArrayLike, " K"], meas_cov: Float[ArrayLike, "2 2"]
) -> tuple[Float[Array, "K 2"], Float[Array, "2K 2K"]]:
    """The recast scan: (z_new (K, 2), its covariance (2K, 2K), entries in z_new's row-major order).

    z (K, 2) the ordered measurements (the reference features in slots 0 and 1), valid (K,),
    meas_cov (2, 2) the covariance of one measurement. The covariance is J R J^T with J the
    Jacobian of measurements -> z_new at the measurements and R = I_K (x) meas_cov (Sec. IV-B):
    J = (d z_new / d points) (d points / d z), the second factor the sensor's inverse Jacobian
    at the identity pose. Rows and columns of invalid slots are zero (z_new there is a placeholder).
    """
    z, valid = jnp.asarray(z), jnp.asarray(valid, bool)
    k = z.shape[0]
    origin = jnp.zeros(3, z.dtype)
    points = placeholder_points(scan_points(sensor, z), valid)
    z_new, jac = _relative_terms(points, robot=True)
    gz = jax.vmap(lambda zk: sensor.inverse_jacobians(origin, zk)[1])(z)
    point_cov = gz @ jnp.asarray(meas_cov, z.dtype) @ jnp.swapaxes(gz, -1, -2)
    jac = jac.reshape(2 * k, 2 * k)
    blocks = jnp.einsum("kab,kl->kalb", point_cov, jnp.eye(k, dtype=z.dtype)).reshape(2 * k, 2 * k)
    rows = jnp.repeat(valid, 2)
    cov = jnp.where(rows[:, None] & rows[None, :], jac @ blocks @ jac.T, 0.0)
    return z_new, cov


def map_rows(valid: Bool[ArrayLike, " K"]) -> Bool[Array, "K 2"]:
    """Which entries of an ordered scan's z_new (K, 2) belong to z_map: d_12 (slot 1) and both
    entries of every valid slot j >= 2 (2m - 3 for m valid slots; none with fewer than 2)."""
    valid = jnp.asarray(valid, bool)
    pair = valid[0] & valid[1]
    slot = jnp.arange(valid.shape[0])
    return pair & jnp.stack([valid & (slot >= 2), valid & (slot >= 1)], -1)


def robot_from_recast(z_rob: Float[ArrayLike, " 3"], p1: Float[ArrayLike, " 2"], p2: Float[ArrayLike, " 2"]) -> Float[Array, " 3"]:
    """The robot pose (3,) in the frame of points p1, p2 (2,) given z_rob = (alpha_r12, d_1r,
    phi_r12) (3,) relative to the features at p1 and p2: position p1 + d_1r (cos, sin)(beta +
    alpha_r12), heading beta + phi_r12, beta the direction p1 -> p2."""
    z_rob, p1, p2 = jnp.asarray(z_rob), jnp.asarray(p1), jnp.asarray(p2)
    beta = _direction(p2 - p1)
    a = beta + z_rob[0]
    return jnp.stack([p1[0] + z_rob[1] * jnp.cos(a), p1[1] + z_rob[1] * jnp.sin(a), beta + z_rob[2]])
