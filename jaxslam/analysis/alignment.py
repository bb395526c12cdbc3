"""Least-squares rigid alignment of 2-D point sets (Kabsch; Umeyama without scale).

The rotation R and translation t minimising sum_i w_i |R p_i + t - q_i|^2 over
proper rotations (det R = +1): t = q_bar - R p_bar with the weighted centroids
p_bar, q_bar, and R the best rotation of the centred pairs, found by SciPy's
Kabsch solver (`scipy.spatial.transform.Rotation.align_vectors`) on the pairs
lifted to 3-D, so a mirrored reference gets the best rotation, never a
reflection. Used to set an estimated map or trajectory in a reference frame
(or GPS fixes in the filter's frame) before an error is measured. NumPy and
SciPy, host side.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jaxtyping import ArrayLike, Float
from scipy.spatial.transform import Rotation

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
    a, b = p - mu_p, q - mu_q
    largest = np.linalg.norm((w[:, None] * a).T @ b, 2)  # the largest singular value of the cross-covariance
    if not largest > 1e-12 * np.sqrt(np.sum(w[:, None] * p**2) * np.sum(w[:, None] * q**2)):
        raise ValueError("the rotation is undetermined: the cross-covariance of the points and the reference vanishes (do the points, or the reference, all coincide?)")
    # Lifted to a common height h, every centred pair gains the vertical cross-covariance
    # h^2 sum w; above the plane's (sum w |a|^2 sum w |b|^2)^(1/2) >= `largest`, it makes the
    # best 3-D rotation one about the vertical axis, not one that turns the plane over
    # (which in the plane is a reflection).
    height = np.sqrt(2.0 * np.sqrt(np.sum(w[:, None] * a**2) * np.sum(w[:, None] * b**2)) / w.sum())
    lift = lambda v: np.c_[v, np.full(len(v), height)]  # noqa: E731
    rotation = Rotation.align_vectors(lift(b), lift(a), weights=w)[0].as_matrix()[:2, :2]
    translation = mu_q - rotation @ mu_p
    return Alignment(rotation, translation, p @ rotation.T + translation)
