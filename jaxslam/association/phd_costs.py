"""The assignment cost matrix of a GM-PHD map against one scan (PHD-SLAM 2.0/3.0).

Rows are the M map components i considered (in view), columns the K
measurement slots j and then one miss column per component. Row i costs

- `-(log P_D,i + log w_i - log c(z_j) + log N(z_j; ...))` for measurement j
  inside its gate (+inf outside it, or when P_D,i = 0),
- `-(log(1 - P_D,i) + log w_i)` in its own miss column (+inf when P_D,i = 1),
- +inf in the miss columns of the other components.

A measurement no row takes is clutter: its term c(z_j) cancels against the
normalisation of the PHD update, so an assignment's cost is the negative log
of its unnormalised weight (Kaltiokallio et al., "A multihypotheses
importance density for SLAM in cluttered scenarios", T-RO 2024; their code's
`cost_matrix.m` builds the same matrix, as log-weights, with an ellipsoidal
gate on the squared Mahalanobis distance and P_D = 0 outside the field of
view). Masked rows are forced onto their own miss column
at zero cost, masked measurement columns are +inf for every row, so that the
shapes stay fixed and masked slots change no cost.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from jaxslam.association.gating import check_mask, check_shape


def phd_assignment_costs(
    log_likelihood: Float[ArrayLike, "M K"],
    in_gate: Bool[ArrayLike, "M K"],
    log_weight: Float[ArrayLike, " M"],
    detection: Float[ArrayLike, " M"],
    clutter: Float[ArrayLike, "*K"],
    component_mask: Bool[ArrayLike, " M"],
    measurement_mask: Bool[ArrayLike, " K"],
) -> Float[Array, "M K+M"]:
    """Cost matrix (M, K + M) of assigning M map components to K measurements or to a miss.

    log_likelihood (M, K): log N(z_j; h(pose, mu_i), S_ij) of each pair;
    in_gate (M, K): the pairs inside the gate; log_weight (M,): log w_i;
    detection (M,): P_D of each component, in [0, 1]; clutter: the clutter
    intensity c(z_j) > 0 at each measurement, (K,) or a scalar, in the units
    of the likelihood's density; component_mask (M,), measurement_mask (K,):
    the slots that take part. Differentiable in the log-likelihoods, log
    weights, detection probabilities and clutter.
    """
    check_shape("log_likelihood", log_likelihood, (None, None))
    M, K = np.shape(log_likelihood)
    check_shape("in_gate", in_gate, (M, K))
    check_shape("log_weight", log_weight, (M,))
    check_shape("detection", detection, (M,))
    if np.ndim(clutter) not in (0, 1) or (np.ndim(clutter) == 1 and np.shape(clutter) != (K,)):
        raise ValueError(f"clutter must be a scalar or have shape ({K},), got shape {np.shape(clutter)}")
    check_mask("component_mask", component_mask, M)
    check_mask("measurement_mask", measurement_mask, K)
    return _phd_assignment_costs(log_likelihood, in_gate, log_weight, detection, clutter, component_mask, measurement_mask)


@jax.jit
def _phd_assignment_costs(log_likelihood, in_gate, log_weight, detection, clutter, component_mask, measurement_mask):
    dtype = jnp.result_type(log_likelihood, log_weight, detection, clutter, jnp.float32)
    log_likelihood, log_weight, detection, clutter = (jnp.asarray(a, dtype) for a in (log_likelihood, log_weight, detection, clutter))
    K = log_likelihood.shape[1]
    detectable = detection > 0.0
    missable = detection < 1.0
    log_detect = jnp.log(jnp.where(detectable, detection, 1.0))
    log_miss = jnp.log(jnp.where(missable, 1.0 - detection, 1.0))
    pair = log_detect[:, None] + log_weight[:, None] - jnp.log(jnp.broadcast_to(clutter, (K,)))[None, :] + log_likelihood
    pair_ok = jnp.asarray(in_gate) & detectable[:, None] & jnp.asarray(measurement_mask)[None, :]
    detect = jnp.where(pair_ok, pair, -jnp.inf)
    miss = jnp.where(missable, log_miss + log_weight, -jnp.inf)
    return assignment_cost_matrix(detect, miss, jnp.asarray(component_mask))


def assignment_cost_matrix(detect: Float[Array, "M K"], miss: Float[Array, " M"], component_mask: Bool[Array, " M"]) -> Float[Array, "M K+M"]:
    """The cost matrix -[detect | diag(miss)] (M, K + M) of the log-weights of
    the detections detect (M, K) and of the misses miss (M,), -inf where
    forbidden (+inf cost); a masked row (component_mask False) may only take
    its own miss column, at cost 0."""
    m = miss.shape[0]
    detected = jnp.where(component_mask[:, None], -detect, jnp.inf)
    own_miss = jnp.where(component_mask, -miss, 0.0)
    missed = jnp.where(jnp.eye(m, dtype=bool), own_miss[:, None], jnp.inf)
    return jnp.concatenate([detected, missed], axis=1)
