"""The covariance write of EKF-SLAM's landmark initialisation, and its reverse-mode rule.

Landmarks seen for the first time get the covariance rows (Dissanayake et
al.; Bailey's ekfslam `augment`)

    P_mx = Gx [P_vv P_vm],   P_mm = Gx P_vv Gx^T + Gz R Gz^T,

for every observation slot at once (static shapes): slot k's two rows are
written at its landmark's entries `index` (2K,), or dropped (index n or
more) when the slot creates nothing. `write_new_rows` is the write as plain
JAX (differentiable in both modes); `write_new_rows_reverse` is the same
write with a written reverse-mode rule (`jax.custom_vjp`). With G the
cotangent of the written covariance, G_I = G[index] + G[:, index]^T the
cotangent of the rows (their row and column copies), the rule is

    cov: G with the rows and columns `index` zeroed (overwritten),
    block B = sym(G[index][:, index]),  pre-rows R = G_I off the columns `index`,
    Gx: R [P_vv P_vm]^T + B Gx (P_vv + P_vv^T),   vehicle rows: Gx^T R (+ Gx^T B Gx on P_vv),
    Gz R Gz^T blocks: the 2x2 diagonal blocks of B,

a few products of (2K, n) rows, where JAX's own transpose of the write
(its scatters, the elementwise products, the block-diagonal assembly) is
many small operations per step, mostly on slots that create nothing and
have zero cotangents (value-and-gradient of the EKF's likelihood on
`bench`, 100 runs x 1000 steps: 3.12 s against 3.22 s, one process).

Shapes: D vehicle state size, K observation slots, n covariance size.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from jaxslam.filters.ekf_update import block_diagonal, diagonal_blocks, small_matmul
from jaxslam.linalg import symmetrize


def write_rows(p: Float[Array, "n n"], index: slice | Int[Array, " r"], rows: Float[Array, "r n"]) -> Float[Array, "n n"]:
    """p with its rows and columns `index` (a slice or (r,) distinct indices, n or more = skip) set to rows (r, n) and rows^T."""
    return p.at[index].set(rows, mode="drop", unique_indices=True).at[:, index].set(rows.T, mode="drop", unique_indices=True)


def _new_rows(vehicle_rows, gx, meas, index):
    """The new landmarks' rows (2K, n): Gx [P_vv P_vm] with the new-new blocks
    Gx P_vv Gx^T + blockdiag(meas) at the columns `index`."""
    d = vehicle_rows.shape[0]
    rows = small_matmul(gx, vehicle_rows)  # Gx [P_vv P_vm]
    block = rows[:, :d] @ gx.T + block_diagonal(meas)
    return rows.at[:, index].set(symmetrize(block), mode="drop", unique_indices=True)


def write_new_rows(
    cov: Float[Array, "n n"], vehicle_rows: Float[Array, "D n"], gx: Float[Array, "2*K D"], meas: Float[Array, "K 2 2"], index: Int[Array, " 2*K"]
) -> Float[Array, "n n"]:
    """cov (n, n) with the new landmarks' rows and columns written.

    vehicle_rows (D, n): [P_vv P_vm] (the updated vehicle rows); gx (2K, D):
    the inverse sensor model's pose Jacobians, stacked; meas (K, 2, 2):
    Gz R Gz^T per slot; index (2K,) int: the entries of each slot's landmark,
    n or more (each its own) for slots that create nothing.
    """
    return write_rows(cov, index, _new_rows(vehicle_rows, gx, meas, index))


@jax.custom_vjp
def write_new_rows_reverse(
    cov: Float[Array, "n n"], vehicle_rows: Float[Array, "D n"], gx: Float[Array, "2*K D"], meas: Float[Array, "K 2 2"], index: Int[Array, " 2*K"]
) -> Float[Array, "n n"]:
    """`write_new_rows` with the written reverse-mode rule of the module
    docstring (`jax.custom_vjp`; forward mode is not defined for it)."""
    return write_new_rows(cov, vehicle_rows, gx, meas, index)


def _reverse_forward(cov, vehicle_rows, gx, meas, index):
    return write_new_rows(cov, vehicle_rows, gx, meas, index), (vehicle_rows, gx, index)


def _reverse_backward(kept, g):
    vehicle_rows, gx, index = kept
    n, d = g.shape[0], vehicle_rows.shape[0]
    written = index < n
    at = jnp.where(written, index, 0)
    g_rows = jnp.where(written[:, None], g[at] + g[:, at].T, 0.0)  # (2K, n)
    g_cov = write_rows(g, index, jnp.zeros_like(g_rows))  # overwritten
    # through symmetrize: the rows' entries at the columns index, G_II + G_II^T, halved
    g_block = jnp.where(written[None, :], 0.5 * g_rows[:, at], 0.0)
    g_pre = g_rows.at[:, index].set(0.0, mode="drop", unique_indices=True)  # Gx [P_vv P_vm] off the columns index
    p_vv = vehicle_rows[:, :d]
    g_gx = g_pre @ vehicle_rows.T + g_block @ gx @ (p_vv + p_vv.T)
    g_vehicle = (gx.T @ g_pre).at[:, :d].add(gx.T @ g_block @ gx)
    g_meas = diagonal_blocks(g_block)
    return g_cov, g_vehicle, g_gx, g_meas, None


write_new_rows_reverse.defvjp(_reverse_forward, _reverse_backward)
