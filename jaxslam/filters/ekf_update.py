"""The batch EKF-SLAM update on the touched covariance rows, and its derivative.

The update of a covariance P (n, n) with K observations stacked (m = 2K
rows): W = P H^T, S = H W + R = L L^T (block lower L, 2x2 blocks),
A = L^-1 W^T (m, n), e = L^-1 nu, and

    P+ = P - A^T A,   mean change A^T e,   NIS e^T e,   log det S.

H only touches the vehicle rows and the observed landmarks' rows T
(t = D + 2K of them, a landmark row may repeat for slots that do not update),
so `sequential_factor` works on P_T = P[T, :] alone: a scan over the slots,
each with its 2x2 innovation covariance given the slots before it.

Derivative. `touched_update` is a `jax.custom_jvp`: with Linv = L^-1, the
whitened Jacobian H^ = Linv H and a tangent (dP, dH, dR, dnu),

    dW^ = Linv dW^T = H^ dP + Linv dH P,
    dS^ = Linv dS Linv^T = X + X^T + H^ dP H^^T + Linv dR Linv^T,  X = Linv dH A^T,
    M = dW^ - dS^ A / 2,
    dP+ = dP - M^T A - A^T M,
    d(A^T e) = dW^^T e + A^T (Linv dnu - dS^ e),
    dNIS = 2 e^T Linv dnu - e^T dS^ e,   d log det S = tr dS^

(the first-order terms of P - W S^-1 W^T, W S^-1 nu, nu^T S^-1 nu, log det S;
dP on the columns T where it meets H^). Its transpose, the adjoint, is
written out in `_adjoint`: the cotangent G of P+ meets A once, A (G + G^T)
(2K n^2), the rest are products of (t, n) rows. The rule's tangent map is
that adjoint's transpose (`jax.linear_transpose`), so forward mode evaluates
the map and reverse mode, transposing it back, runs the written adjoint
instead of differentiating through the slot scan and its scatters. L^-1
comes from the same scan (with `inverse`): below the diagonal
L_kj = H_k A_j^T (j < k), because A_j is slot j's whitened gain row given the
slots before it, so block forward substitution rides along with the slots.

`touched_update_reverse` is the same update with only the reverse-mode
rule (`jax.custom_vjp`): the same adjoint, on factors kept from the forward
pass instead of a linearisation transposed by JAX, which is faster and keeps
less (what EKF-SLAM takes by default, `EKFConfig.derivative`). It keeps
P_T, e and L^-1 and forms A = (L^-1 H) P_T again in the backward pass: the
(2K, t) by (t, n) product costs less than storing and reading back A (on
`bench`, 100 runs x 1000 steps, value-and-gradient 3.6 s against 4.2 s
keeping A, one process).

Slots that do not update (zero Jacobians and residual, identity noise) are
no-ops, with zero tangents and finite cotangents. The small products here are
also those of the prediction and augmentation of `jaxslam.filters.ekf`.

Shapes: D vehicle state size, K observation slots, n covariance size.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from jaxslam.linalg import whiten_2x2


def small_matmul(a: Float[Array, "*batch i k"], b: Float[Array, "*batch k j"]) -> Float[Array, "*batch i j"]:
    """a (..., i, k) @ b (..., k, j) for a small k, as a sum of k broadcast products.

    Elementwise, so XLA fuses it with its neighbours; as a dot, every one of
    the many tiny products of a step would be a batched kernel of its own.
    """
    return sum(a[..., :, i, None] * b[..., None, i, :] for i in range(a.shape[-1]))


def small_matmul_t(a: Float[Array, "*batch i k"], b: Float[Array, "*batch j k"]) -> Float[Array, "*batch i j"]:
    """a (..., i, k) @ b (..., j, k)^T for a small k, like `small_matmul` (no transposed copy of b)."""
    return sum(a[..., :, i, None] * b[..., None, :, i] for i in range(a.shape[-1]))


def small_gram(a: Float[Array, "*lead i"], b: Float[Array, "*lead j"]) -> Float[Array, "i j"]:
    """a^T b for a (..., i), b (..., j) sharing their (few) leading entries: the sum of their outer products.

    As `small_gram(a, a)` in `p - small_gram(a, a)` this is one fused pass
    over p, and exactly symmetric.
    """
    return sum(a[k][:, None] * b[k][None, :] for k in np.ndindex(*a.shape[:-1]))


def sequential_factor(
    hx: Float[Array, "K 2 D"],
    hm: Float[Array, "K 2 2"],
    nu: Float[Array, "K 2"],
    r: Float[Array, "K 2 2"],
    index: Int[Array, " 2*K"],
    rows: Float[Array, "t n"],
    inverse: bool = False,
) -> (
    tuple[Float[Array, "K 2 n"], Float[Array, "K 2"], Float[Array, ""], Float[Array, "t n"]]
    | tuple[Float[Array, "K 2 n"], Float[Array, "K 2"], Float[Array, ""], Float[Array, "t n"], Float[Array, "K 2 2*K"]]
):
    """The batch update factor, observation by observation, on the touched rows.

    hx (K, 2, D), hm (K, 2, 2) Jacobians, nu (K, 2) residuals, r (K, 2, 2)
    noise, index (2K,) the observed landmarks' covariance rows; rows (t, n):
    the covariance rows at T = (vehicle, index). Slot k uses its 2x2
    innovation covariance given slots 0..k-1 (the k-th diagonal block of the
    block Cholesky factor L of S) and its residual corrected by the mean
    change so far (Jacobians stay at the prediction): the batch update, exact
    in exact arithmetic. The scan over slots updates [P_T | dx_T] (t, n + 1);
    its outputs are the rows of A.

    With `inverse` the scan also carries Z = sum_j A_j,T^T X_j (t, 2K) and
    yields the block rows X_k = L_kk^-1 (E_k - H_k Z) of L^-1 (block forward
    substitution, since L_kj = H_k A_j^T below the diagonal).
    Returns (A (K, 2, n), e (K, 2), log det S, updated rows (t, n)), and with
    `inverse` also L^-1 as (K, 2, 2K).
    """
    t, n = rows.shape
    d, m = hx.shape[-1], 2 * nu.shape[0]
    touched = jnp.concatenate([jnp.arange(d), index])  # T as covariance columns
    work = jnp.concatenate([rows, jnp.zeros((t, 1 + m * inverse), rows.dtype)], axis=1)

    def observe(work, slot):
        k, h, nu, r = slot  # h = [Hx Hm] (2, D + 2)
        own = d + 2 * k
        hw = small_matmul(h, jnp.concatenate([work[:d], jax.lax.dynamic_slice_in_dim(work, own, 2)]))  # H_k [P_T | dx_T (| Z_T)]
        own_cols = jnp.concatenate([jnp.arange(d), jax.lax.dynamic_slice_in_dim(index, 2 * k, 2)])
        s = small_matmul_t(hw[:, own_cols], h) + r
        if not inverse:
            u, log_det = whiten_2x2(s, jnp.concatenate([hw, nu[:, None]], axis=1))
            e = u[:, -1] - u[:, -2]  # whitened residual, corrected by the mean change of slots 0..k-1
            u = jnp.concatenate([u[:, :-2], -e[:, None]], axis=1)
            return work - small_gram(u[:, touched], u), (u[:, :n], e, log_det)
        own_rows = (jnp.arange(m) == 2 * k + jnp.arange(2)[:, None]).astype(hw.dtype)  # E_k
        u, log_det = whiten_2x2(s, jnp.concatenate([hw[:, : n + 1], nu[:, None], own_rows - hw[:, n + 1 :]], axis=1))
        e = u[:, n + 1] - u[:, n]
        x = u[:, n + 2 :]
        u = jnp.concatenate([u[:, :n], -e[:, None], -x], axis=1)
        return work - small_gram(u[:, touched], u), (u[:, :n], e, log_det, x)

    slots = (jnp.arange(nu.shape[0]), jnp.concatenate([hx, hm], axis=2), nu, r)
    work, (a, e, log_det, *linv) = jax.lax.scan(observe, work, slots)
    return (a, e, jnp.sum(log_det), work[:, :n], *linv)


def _touched_rows(cov, vehicle_rows, index):
    """Rows (t, n) of the covariance at T: vehicle_rows (D, n), then cov[index] with its vehicle columns from vehicle_rows."""
    d = vehicle_rows.shape[0]
    return jnp.concatenate([vehicle_rows, cov[index].at[:, :d].set(vehicle_rows[:, index].T)])


def _set_vehicle_rows(p, rows):
    """p (n, n) with its first D rows set to rows (D, n) and its first D columns to rows^T."""
    d = rows.shape[0]
    return p.at[:d].set(rows).at[:, :d].set(rows.T)


def block_diagonal(blocks: Float[Array, "K 2 2"]) -> Float[Array, "2*K 2*K"]:
    """(2K, 2K) block-diagonal matrix of blocks (K, 2, 2)."""
    k = blocks.shape[0]
    return (jnp.eye(k, dtype=blocks.dtype)[:, None, :, None] * blocks[:, :, None, :]).reshape(2 * k, 2 * k)


def diagonal_blocks(x: Float[Array, "2*K 2*K"]) -> Float[Array, "K 2 2"]:
    """The (K, 2, 2) diagonal blocks of x (2K, 2K)."""
    k = x.shape[0] // 2
    return jnp.einsum("kakb->kab", x.reshape(k, 2, k, 2))


def _forward(cov, vehicle_rows, hx, hm, nu, r, index, inverse=False):
    """The update's outputs (see `touched_update`) and (A, e, P_T[, L^-1]) for its derivative."""
    d = vehicle_rows.shape[0]
    rows = _touched_rows(cov, vehicle_rows, index)
    a, e, log_det, updated, *linv = sequential_factor(hx, hm, nu, r, index, rows, inverse)
    # one pass: P - A^T A, its stale vehicle rows then replaced by the updated ones
    cov = _set_vehicle_rows(cov - small_gram(a, a), updated[:d])
    out = (cov, updated[:d], small_gram(e[..., None], a)[0], jnp.sum(e * e), log_det)
    return out, (a, e, rows, *linv)


