"""Nearest-neighbour association with mutual exclusion (individual compatibility)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxslam.association.gating import REJECT, check_gate, check_gate_order, check_mask, check_shape, unpaired_labels


def nearest_neighbour(D2: Float[ArrayLike, "K M"], valid: Bool[ArrayLike, " K"], gate_accept: Float[ArrayLike, ""], gate_new: Float[ArrayLike, ""]) -> Int[Array, " K"]:
    """Greedy nearest-neighbour assignment from squared distances D2 (K, M).

    Pairs (k, i) with D2[k, i] < gate_accept are taken in increasing D2 order
    (ties: lowest k, then lowest i), each observation and each landmark used at
    most once. An observation left unpaired is NEW if its smallest D2 over all
    landmarks exceeds gate_new (inf entries = inactive landmarks), else REJECT;
    invalid slots are REJECT. Returns assoc (K,) int32.
    """
    check_shape("D2", D2, (None, None))
    K = np.shape(D2)[0]
    check_mask("valid", valid, K)
    check_gate("gate_accept", gate_accept)
    check_gate("gate_new", gate_new)
    check_gate_order(gate_accept, gate_new)
    return _nearest_neighbour(D2, valid, gate_accept, gate_new)


@jax.jit
def _nearest_neighbour(D2, valid, gate_accept, gate_new):
    K, M = D2.shape
    compatible = valid[:, None] & (D2 < gate_accept)

    def take_closest(_, carry):
        assoc, obs_free, lm_free = carry
        free = compatible & obs_free[:, None] & lm_free[None, :]
        masked = jnp.where(free, D2, jnp.inf)
        k, i = jnp.unravel_index(jnp.argmin(masked), (K, M))
        take = free[k, i]
        assoc = assoc.at[k].set(jnp.where(take, i, assoc[k]).astype(jnp.int32))
        obs_free = obs_free.at[k].set(obs_free[k] & ~take)
        lm_free = lm_free.at[i].set(lm_free[i] & ~take)
        return assoc, obs_free, lm_free

    init = (jnp.full((K,), REJECT, jnp.int32), valid, jnp.ones((M,), bool))
    assoc, obs_free, _ = jax.lax.fori_loop(0, K, take_closest, init)
    paired = valid & ~obs_free
    return jnp.where(paired, assoc, unpaired_labels(D2, valid, gate_new))
