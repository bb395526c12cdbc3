"""Accuracy metrics: pose RMSE over Monte-Carlo runs, OSPA and GOSPA for maps.

The RMSE functions are `jnp` code (jit- and grad-safe, also at zero error).
OSPA and GOSPA need an exact optimal assignment and run on the host with
NumPy and `scipy.optimize.linear_sum_assignment`; they are not jitted.

Point sets are padded arrays with masks: X (n, d) with x_mask (n,) marks the
n_X = sum(x_mask) points of X (for maps: d = 2, positions in metres).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float
from scipy.optimize import linear_sum_assignment

from jaxslam.analysis.consistency import pose_error

__all__ = [
    "rmse_over_time",
    "rmse_overall",
    "GospaResult",
    "OspaResult",
    "gospa",
    "ospa",
    "gospa_batch",
    "ospa_batch",
]


def _safe_sqrt(x):
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def _squared_errors(est, truth):
    est = jnp.asarray(est)
    truth = jnp.asarray(truth)
    if est.ndim < 2 or est.shape != truth.shape or est.shape[-1] != 3:
        raise ValueError(
            f"est and truth must both have shape (R, T, 3), got {est.shape} and {truth.shape}"
        )
    err = pose_error(est, truth)
    return jnp.sum(err[..., :2] ** 2, axis=-1), err[..., 2] ** 2


def rmse_over_time(est: Float[ArrayLike, "R T 3"], truth: Float[ArrayLike, "R T 3"]) -> dict[str, Float[Array, " T"]]:
    """Pose RMSE at each step, over runs.

    est, truth (R, T, 3) poses (x [m], y [m], heading [rad]), runs on axis 0.
    Returns {"pos_rmse": (T,) [m], "heading_rmse": (T,) [rad]}:
    pos_rmse = sqrt(mean_r |p_est - p_true|^2), heading_rmse likewise with
    the wrapped heading error.
    """
    pos_sq, head_sq = _squared_errors(est, truth)
    return {
        "pos_rmse": _safe_sqrt(jnp.mean(pos_sq, axis=0)),
        "heading_rmse": _safe_sqrt(jnp.mean(head_sq, axis=0)),
    }


def rmse_overall(est: Float[ArrayLike, "R T 3"], truth: Float[ArrayLike, "R T 3"]) -> dict[str, Float[Array, ""]]:
    """Pose RMSE over all runs and steps.

    est, truth (R, T, 3). Returns {"pos_rmse_m": [m], "heading_rmse_deg":
    [deg]} as 0-d arrays (root of the mean over all R T squared errors).
    """
    pos_sq, head_sq = _squared_errors(est, truth)
    return {
        "pos_rmse_m": _safe_sqrt(jnp.mean(pos_sq)),
        "heading_rmse_deg": jnp.rad2deg(_safe_sqrt(jnp.mean(head_sq))),
    }


class GospaResult(NamedTuple):
    """GOSPA (alpha = 2) and its parts, in Stone Soup's `GOSPAMetric` units.

    distance [m]: (localisation + missed + false) ** (1 / p).
    localisation [m^p]: sum of d^p over the assigned pairs with d < c.
    missed [m^p]: c^p / 2 per point of X (the truth) left unassigned.
    false [m^p]: c^p / 2 per point of Y (the estimate) left unassigned.
    The three parts are not p-th roots: they add up to distance ** p.
    """

    distance: float
    localisation: float
    missed: float
    false: float


class OspaResult(NamedTuple):
    """OSPA and its components (Schuhmacher, Vo, Vo 2008), all in [m].

    distance = (localisation ** p + cardinality ** p) ** (1 / p), where with
    n = max(n_X, n_Y): localisation = (sum over the optimal assignment of
    min(d, c)^p / n) ** (1 / p) and cardinality = (c^p |n_X - n_Y| / n) ** (1 / p).
    """

    distance: float
    localisation: float
    cardinality: float


def _check_cut_off(c, p):
    if not (np.isscalar(c) and np.isfinite(c) and c > 0):
        raise ValueError(f"cut-off c must be a positive finite number, got {c}")
    if not (np.isscalar(p) and np.isfinite(p) and p >= 1):
        raise ValueError(f"order p must be a finite number >= 1, got {p}")


def _points(name, points, mask):
    points = np.asarray(points, dtype=float)
    mask = np.asarray(mask)
    if points.ndim != 2:
        raise ValueError(f"{name} must have shape (n, d), got {points.shape}")
    if mask.shape != points.shape[:1]:
        raise ValueError(f"the mask of {name} must have shape ({points.shape[0]},), got {mask.shape}")
    selected = points[mask.astype(bool)]
    if not np.all(np.isfinite(selected)):
        raise ValueError(f"{name} has non-finite coordinates at unmasked points")
    return selected


def _pair_distances(x, y):
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"X and Y must have the same point dimension, got {x.shape[1]} and {y.shape[1]}")
    return np.sqrt(np.sum((x[:, None, :] - y[None, :, :]) ** 2, axis=-1))


def _optimal_pairs(dist, c, p):
    """Distances of the pairs minimising the sum of min(d, c)^p (min(n, m) pairs)."""
    if dist.size == 0:
        return np.zeros(0)
    rows, cols = linear_sum_assignment(np.minimum(dist, c) ** p)
    return dist[rows, cols]


def gospa(
    X: Float[np.ndarray, "n d"],
    x_mask: Bool[np.ndarray, " n"],
    Y: Float[np.ndarray, "m d"],
    y_mask: Bool[np.ndarray, " m"],
    c: float,
    p: float,
    alpha: float = 2,
) -> GospaResult:
    """GOSPA metric (Rahmathullah, Garcia-Fernandez, Svensson 2017) with alpha = 2.

    X (n, d) truth points with x_mask (n,), Y (m, d) estimated points with
    y_mask (m,); Euclidean distance; c > 0 cut-off [m]; 1 <= p < inf.
    Only alpha = 2 is accepted: it is the value for which GOSPA splits into
    localisation, missed and false parts. The assignment minimises the sum of
    min(d, c)^p over the assigned pairs plus c^p / 2 per unassigned point; a
    pair at d >= c costs as much as two unassigned points and is counted as
    one missed and one false point, as Stone Soup's `GOSPAMetric` does.
    Host NumPy/SciPy (exact assignment), not jittable.
    Returns a `GospaResult` with the parts in [m^p], the distance in [m].
    """
    _check_cut_off(c, p)
    if alpha != 2:
        raise ValueError(f"only alpha = 2 is supported (the value with a missed/false split), got {alpha}")
    x = _points("X", X, x_mask)
    y = _points("Y", Y, y_mask)
    dist = _optimal_pairs(_pair_distances(x, y), c, p)
    close = dist < c
    pairs = int(np.sum(close))
    half = c**p / 2.0
    localisation = float(np.sum(dist[close] ** p))
    missed = (x.shape[0] - pairs) * half
    false = (y.shape[0] - pairs) * half
    distance = (localisation + missed + false) ** (1.0 / p)
    return GospaResult(float(distance), localisation, float(missed), float(false))


def ospa(
    X: Float[np.ndarray, "n d"],
    x_mask: Bool[np.ndarray, " n"],
    Y: Float[np.ndarray, "m d"],
    y_mask: Bool[np.ndarray, " m"],
    c: float,
    p: float,
) -> OspaResult:
    """OSPA metric (Schuhmacher, Vo, Vo 2008) between two finite point sets.

    X (n, d) with x_mask (n,), Y (m, d) with y_mask (m,); Euclidean distance;
    c > 0 cut-off [m]; 1 <= p < inf. Symmetric in X and Y; two empty sets are
    at distance 0. Host NumPy/SciPy (exact assignment), not jittable.
    Returns an `OspaResult` [m].
    """
    _check_cut_off(c, p)
    x = _points("X", X, x_mask)
    y = _points("Y", Y, y_mask)
    n = max(x.shape[0], y.shape[0])
    if n == 0:
        return OspaResult(0.0, 0.0, 0.0)
    dist = _optimal_pairs(_pair_distances(x, y), c, p)
    localisation = float(np.sum(np.minimum(dist, c) ** p) / n)
    cardinality = c**p * abs(x.shape[0] - y.shape[0]) / n
    distance = (localisation + cardinality) ** (1.0 / p)
    return OspaResult(float(distance), localisation ** (1.0 / p), float(cardinality ** (1.0 / p)))


def _batched(metric, result_type, X, x_mask, Y, y_mask, **kwargs):
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    x_mask = np.asarray(x_mask)
    y_mask = np.asarray(y_mask)
    if X.ndim < 2 or Y.ndim < 2:
        raise ValueError(f"X and Y must have shape (..., n, d), got {X.shape} and {Y.shape}")
    if x_mask.shape != X.shape[:-1] or y_mask.shape != Y.shape[:-1]:
        raise ValueError(
            f"masks must have shapes {X.shape[:-1]} and {Y.shape[:-1]}, got {x_mask.shape} and {y_mask.shape}"
        )
    batch = np.broadcast_shapes(X.shape[:-2], Y.shape[:-2])
    X = np.broadcast_to(X, batch + X.shape[-2:])
    Y = np.broadcast_to(Y, batch + Y.shape[-2:])
    x_mask = np.broadcast_to(x_mask, batch + x_mask.shape[-1:])
    y_mask = np.broadcast_to(y_mask, batch + y_mask.shape[-1:])
    out = np.empty(batch + (len(result_type._fields),))
    for idx in np.ndindex(*batch):
        out[idx] = metric(X[idx], x_mask[idx], Y[idx], y_mask[idx], **kwargs)
    return result_type(*np.moveaxis(out, -1, 0))


def gospa_batch(
    X: Float[np.ndarray, "... n d"],
    x_mask: Bool[np.ndarray, "... n"],
    Y: Float[np.ndarray, "... m d"],
    y_mask: Bool[np.ndarray, "... m"],
    c: float,
    p: float,
    alpha: float = 2,
) -> GospaResult:
    """`gospa` over leading batch axes (runs, steps, ...), looping on the host.

    X (..., n, d), x_mask (..., n), Y (..., m, d), y_mask (..., m); the batch
    axes broadcast. Returns a `GospaResult` of arrays shaped like the batch.
    """
    return _batched(gospa, GospaResult, X, x_mask, Y, y_mask, c=c, p=p, alpha=alpha)


def ospa_batch(
    X: Float[np.ndarray, "... n d"],
    x_mask: Bool[np.ndarray, "... n"],
    Y: Float[np.ndarray, "... m d"],
    y_mask: Bool[np.ndarray, "... m"],
    c: float,
    p: float,
) -> OspaResult:
    """`ospa` over leading batch axes (runs, steps, ...), looping on the host.

    Shapes as in `gospa_batch`. Returns an `OspaResult` of arrays shaped like
    the batch.
    """
    return _batched(ospa, OspaResult, X, x_mask, Y, y_mask, c=c, p=p)