@jax.custom_jvp
def touched_update(
    cov: Float[Array, "n n"],
    vehicle_rows: Float[Array, "D n"],
    hx: Float[Array, "K 2 D"],
    hm: Float[Array, "K 2 2"],
    nu: Float[Array, "K 2"],
    r: Float[Array, "K 2 2"],
    index: Int[Array, " 2*K"],
) -> tuple[Float[Array, "n n"], Float[Array, "D n"], Float[Array, " n"], Float[Array, ""], Float[Array, ""]]:
    """Batch update of the covariance cov (n, n) whose vehicle rows are vehicle_rows (D, n)
    (cov's own vehicle rows and columns are ignored, e.g. stale before the prediction).

    hx (K, 2, D), hm (K, 2, 2): Jacobians of the slots (zero where a slot does
    not update); nu (K, 2): residuals (zero there); r (K, 2, 2): noise
    covariances (identity there); index (2K,) int: the observed landmarks'
    covariance rows. Differentiable in all but index (module docstring); cov,
    the vehicle block of vehicle_rows and r are taken as symmetric, so their
    cotangents are exact up to antisymmetric parts (which meet no tangent).
    Returns (cov (n, n), its vehicle rows (D, n), mean change (n,), NIS (), log det S ()).
    """
    return _forward(cov, vehicle_rows, hx, hm, nu, r, index)[0]


