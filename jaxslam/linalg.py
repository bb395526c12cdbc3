"""Small numerical kernels shared by all filters: solve, never invert."""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl


def symmetrize(a):
    """(A + A^T) / 2 over the last two axes."""
    return 0.5 * (a + jnp.swapaxes(a, -1, -2))


def wrap_angle(a):
    """Wrap angles [rad] to (-pi, pi]; any shape, gradient 1."""
    a = jnp.asarray(a)
    return a - 2.0 * jnp.pi * jnp.ceil((a - jnp.pi) / (2.0 * jnp.pi))


def cholesky(a):
    """Lower Cholesky factor of a symmetric positive-definite matrix (..., n, n)."""
    return jnp.linalg.cholesky(symmetrize(a))


def psd_solve(a, b):
    """Solve A X = B for symmetric positive-definite A (..., n, n), B (..., n, k)."""
    c = cholesky(a)
    return jsl.cho_solve((c, True), b)


def mahalanobis_sq(chol, r):
    """r^T S^{-1} r for S = chol chol^T; chol (..., n, n) lower, r (..., n)."""
    w = jsl.solve_triangular(chol, r[..., None], lower=True)[..., 0]
    return jnp.sum(w * w, axis=-1)


def gaussian_logpdf_chol(r, chol):
    """log N(r; 0, S) for S = chol chol^T; r (..., n)."""
    n = r.shape[-1]
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * (mahalanobis_sq(chol, r) + log_det + n * jnp.log(2.0 * jnp.pi))


def joseph_update(p, k, h, r):
    """Joseph-form covariance update (I - K H) P (I - K H)^T + K R K^T.

    p (n, n), k (n, m), h (m, n), r (m, m). Stays PSD in finite precision.
    """
    a = jnp.eye(p.shape[-1], dtype=p.dtype) - k @ h
    return symmetrize(a @ p @ a.T + k @ r @ k.T)


def is_full_rank(cov, rcond=1e-12):
    """(...) True where the symmetric PSD matrices cov (..., n, n) are numerically
    positive definite: det(C) > rcond * prod(diag C) (the ratio is the product of
    the conditional-variance fractions, 0 for a singular matrix)."""
    diag = jnp.prod(jnp.diagonal(cov, axis1=-2, axis2=-1), axis=-1)
    return jnp.linalg.det(cov) > rcond * jnp.maximum(diag, jnp.finfo(cov.dtype).tiny)
