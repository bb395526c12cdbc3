"""Input checks at the API boundary: clear errors before anything is compiled."""

from __future__ import annotations

import numpy as np


def as_finite_array(name: str, x, shape: tuple | None = None, ndim: int | None = None) -> np.ndarray:
    """Return `x` as a NumPy array after checking shape (None = any size) and finiteness."""
    a = np.asarray(x)
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {a.shape}")
    if shape is not None:
        if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise ValueError(f"{name} contains {bad} NaN or infinite values")
    return a


def check_covariance(name: str, cov, dim: int | None = None, allow_semidefinite: bool = False) -> np.ndarray:
    """Check that `cov` (..., d, d) is a finite, symmetric, positive-(semi)definite matrix."""
    c = as_finite_array(name, cov)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise ValueError(f"{name} must be a square matrix, got shape {c.shape}")
    if dim is not None and c.shape[-1] != dim:
        raise ValueError(f"{name} must be {dim}x{dim}, got {c.shape[-2]}x{c.shape[-1]}")
    scale = max(1.0, float(np.max(np.abs(c)))) if c.size else 1.0
    if not np.allclose(c, np.swapaxes(c, -1, -2), atol=1e-9 * scale):
        raise ValueError(f"{name} is not symmetric")
    eig = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2)))
    tol = -1e-12 * scale
    if allow_semidefinite:
        if np.any(eig < tol):
            raise ValueError(f"{name} is not positive semi-definite (min eigenvalue {eig.min():.3g})")
    elif np.any(eig <= 0.0):
        raise ValueError(f"{name} is not positive definite (min eigenvalue {eig.min():.3g})")
    return c