class _Factors(NamedTuple):
    """What the derivative reuses from the forward pass (m = 2K, t = D + 2K).

    a (m, n): A; e (m,); rows (t, n): the prior rows P_T; touched (t,): T;
    index (2K,); a_t (m, t): A on the columns T; linv (m, m): L^-1;
    h_w (m, t): L^-1 H on the columns T.
    """

    a: jax.Array
    e: jax.Array
    rows: jax.Array
    touched: jax.Array
    index: jax.Array
    a_t: jax.Array
    linv: jax.Array
    h_w: jax.Array


def _factors(hx, hm, index, e, rows, linv, a=None) -> _Factors:
    """The factors from what the forward pass kept; A itself when given, else
    A = (L^-1 H) P_T, an (m, t) by (t, n) product (cheaper than storing A)."""
    d, k = hx.shape[-1], hx.shape[0]
    e, linv = e.reshape(2 * k), linv.reshape(2 * k, 2 * k)
    touched = jnp.concatenate([jnp.arange(d), index])
    h_w = linv @ jnp.concatenate([hx.reshape(2 * k, d), block_diagonal(hm)], axis=1)  # L^-1 H on the columns T
    a = h_w @ rows if a is None else a.reshape(2 * k, -1)
    return _Factors(a, e, rows, touched, index, a[:, touched], linv, h_w)


