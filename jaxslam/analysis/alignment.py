"""Least-squares rigid alignment of 2-D point sets (Kabsch; Umeyama without scale).

The rotation R and translation t minimising sum_i w_i |R p_i + t - q_i|^2 over
proper rotations (det R = +1): with the weighted centroids p_bar, q_bar and the
SVD U S V^T of the cross-covariance sum_i w_i (p_i - p_bar)(q_i - q_bar)^T,

    R = V diag(1, sign det(V U^T)) U^T,   t = q_bar - R p_bar,

so a mirrored reference gets the best rotation, never a reflection. Used to
set an estimated map or trajectory in a reference frame (or GPS fixes in the
filter's frame) before an error is measured. NumPy, host side.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import ArrayLike, Float

__all__ = ["Alignment", "rigid_alignment"]


class Alignment(NamedTuple):
    """rotation (2, 2) with det +1, translation (2,) [m], aligned (N, 2) [m]:
    the points moved, rotation @ p + translation."""

    rotation: np.ndarray
    translation: np.ndarray
    aligned: np.ndarray


def _points(name, a):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


def rigid_alignment(points: Float[ArrayLike, "N 2"], reference: Float[ArrayLike, "N 2"], weights: Float[ArrayLike, " N"] | None = None) -> Alignment:
    """Best-fit rigid motion taking points (N, 2) onto reference (N, 2) (row i to row i).

    weights (N,) non-negative or None (all 1): the weight of each pair; pairs of
    weight 0 are left out of the fit (a mask) and still moved in `aligned`.
    At least 2 pairs of positive weight are needed, with a cross-covariance that
    does not vanish (it does when the points, or the reference, all coincide, and
    every rotation then fits as well): otherwise, or with NaN, a ValueError.
    Returns an `Alignment`.
    """
    p, q = _points("points", points), _points("reference", reference)
    if p.shape != q.shape:
        raise ValueError(f"points and reference must have one shape, got {p.shape} and {q.shape}")
    w = np.ones(p.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (p.shape[0],) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"weights must be finite, non-negative and of shape ({p.shape[0]},), got shape {w.shape}")
    if np.count_nonzero(w) < 2:
        raise ValueError(f"a rigid alignment needs at least 2 pairs of positive weight, got {np.count_nonzero(w)}")
    mu_p, mu_q = (w[:, None] * p).sum(0) / w.sum(), (w[:, None] * q).sum(0) / w.sum()
    cross = (w[:, None] * (p - mu_p)).T @ (q - mu_q)
    u, s, vt = np.linalg.svd(cross)
    scale = np.sqrt(np.sum(w[:, None] * p**2) * np.sum(w[:, None] * q**2))
    if not s[0] > 1e-12 * scale:
        raise ValueError("the rotation is undetermined: the cross-covariance of the points and the reference vanishes (do the points, or the reference, all coincide?)")
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, d]) @ u.T
    translation = mu_q - rotation @ mu_p
    return Alignment(rotation, translation, p @ rotation.T + translation)
