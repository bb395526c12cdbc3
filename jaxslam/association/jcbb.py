"""Joint Compatibility Branch and Bound (Neira and Tardos 2001), inside jit.

The interpretation tree has one level per observation slot, in slot order. At
level k the hypothesis H either pairs observation k with a landmark that is
individually compatible (D2 < gate_accept), unused in H and jointly compatible
with H, or leaves it unpaired (the star branch, tried last). H is jointly
compatible when its joint innovation nu_H and covariance S_H (blocks
C[i_a, i_b] + delta_ab R) give nu_H^T S_H^{-1} nu_H < chi2.ppf(confidence,
2 * pairings).

S_H is never refactorised. With S_H = L L^T (L lower), the search keeps
G = L^{-1} and the whitened innovation w = G nu_H. Appending the pairing
(k, i), with B the cross-covariance of H with landmark i, gives
X = G B, L_c L_c^T = C[i, i] + R - X^T X (a 2x2 Cholesky factor), the new
block row of G, L_c^{-1} [-X^T G, I], and w_c = L_c^{-1} (nu_ki - X^T w); the
joint distance grows by |w_c|^2 >= 0. Each extension costs O(pairs^2) (padded
to O(K^2)); a node entered evaluates all its M children at once. Because G of
a hypothesis is the leading block of G of any extension, one (2K, 2K) matrix
serves the whole depth-first search: going back up the tree only moves the
depth cursor.

Best hypothesis: most pairings, ties broken by the smallest joint distance
(exact ties keep the first one found). A branch is pruned when its pairings
plus the remaining observations that have a compatible landmark cannot exceed
the best pairings, or can only equal them with a joint distance (which never
decreases down the tree) already no smaller than the best one. This refines
the classical bound "pairings + remaining <= best" so that the tie-break is
honoured; the result is the exact optimum over the interpretation tree
whenever the search completes. Children are tried in increasing joint
distance, then the star branch. The search effort `max_nodes` counts tree
nodes generated (a child entered, or a complete hypothesis evaluated at the
last level).
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float
from scipy import stats

from jaxslam.association.gating import (
    BAILEY_GATE_AUGMENT,
    check_gate,
    check_gate_order,
    check_scan,
    check_shape,
    chi2_gate,
    difference_residual,
    innovation_covariances,
    pairwise_mahalanobis_sq,
    pairwise_residuals,
    unpaired_labels,
)
from jaxslam.linalg import cholesky, inverse_lower_2x2, whiten

DEFAULT_MAX_NODES = 10_000


class JCBBResult(NamedTuple):
    """Outcome of one JCBB search.

    assoc:     (K,) int32 landmark index, NEW or REJECT per observation slot.
    pairings:  () int32 number of pairings in the chosen hypothesis.
    joint_d2:  () joint squared Mahalanobis distance of that hypothesis.
    truncated: () bool, True when `max_nodes` stopped the search before it
               was complete (the result is then the best hypothesis found).
    """

    assoc: jax.Array
    pairings: jax.Array
    joint_d2: jax.Array
    truncated: jax.Array


class _Search(NamedTuple):
    """Depth-first search state; "depth d" = observations 0..d-1 decided."""

    depth: jax.Array  # () int32, the node being expanded
    remaining: jax.Array  # (K, M+1) bool, children not yet tried (last = star)
    child_d2: jax.Array  # (K, M+1) joint distance of each child, inf = incompatible
    path: jax.Array  # (K,) int32 landmark chosen at each depth, -1 = star
    npair: jax.Array  # (K,) int32 pairings of the hypothesis at each depth
    d2: jax.Array  # (K,) joint distance of the hypothesis at each depth
    pair_lm: jax.Array  # (K,) int32 landmark of each pairing, in pairing order
    inv_chol: jax.Array  # (2K, 2K) G = L^{-1}, S_H = L L^T (leading 2 * npair block)
    white: jax.Array  # (2K,) G nu_H (leading 2 * npair entries)
    used: jax.Array  # (M,) bool landmarks paired in the current hypothesis
    best_path: jax.Array  # (K,) int32
    best_n: jax.Array  # () int32
    best_d2: jax.Array  # ()
    nodes: jax.Array  # () int32 tree nodes generated so far
    done: jax.Array  # () bool search space exhausted


def jcbb(
    z: Float[ArrayLike, "K 2"],
    valid: Bool[ArrayLike, " K"],
    zhat: Float[ArrayLike, "M 2"],
    active: Bool[ArrayLike, " M"],
    C: Float[ArrayLike, "M M 2 2"],
    R: Float[ArrayLike, "2 2"],
    *,
    residual: Callable[[Float[Array, " 2"], Float[Array, " 2"]], Float[Array, " 2"]] = difference_residual,
    confidence: float = 0.99,
    gate_accept: Float[ArrayLike, ""] | None = None,
    gate_new: Float[ArrayLike, ""] = BAILEY_GATE_AUGMENT,
    max_nodes: int = DEFAULT_MAX_NODES,
) -> JCBBResult:
    """Jointly compatible association of one scan.

    z (K, 2), valid (K,) observation slots; zhat (M, 2), active (M,) predicted
    landmark observations; C (M, M, 2, 2) their cross-covariances (no noise);
    R (2, 2) measurement noise. `residual` is a static callable (z, zhat) ->
    (2,). `confidence` sets the joint gates chi2.ppf(confidence, 2n);
    `gate_accept` (default chi2.ppf(confidence, 2)) the individual gate;
    `gate_new` decides NEW versus REJECT for unpaired observations, as in
    `nearest_neighbour`. `max_nodes` bounds the tree nodes generated (a
    Python int as a rule; a traced integer also works, e.g. under vmap).
    """
    K, M = check_scan(z, valid, zhat, active)
    check_shape("C", C, (M, M, 2, 2))
    check_shape("R", R, (2, 2))
    _check_noise(R)
    default_gate = chi2_gate(confidence, 2)
    _check_max_nodes(max_nodes)
    if gate_accept is None:
        gate_accept = default_gate
    check_gate("gate_accept", gate_accept)
    check_gate("gate_new", gate_new)
    check_gate_order(gate_accept, gate_new)
    return _jcbb(
        z, valid, zhat, active, C, R, gate_accept, gate_new, max_nodes, residual=residual, confidence=float(confidence)
    )


@functools.partial(jax.jit, static_argnames=("residual", "confidence"))
def _jcbb(z, valid, zhat, active, C, R, gate_accept, gate_new, max_nodes, *, residual, confidence) -> JCBBResult:
    K, M = z.shape[0], zhat.shape[0]
    dtype = jnp.result_type(z, zhat, C, R, jnp.float32)
    z, zhat, C, R = (jnp.asarray(a, dtype) for a in (z, zhat, C, R))
    valid = jnp.asarray(valid)
    active = jnp.asarray(active)
    C = jnp.where((active[:, None] & active[None, :])[..., None, None], C, 0.0)
    S_diag = innovation_covariances(C, R)
    D2 = pairwise_mahalanobis_sq(z, valid, zhat, S_diag, active, residual)
    nu = pairwise_residuals(z, valid, zhat, active, residual)
    compatible = D2 < gate_accept
    has_candidate = compatible.any(axis=1).astype(jnp.int32)
    # suffix[d] = observations d..K-1 that could still be paired
    suffix = jnp.concatenate([jnp.cumsum(has_candidate[::-1])[::-1], jnp.zeros((1,), jnp.int32)])
    joint_gate = jnp.asarray(
        [np.inf] + [stats.chi2.ppf(confidence, 2 * n) for n in range(1, K + 1)], dtype
    )

    def children(inv_chol, white, n, d2, pair_lm, used, k):
        """Joint distances (M+1,) of the children of a node deciding observation k."""
        candidate = compatible[k] & ~used
        w, _, _ = _extension_terms(inv_chol, white, n, C[pair_lm], S_diag, nu[k], candidate)
        child = d2 + jnp.sum(w * w, axis=-1)
        ok = candidate & (child < joint_gate[n + 1])
        return jnp.concatenate([jnp.where(ok, child, jnp.inf), d2[None]])

    def bound_ok(child_d2, n, d, best_n, best_d2):
        """Children (..., M+1) that can still beat the best hypothesis."""
        is_pair = jnp.arange(M + 1) < M
        potential = n[..., None] + is_pair + suffix[d + 1][..., None]
        return (potential > best_n) | ((potential == best_n) & (child_d2 < best_d2))

    def step(s: _Search) -> _Search:
        d = s.depth
        n = s.npair[d]
        eligible = s.remaining[d] & bound_ok(s.child_d2[d], n, d, s.best_n, s.best_d2)
        lm_eligible = eligible[:M]
        c = jnp.where(
            lm_eligible.any(),
            jnp.argmin(jnp.where(lm_eligible, s.child_d2[d, :M], jnp.inf)),
            M,
        ).astype(jnp.int32)
        expand = eligible.any()
        is_pair = c < M
        lm = jnp.where(is_pair, c, -1).astype(jnp.int32)
        child_n = n + is_pair.astype(jnp.int32)
        child_d2 = s.child_d2[d, c]
        leaf = d == K - 1
        descend = expand & ~leaf
        backtrack = ~expand

        # a leaf reached past the bound always improves on the best
        path = s.path.at[d].set(lm)
        better = expand & leaf & ((child_n > s.best_n) | ((child_n == s.best_n) & (child_d2 < s.best_d2)))
        best_path = jnp.where(better, path, s.best_path)
        best_n = jnp.where(better, child_n, s.best_n)
        best_d2 = jnp.where(better, child_d2, s.best_d2)

        # descend: append the pairing (d, c) to the inverse factor
        c_lm = jnp.minimum(c, M - 1)
        cross = C[s.pair_lm, c_lm][:, None]
        w_c, row = _inverse_factor_row(s.inv_chol, s.white, n, cross, S_diag[c_lm][None], nu[d, c_lm][None])
        grow = descend & is_pair
        grown = jax.lax.dynamic_update_slice(s.inv_chol, row, (2 * n, jnp.zeros_like(n)))
        inv_chol = jnp.where(grow, grown, s.inv_chol)
        white = jnp.where(grow, jax.lax.dynamic_update_slice(s.white, w_c, (2 * n,)), s.white)
        pair_lm = jnp.where(grow, s.pair_lm.at[n].set(c_lm), s.pair_lm)

        # backtrack: release the landmark chosen at the parent
        parent = jnp.maximum(d - 1, 0)
        release = backtrack & (d > 0) & (s.path[parent] >= 0)
        slot = jnp.where(grow, c_lm, jnp.maximum(s.path[parent], 0))
        used = s.used.at[slot].set(jnp.where(grow, True, jnp.where(release, False, s.used[slot])))

        nxt = jnp.minimum(d + 1, K - 1)
        row_d2 = children(inv_chol, white, child_n, child_d2, pair_lm, used, nxt)
        remaining = s.remaining.at[d, c].set(s.remaining[d, c] & ~expand)
        remaining = jnp.where(descend, remaining.at[nxt].set(jnp.isfinite(row_d2)), remaining)
        child_table = jnp.where(descend, s.child_d2.at[nxt].set(row_d2), s.child_d2)

        return _Search(
            depth=jnp.where(descend, d + 1, jnp.where(backtrack, parent, d)).astype(jnp.int32),
            remaining=remaining,
            child_d2=child_table,
            path=jnp.where(descend, path, s.path),
            npair=jnp.where(descend, s.npair.at[nxt].set(child_n), s.npair),
            d2=jnp.where(descend, s.d2.at[nxt].set(child_d2), s.d2),
            pair_lm=pair_lm,
            inv_chol=inv_chol,
            white=white,
            used=used,
            best_path=best_path,
            best_n=best_n,
            best_d2=best_d2,
            nodes=s.nodes + expand.astype(jnp.int32),
            done=backtrack & (d == 0),
        )

    zero_i = jnp.zeros((), jnp.int32)
    zero_f = jnp.zeros((), dtype)
    inv_chol0 = jnp.eye(2 * K, dtype=dtype)
    white0 = jnp.zeros((2 * K,), dtype)
    pair_lm0 = jnp.zeros((K,), jnp.int32)
    used0 = jnp.zeros((M,), bool)
    row0 = children(inv_chol0, white0, zero_i, zero_f, pair_lm0, used0, 0)
    init = _Search(
        depth=zero_i,
        remaining=jnp.zeros((K, M + 1), bool).at[0].set(jnp.isfinite(row0)),
        child_d2=jnp.full((K, M + 1), jnp.inf, dtype).at[0].set(row0),
        path=jnp.full((K,), -1, jnp.int32),
        npair=jnp.zeros((K,), jnp.int32),
        d2=jnp.zeros((K,), dtype),
        pair_lm=pair_lm0,
        inv_chol=inv_chol0,
        white=white0,
        used=used0,
        best_path=jnp.full((K,), -1, jnp.int32),
        best_n=zero_i,
        best_d2=zero_f,
        nodes=zero_i,
        done=jnp.zeros((), bool),
    )
    s = jax.lax.while_loop(lambda s: ~s.done & (s.nodes < max_nodes), step, init)

    # stopped early only if some untried child at the current depth or above could still win
    depths = jnp.arange(K)
    open_children = s.remaining & (depths <= s.depth)[:, None]
    open_children &= bound_ok(s.child_d2, s.npair, depths, s.best_n, s.best_d2)
    truncated = ~s.done & open_children.any()

    paired = s.best_path >= 0
    assoc = jnp.where(paired, s.best_path, unpaired_labels(D2, valid, gate_new))
    return JCBBResult(assoc.astype(jnp.int32), s.best_n, s.best_d2, truncated)


def _inverse_factor_row(inv_chol, white, n, cross, S_new, nu_new):
    """Whitened innovation (2,) and new block row (2, 2K) of G for one appended pairing."""
    w, x, lc = _extension_terms(inv_chol, white, n, cross, S_new, nu_new, jnp.ones((1,), bool))
    lc_inv = inverse_lower_2x2(lc[0])
    row = -lc_inv @ (x[:, 0, :].T @ inv_chol)
    row = jax.lax.dynamic_update_slice(row, lc_inv, (jnp.zeros_like(n), 2 * n))
    return w[0], row


def _extension_terms(inv_chol, white, n, cross, S_new, nu_new, candidate):
    """Terms of appending each of J candidate pairings to the hypothesis H.

    inv_chol (2K, 2K), white (2K,): G and whitened innovation of H with n
    pairings (rows from 2n on are ignored); cross (K, J, 2, 2): blocks
    C[i_a, j] for the pairings a of H; S_new (J, 2, 2) = C[j, j] + R;
    nu_new (J, 2); candidate (J,) bool (the others get an identity Schur
    complement, keeping padding finite). Returns the whitened innovations
    w (J, 2), X = G B (2K, J, 2) and the new diagonal factors L_c (J, 2, 2).
    """
    two_k = inv_chol.shape[0]
    J = S_new.shape[0]
    in_h = jnp.arange(two_k) < 2 * n
    B = jnp.swapaxes(cross, 1, 2).reshape(two_k, 2 * J)
    B = jnp.where(in_h[:, None], B, 0.0)
    X = jnp.where(in_h[:, None], inv_chol @ B, 0.0).reshape(two_k, J, 2)
    schur = S_new - jnp.einsum("rja,rjb->jab", X, X)
    schur = jnp.where(candidate[:, None, None], schur, jnp.eye(2, dtype=schur.dtype))
    lc = cholesky(schur)
    r = nu_new - jnp.einsum("rja,r->ja", X, jnp.where(in_h, white, 0.0))
    w = whiten(lc, r)
    return w, X, lc


def _check_max_nodes(max_nodes) -> None:
    """Raise ValueError unless a concrete max_nodes is a positive integer scalar."""
    if np.ndim(max_nodes) != 0:
        raise ValueError(f"max_nodes must be a scalar, got shape {np.shape(max_nodes)}")
    if isinstance(max_nodes, jax.core.Tracer):
        return
    if isinstance(max_nodes, bool) or int(max_nodes) != max_nodes or max_nodes < 1:
        raise ValueError(f"max_nodes must be a positive integer, got {max_nodes}")


def _check_noise(R) -> None:
    """Raise ValueError unless a concrete R is symmetric positive definite."""
    if isinstance(R, jax.core.Tracer):
        return
    r = np.asarray(R, dtype=float)
    if not np.all(np.isfinite(r)):
        raise ValueError("R contains NaN or infinite values")
    if not np.allclose(r, r.T, atol=1e-12 * max(1.0, np.abs(r).max())):
        raise ValueError("R must be symmetric")
    if np.linalg.eigvalsh(r).min() <= 0.0:
        raise ValueError("R must be positive definite")