def _adjoint(f: _Factors, cts):
    """Cotangents of (cov, vehicle_rows, hx, hm, nu, r) from those of the outputs (linear in cts):
    the transpose of the tangent map of the module docstring, written out.

    The big products are A (G + G^T) (m n^2) and three with the (t, n) rows;
    the m x m ones go through (m, t) factors. The matrix products are dots,
    not sums of outer products: the transpose of this map, the rule's
    tangent map in forward mode, is then made of dots too (as sums of outer
    products it transposes into reductions, twice as slow)."""
    g, g_rows, g_mean, g_nis, g_logdet = cts
    d, n, m = g_rows.shape[0], g.shape[0], f.a.shape[0]
    k, t = m // 2, f.rows.shape[0]
    lm = np.arange(n) >= d
    # P+ = write(cov, vehicle rows) - dgram and vehicle rows out = vehicle rows - dgram[:d], dgram = M^T A + A^T M;
    # the vehicle rows out are P+'s own, so their cotangent joins G's rows before G meets A
    g_full = g.at[:d].add(g_rows)
    g_cov = jnp.where(lm[:, None] & lm[None, :], g, 0.0)
    g_vehicle = g[:, :d].T + jnp.where(lm, g[:d], 0.0) + g_rows
    # M = dW - dS A / 2 with cotangent g_mm = -A (G + G^T); mean change dW^T e + A^T (L^-1 dnu - dS e); NIS; log det S
    g_w = f.e[:, None] * g_mean[None, :] - f.a @ (g_full + g_full.T)
    a_mean = f.a @ g_mean
    w_rows = g_w @ f.rows.T  # (m, t)
    mm_a = (w_rows - f.e[:, None] * (f.rows @ g_mean)[None, :]) @ f.h_w.T  # g_mm A^T, as A = H^ P_T
    g_s = -0.5 * mm_a - a_mean[:, None] * f.e[None, :] - g_nis * f.e[:, None] * f.e[None, :] + g_logdet * jnp.eye(m, dtype=g.dtype)
    # dW = H^ dP_T + L^-1 dH P_T;  dS = X + X^T + H^ dP_TT H^^T + L^-1 dR L^-T,  X = L^-1 dH A_T^T
    s_right = g_s @ jnp.concatenate([f.h_w, f.linv], axis=1)  # [g_s H^ | g_s L^-1]
    g_rows_t = f.h_w.T @ g_w.at[:, f.touched].add(s_right[:, :t])  # H^^T (g_w + g_s H^ on the columns T)
    left = f.linv.T @ jnp.concatenate([w_rows + (g_s + g_s.T) @ f.a_t, (a_mean + 2.0 * g_nis * f.e)[:, None]], axis=1)
    g_hx = left[:, :d].reshape(k, 2, d)
    g_hm = diagonal_blocks(left[:, d:-1])
    g_nu = left[:, -1].reshape(k, 2)
    g_r = jnp.einsum("ika,ikb->kab", f.linv.reshape(m, k, 2), s_right[:, t:].reshape(m, k, 2))  # diagonal blocks of L^-T g_s L^-1
    # P_T = [vehicle rows; cov[index] with its vehicle columns from the vehicle rows]
    g_vehicle = (g_vehicle + g_rows_t[:d]).at[:, f.index].add(g_rows_t[d:, :d].T)
    g_cov = g_cov.at[f.index].add(jnp.where(lm, g_rows_t[d:], 0.0))
    return g_cov, g_vehicle, g_hx, g_hm, g_nu, g_r


@touched_update.defjvp
def _touched_update_jvp(primals, tangents):
    cov, vehicle_rows, hx, hm, nu, r, index = primals
    out, (a, *saved) = _forward(*primals, inverse=True)
    adjoint = functools.partial(_adjoint, _factors(hx, hm, index, *saved, a=a))
    (tangent_out,) = jax.linear_transpose(adjoint, out)(tuple(tangents[:6]))
    return out, tangent_out


@jax.custom_vjp
def touched_update_reverse(
    cov: Float[Array, "n n"],
    vehicle_rows: Float[Array, "D n"],
    hx: Float[Array, "K 2 D"],
    hm: Float[Array, "K 2 2"],
    nu: Float[Array, "K 2"],
    r: Float[Array, "K 2 2"],
    index: Int[Array, " 2*K"],
) -> tuple[Float[Array, "n n"], Float[Array, "D n"], Float[Array, " n"], Float[Array, ""], Float[Array, ""]]:
    """`touched_update` with a reverse-mode rule only (`jax.custom_vjp`): the
    backward pass runs the written adjoint on factors kept from the forward
    pass (e, P_T, L^-1: O(K n) per call; A = L^-1 H P_T is one small product
    away), so no step is recomputed and no (n, n) intermediate is kept.
    Forward-mode differentiation (jax.jvp, jax.jacfwd) is not defined for
    it; use `touched_update` for that."""
    return _forward(cov, vehicle_rows, hx, hm, nu, r, index)[0]


def _reverse_forward(cov, vehicle_rows, hx, hm, nu, r, index):
    out, (_, *saved) = _forward(cov, vehicle_rows, hx, hm, nu, r, index, inverse=True)
    return out, (hx, hm, index, *saved)  # A is recomputed from P_T in the backward pass


def _reverse_backward(kept, cts):
    hx, hm, index, *saved = kept
    return (*_adjoint(_factors(hx, hm, index, *saved), cts), None)


touched_update_reverse.defvjp(_reverse_forward, _reverse_backward)
