"""Small numerical kernels shared by all filters: solve, never invert.

No function here lowers to a LAPACK custom call. jaxlib's batched LAPACK
kernels (potrf, trsm, getrf, syevd) split their batch over XLA's CPU
intra-op thread pool and block until the pieces are done; two such kernels
running at once in one program can take every pool thread and wait for each
other for ever. So matrices of up to `UNROLLED_MAX` rows are factorised and
solved in closed form (unrolled scalar formulas), and larger ones by an XLA
loop over columns or rows (`lax.fori_loop`, n iterations of O(n^2) batched
work), with written derivatives so that reverse mode keeps only the factor.
Matrices of `BLOCKED_MIN` rows or more are factorised by blocks of
`CHOLESKY_BLOCK` columns, most of the work in matrix products (on a 2-core
CPU about four times faster than the column loop at n = 392).

Shapes: matrices (..., n, n), right-hand sides (..., n, k) or vectors
(..., n); leading axes broadcast.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, ArrayLike, Bool, Float

UNROLLED_MAX = 3
"""Matrices with at most this many rows use the unrolled closed forms."""
BLOCKED_MIN = 128
"""Matrices with at least this many rows are factorised by blocks of columns."""
CHOLESKY_BLOCK = 32
"""The columns of one block of the blocked Cholesky factorisation."""


def symmetrize(a: Float[ArrayLike, "*batch n n"]) -> Float[Array, "*batch n n"]:
    """(A + A^T) / 2 over the last two axes."""
    return 0.5 * (a + jnp.swapaxes(a, -1, -2))


def wrap_angle(a: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
    """Wrap angles [rad] to (-pi, pi]; any shape, gradient 1."""
    a = jnp.asarray(a)
    return a - 2.0 * jnp.pi * jnp.ceil((a - jnp.pi) / (2.0 * jnp.pi))


def _check_square(name: str, a) -> int:
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ValueError(f"{name} must have shape (..., n, n), got {a.shape}")
    return a.shape[-1]


def _check_rhs(l, b) -> None:
    if b.ndim < 2 or b.shape[-2] != l.shape[-1]:
        raise ValueError(f"the right-hand side must have shape (..., {l.shape[-1]}, k) to match the factor {l.shape}, got {b.shape}")


# -- Cholesky factor ------------------------------------------------------------


def _cholesky_unrolled(a):
    """Lower Cholesky factor from the lower triangle of a (..., n, n), n <= UNROLLED_MAX."""
    n = a.shape[-1]
    entry = [[None] * n for _ in range(n)]
    for j in range(n):
        pivot = a[..., j, j] - sum((entry[j][k] ** 2 for k in range(j)), jnp.zeros_like(a[..., j, j]))
        entry[j][j] = jnp.sqrt(pivot)
        for i in range(j + 1, n):
            dot = sum((entry[i][k] * entry[j][k] for k in range(j)), jnp.zeros_like(a[..., i, j]))
            entry[i][j] = (a[..., i, j] - dot) / entry[j][j]
    zero = jnp.zeros_like(a[..., 0, 0])
    return jnp.stack([jnp.stack([entry[i][j] if j <= i else zero for j in range(n)], -1) for i in range(n)], -2)


def _one_hot(j, n: int, dtype):
    return (jnp.arange(n) == j).astype(dtype)


def _cholesky_columns(a):
    """Lower Cholesky factor of a (..., n, n), one column per loop iteration (left-looking)."""
    n = a.shape[-1]
    below = jnp.arange(n)

    def column(j, factor):
        # columns j.. of `factor` are still zero, so factor @ row_j sums over k < j only
        row_j = lax.dynamic_index_in_dim(factor, j, axis=-2, keepdims=False)
        v = lax.dynamic_index_in_dim(a, j, axis=-1, keepdims=False) - jnp.einsum("...ik,...k->...i", factor, row_j)
        pivot = jnp.sqrt(lax.dynamic_index_in_dim(v, j, axis=-1, keepdims=False))[..., None]
        col = jnp.where(below > j, v / pivot, jnp.where(below == j, pivot, 0.0))
        return factor + col[..., :, None] * _one_hot(j, n, a.dtype)

    return lax.fori_loop(0, n, column, jnp.zeros_like(a))


def _cholesky_blocked(a):
    """Lower Cholesky factor of a (..., n, n) by blocks of CHOLESKY_BLOCK columns (left-looking).

    a is padded with an identity to a whole number of blocks. Block b's columns are a's less the
    product of the factor's columns before it with its rows of the block (one matrix product:
    the columns not yet computed are zero); the diagonal block is factorised by the column loop
    and the rows below it are solved against that factor.
    """
    n, bs = a.shape[-1], CHOLESKY_BLOCK
    m = -(-n // bs) * bs
    rows, cols = a.ndim - 2, a.ndim - 1
    padded = jnp.broadcast_to(jnp.eye(m, dtype=a.dtype), a.shape[:-2] + (m, m)).at[..., :n, :n].set(a)
    below = jnp.arange(m)[:, None]

    def block(b, factor):
        start = b * bs
        own_rows = lax.dynamic_slice_in_dim(factor, start, bs, axis=rows)  # (..., bs, m)
        part = lax.dynamic_slice_in_dim(padded, start, bs, axis=cols) - factor @ jnp.swapaxes(own_rows, -1, -2)  # (..., m, bs)
        diagonal = _cholesky_columns(lax.dynamic_slice_in_dim(part, start, bs, axis=rows))
        lower = jnp.swapaxes(_substitute_lower_rows(diagonal, jnp.swapaxes(part, -1, -2)), -1, -2)  # part diagonal^-T
        lower = lax.dynamic_update_slice_in_dim(jnp.where(below >= start + bs, lower, 0.0), diagonal, start, axis=rows)
        return lax.dynamic_update_slice_in_dim(factor, lower, start, axis=cols)

    return lax.fori_loop(0, m // bs, block, jnp.zeros_like(padded))[..., :n, :n]


@jax.custom_jvp
def _cholesky_loop(a):
    """Lower Cholesky factor of a (..., n, n), n > UNROLLED_MAX: by columns, or by blocks from BLOCKED_MIN rows."""
    return _cholesky_blocked(a) if a.shape[-1] >= BLOCKED_MIN else _cholesky_columns(a)


@_cholesky_loop.defjvp
def _cholesky_loop_jvp(primals, tangents):
    # dL = L Phi(L^-1 dA L^-T), Phi: the lower triangle with half its diagonal
    (a,), (da,) = primals, tangents
    factor = _cholesky_loop(a)
    x = _substitute_linear(factor, jnp.swapaxes(_substitute_linear(factor, da), -1, -2))
    phi = jnp.tril(x) - 0.5 * jnp.eye(a.shape[-1], dtype=a.dtype) * x
    return factor, factor @ phi


def cholesky(a: Float[ArrayLike, "*batch n n"]) -> Float[Array, "*batch n n"]:
    """Lower Cholesky factor L (..., n, n) with L L^T = (A + A^T) / 2.

    NaN where the matrix is not positive definite (as LAPACK's potrf).
    """
    a = jnp.asarray(a)
    n = _check_square("a", a)
    a = symmetrize(a)
    return _cholesky_unrolled(a) if n <= UNROLLED_MAX else _cholesky_loop(a)


# -- triangular solves ----------------------------------------------------------


def _substitute_lower_unrolled(l, b):
    """Forward substitution L X = B, l (..., n, n) lower, b (..., n, k), n <= UNROLLED_MAX."""
    rows = []
    for i in range(l.shape[-1]):
        acc = b[..., i, :]
        for k in range(i):
            acc = acc - l[..., i, k, None] * rows[k]
        rows.append(acc / l[..., i, i, None])
    return jnp.stack(rows, -2)


def _substitute_lower_rows(l, b):
    """Forward substitution L X = B, one row of X per loop iteration; l (..., n, n), b (..., n, k)."""
    n = l.shape[-1]
    shape = jnp.broadcast_shapes(l.shape[:-2], b.shape[:-2]) + b.shape[-2:]

    def row(i, x):
        # rows i.. of x are still zero, so l_i @ x sums over k < i only
        l_i = lax.dynamic_index_in_dim(l, i, axis=-2, keepdims=False)
        b_i = lax.dynamic_index_in_dim(b, i, axis=-2, keepdims=False)
        pivot = lax.dynamic_index_in_dim(l_i, i, axis=-1, keepdims=False)[..., None]
        x_i = (b_i - jnp.einsum("...k,...kj->...j", l_i, x)) / pivot
        return x + _one_hot(i, n, x.dtype)[:, None] * x_i[..., None, :]

    return lax.fori_loop(0, n, row, jnp.zeros(shape, jnp.result_type(l, b)))


def _substitute_linear(l, b):
    """L^-1 B with no written derivative (for derivative rules: linear in b, transposable)."""
    return _substitute_lower_unrolled(l, b) if l.shape[-1] <= UNROLLED_MAX else _substitute_lower_rows(l, b)


def _substitute_lower(l, b):
    """L^-1 B; the loop form carries a written derivative (reverse mode keeps X, not every row step)."""
    return _substitute_lower_unrolled(l, b) if l.shape[-1] <= UNROLLED_MAX else _solve_lower_rows(l, b)


@jax.custom_jvp
def _solve_lower_rows(l, b):
    return _substitute_lower_rows(l, b)


@_solve_lower_rows.defjvp
def _solve_lower_rows_jvp(primals, tangents):
    # X = L^-1 B: dX = L^-1 (dB - dL X), a substitution linear in the tangents
    (l, b), (dl, db) = primals, tangents
    x = _substitute_lower_rows(l, b)
    return x, _substitute_lower_rows(l, db - dl @ x)


def solve_lower(l: Float[ArrayLike, "*batch n n"], b: Float[ArrayLike, "*batch n k"]) -> Float[Array, "*batch n k"]:
    """X with L X = B for lower-triangular l (..., n, n); b (..., n, k) -> (..., n, k)."""
    l, b = jnp.asarray(l), jnp.asarray(b)
    _check_square("l", l)
    _check_rhs(l, b)
    return _substitute_lower(l, b)


def solve_lower_transposed(l: Float[ArrayLike, "*batch n n"], b: Float[ArrayLike, "*batch n k"]) -> Float[Array, "*batch n k"]:
    """X with L^T X = B for lower-triangular l (..., n, n); b (..., n, k) -> (..., n, k).

    Back substitution, as forward substitution with rows and columns reversed.
    """
    l, b = jnp.asarray(l), jnp.asarray(b)
    _check_square("l", l)
    _check_rhs(l, b)
    flipped = jnp.flip(jnp.swapaxes(l, -1, -2), axis=(-2, -1))  # J L^T J, lower triangular
    return jnp.flip(_substitute_lower(flipped, jnp.flip(b, axis=-2)), axis=-2)


def cho_solve(l: Float[ArrayLike, "*batch n n"], b: Float[ArrayLike, "*batch n k"]) -> Float[Array, "*batch n k"]:
    """X with (L L^T) X = B for the lower Cholesky factor l (..., n, n); b (..., n, k)."""
    return solve_lower_transposed(l, solve_lower(l, b))


def psd_solve(a: Float[ArrayLike, "*batch n n"], b: Float[ArrayLike, "*batch n k"]) -> Float[Array, "*batch n k"]:
    """Solve A X = B for symmetric positive-definite A (..., n, n), B (..., n, k)."""
    return cho_solve(cholesky(a), b)


# -- 2x2 closed forms -----------------------------------------------------------


def adjugate_2x2(s: Float[Array, "*batch 2 2"]) -> tuple[Float[Array, "*batch 2 2"], Float[Array, "*batch"]]:
    """Adjugate (..., 2, 2) and determinant (...) of symmetric (..., 2, 2) matrices (inverse = adj / det)."""
    a, b, c = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    det = a * c - b * b
    return jnp.stack([jnp.stack([c, -b], -1), jnp.stack([-b, a], -1)], -2), det


def inverse_2x2(s: Float[Array, "*batch 2 2"]) -> tuple[Float[Array, "*batch 2 2"], Float[Array, "*batch"]]:
    """Inverse and determinant of symmetric positive-definite (..., 2, 2) matrices, closed form."""
    adj, det = adjugate_2x2(s)
    return adj / det[..., None, None], det


def safe_inverse_2x2(s: Float[Array, "*batch 2 2"]) -> tuple[Float[Array, "*batch 2 2"], Float[Array, "*batch"]]:
    """Inverse and determinant of symmetric (..., 2, 2) matrices, closed form, finite when singular.

    Where det <= 0 (e.g. the zero cov of an empty mixture slot) the "inverse"
    is the adjugate, so nothing is divided by zero and values and gradients
    stay finite; callers mask those entries. Elsewhere it equals `inverse_2x2`.
    """
    adj, det = adjugate_2x2(s)
    return adj / jnp.where(det > 0, det, 1.0)[..., None, None], det


def whiten_2x2(s: Float[Array, "2 2"], x: Float[Array, "2 c"]) -> tuple[Float[Array, "2 c"], Float[Array, ""]]:
    """(L^-1 x, log det s) for the lower Cholesky factor L of one symmetric 2x2 s (not batched).

    s (2, 2), x (2, c) -> ((2, c), ()). Closed form on (1, 1) slices, no
    intermediate factor: the per-slot step of the EKF update's scan.
    """
    l00 = jnp.sqrt(s[0:1, 0:1])
    l10 = 0.5 * (s[1:2, 0:1] + s[0:1, 1:2]) / l00
    l11 = jnp.sqrt(s[1:2, 1:2] - l10 * l10)
    y0 = x[0:1] / l00
    y1 = (x[1:2] - l10 * y0) / l11
    return jnp.concatenate([y0, y1]), 2.0 * (jnp.log(l00) + jnp.log(l11))[0, 0]


def inverse_lower_2x2(l: Float[Array, "*batch 2 2"]) -> Float[Array, "*batch 2 2"]:
    """Inverse (..., 2, 2) of lower-triangular (..., 2, 2) matrices, closed form."""
    l00, l10, l11 = l[..., 0, 0], l[..., 1, 0], l[..., 1, 1]
    zero = jnp.zeros_like(l00)
    return jnp.stack([jnp.stack([1.0 / l00, zero], -1), jnp.stack([-l10 / (l00 * l11), 1.0 / l11], -1)], -2)


# -- 3x3 closed forms -----------------------------------------------------------


def adjugate_3x3(s: Float[Array, "*batch 3 3"]) -> tuple[Float[Array, "*batch 3 3"], Float[Array, "*batch"]]:
    """Adjugate (..., 3, 3) and determinant (...) of symmetric (..., 3, 3) matrices (inverse = adj / det),
    by cofactors of the symmetrised matrix (a handful of fused elementwise operations: cheap to compile)."""
    s = symmetrize(s)
    a, b, c = s[..., 0, 0], s[..., 0, 1], s[..., 0, 2]
    d, e, f = s[..., 1, 1], s[..., 1, 2], s[..., 2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    adj = jnp.stack([jnp.stack([c00, c01, c02], -1), jnp.stack([c01, c11, c12], -1), jnp.stack([c02, c12, c22], -1)], -2)
    return adj, det


def inverse_3x3(s: Float[Array, "*batch 3 3"]) -> tuple[Float[Array, "*batch 3 3"], Float[Array, "*batch"]]:
    """Inverse and determinant of symmetric positive-definite (..., 3, 3) matrices, closed form (cofactors)."""
    adj, det = adjugate_3x3(s)
    return adj / det[..., None, None], det


# -- quadratic forms, densities, determinants -------------------------------------


def whiten(chol: Float[ArrayLike, "*batch n n"], r: Float[ArrayLike, "*batch n"]) -> Float[Array, "*batch n"]:
    """L^-1 r, the residual r (..., n) whitened by the lower factor chol (..., n, n) of its covariance."""
    return solve_lower(chol, jnp.asarray(r)[..., None])[..., 0]


def mahalanobis_sq(chol: Float[ArrayLike, "*batch n n"], r: Float[ArrayLike, "*batch n"]) -> Float[Array, "*batch"]:
    """r^T S^{-1} r for S = chol chol^T; chol (..., n, n) lower, r (..., n) -> (...)."""
    w = whiten(chol, r)
    return jnp.sum(w * w, axis=-1)


def log_det_chol(chol: Float[Array, "*batch n n"]) -> Float[Array, "*batch"]:
    """log det S for S = chol chol^T, chol (..., n, n) lower -> (...)."""
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)


def gaussian_logpdf_chol(r: Float[Array, "*batch n"], chol: Float[Array, "*batch n n"]) -> Float[Array, "*batch"]:
    """log N(r; 0, S) for S = chol chol^T; r (..., n)."""
    n = r.shape[-1]
    return -0.5 * (mahalanobis_sq(chol, r) + log_det_chol(chol) + n * jnp.log(2.0 * jnp.pi))


def joseph_update(p: Float[Array, "n n"], k: Float[Array, "n m"], h: Float[Array, "m n"], r: Float[Array, "m m"]) -> Float[Array, "n n"]:
    """Joseph-form covariance update (I - K H) P (I - K H)^T + K R K^T.

    p (n, n), k (n, m), h (m, n), r (m, m). Formed as P + (K S K^T - K H P -
    (K H P)^T) with S = H P H^T + R, which equals the Joseph form for any gain
    K (so it keeps its insensitivity to errors in K: they enter to second
    order, as PSD terms) while its rounding errors are those of the change
    made to P, not of P itself.
    """
    khp = k @ (h @ p)
    s = h @ p @ h.T + r
    return symmetrize(p + (k @ s @ k.T - khp - jnp.swapaxes(khp, -1, -2)))


def is_full_rank(cov: Float[ArrayLike, "*batch n n"], rcond: float | None = None) -> Bool[Array, "*batch"]:
    """(...) True where the symmetric PSD matrices cov (..., n, n) are numerically
    positive definite: det(C) > rcond * prod(diag C) (the ratio is the product of
    the conditional-variance fractions, 0 for a singular matrix).

    rcond defaults to 1e-12 or, if larger, 100 eps of cov's dtype: rounding
    leaves a singular matrix with a ratio of order eps (about 1e-8 in
    float32), which must not count as full rank. det(C) is the squared product
    of the Cholesky pivots; a matrix whose factorisation breaks down (NaN) is
    not full rank.
    """
    cov = jnp.asarray(cov)
    if rcond is None:
        rcond = max(1e-12, 100.0 * float(jnp.finfo(cov.dtype).eps))
    pivots = jnp.diagonal(cholesky(cov), axis1=-2, axis2=-1)
    diag = jnp.prod(jnp.diagonal(cov, axis1=-2, axis2=-1), axis=-1)
    det = jnp.prod(pivots * pivots, axis=-1)
    return jnp.nan_to_num(det, nan=-1.0) > rcond * jnp.maximum(diag, jnp.finfo(cov.dtype).tiny)


# -- iterative solve --------------------------------------------------------------


def conjugate_gradient(a: Float[ArrayLike, "n n"], b: Float[ArrayLike, " n"], x0: Float[ArrayLike, " n"], iterations: int) -> Float[Array, " n"]:
    """`iterations` steps of Jacobi-preconditioned conjugate gradients on A x = b from x0.

    a (n, n) symmetric positive definite with a positive diagonal, b (n,),
    x0 (n,) the starting point -> x (n,). Exact (in exact arithmetic) after n
    steps; a converged iterate stays where it is (no division by zero).
    """
    a, b, x0 = jnp.asarray(a), jnp.asarray(b), jnp.asarray(x0)
    _check_square("a", a)
    scale = 1.0 / jnp.diagonal(a)
    r = b - a @ x0
    z = scale * r
    safe = lambda num, den: jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), 0.0)  # noqa: E731

    def body(_, carry):
        x, r, p, rz = carry
        ap = a @ p
        alpha = safe(rz, p @ ap)
        x, r = x + alpha * p, r - alpha * ap
        z = scale * r
        rz_next = r @ z
        return x, r, z + safe(rz_next, rz) * p, rz_next

    return lax.fori_loop(0, iterations, body, (x0, r, z, r @ z))[0]
