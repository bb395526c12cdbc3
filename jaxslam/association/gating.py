"""Gating: squared Mahalanobis distances of observations to predicted landmarks.

Notation shared by the association module, for one scan:

- `z (K, 2)`, `valid (K,)`: observation slots and their occupancy mask;
- `zhat (M, 2)`, `active (M,)`: predicted observations of the M map slots and
  the mask of landmarks that may be associated;
- `C (M, M, 2, 2)`: cross-covariances `H_i P H_j^T` of the predicted
  observations, without measurement noise; `R (2, 2)`: measurement noise.
  Pairing observation k with landmark i has innovation covariance
  `S_i = C[i, i] + R`;
- `residual(z, zhat) -> (2,)`: the innovation of one pairing, a static
  callable (`difference_residual`, or `wrap_bearing_residual` for
  range-bearing sensors).

Gate semantics (Bailey's ekfslam/fastslam convention). With the squared
Mahalanobis distance `D2[k, i]` of observation k to landmark i:

- `D2 < gate_accept`: the pairing is individually compatible and may be made;
- observation left unpaired and `min_i D2[k, i] > gate_new` (or no active
  landmark): it starts a NEW landmark;
- observation left unpaired otherwise (near some landmark, but not paired):
  it is ambiguous and REJECTed, so that no duplicate landmark is created.

Bailey's defaults for his `webmap` world are BAILEY_GATE_REJECT = 4.0 (the
accept gate) and BAILEY_GATE_AUGMENT = 25.0 (the new-landmark gate): pair
below 4, start a landmark above 25 to every landmark, ignore in between.
`chi2_gate(confidence)` gives gates by confidence level instead.

Assignments are int32 arrays `assoc (K,)`: a landmark index >= 0, `NEW`, or
`REJECT` (also used for invalid slots).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, Shaped
from scipy import stats

from jaxslam.linalg import cholesky, mahalanobis_sq, wrap_angle

NEW = -1
REJECT = -2

BAILEY_GATE_REJECT = 4.0
"""Associate only when D2 < 4.0 (Bailey's `webmap` set-up, 2 dof)."""

BAILEY_GATE_AUGMENT = 25.0
"""Create a new landmark only when D2 > 25.0 to every landmark."""


def difference_residual(z: Float[Array, " 2"], zhat: Float[Array, " 2"]) -> Float[Array, " 2"]:
    """Innovation z - zhat of one pairing; z, zhat (2,) -> (2,)."""
    return z - zhat


def wrap_bearing_residual(z: Float[Array, " 2"], zhat: Float[Array, " 2"]) -> Float[Array, " 2"]:
    """Range-bearing innovation; z, zhat (2,) = (range [m], bearing [rad]).

    Returns (range difference [m], bearing difference wrapped to (-pi, pi]).
    """
    d = z - zhat
    return jnp.stack([d[0], wrap_angle(d[1])])


def chi2_gate(confidence: float, dof: int = 2) -> float:
    """Chi-square quantile: the D2 threshold passed with probability `confidence`."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if int(dof) != dof or dof < 1:
        raise ValueError(f"dof must be a positive integer, got {dof}")
    return float(stats.chi2.ppf(confidence, int(dof)))


def innovation_covariances(C: Float[ArrayLike, "M M 2 2"], R: Float[ArrayLike, "2 2"]) -> Float[Array, "M 2 2"]:
    """Individual innovation covariances S_i = C[i, i] + R; C (M, M, 2, 2) -> (M, 2, 2)."""
    check_shape("C", C, (None, None, 2, 2))
    if np.shape(C)[0] != np.shape(C)[1]:
        raise ValueError(f"C must have shape (M, M, 2, 2), got {np.shape(C)}")
    check_shape("R", R, (2, 2))
    blocks = jnp.moveaxis(jnp.diagonal(C, axis1=0, axis2=1), -1, 0)
    return blocks + R


def pairwise_residuals(
    z: Float[ArrayLike, "K 2"],
    valid: Bool[ArrayLike, " K"],
    zhat: Float[ArrayLike, "M 2"],
    active: Bool[ArrayLike, " M"],
    residual: Callable[[Float[Array, " 2"], Float[Array, " 2"]], Float[Array, " 2"]] = difference_residual,
) -> Float[Array, "K M 2"]:
    """Innovations of every (observation, landmark) pairing -> (K, M, 2).

    Entries of invalid slots or inactive landmarks are computed from zeros,
    so padding (even NaN) never reaches the result or its gradients.
    """
    z = jnp.where(valid[:, None], z, 0.0)
    zhat = jnp.where(active[:, None], zhat, 0.0)
    per_landmark = jax.vmap(residual, in_axes=(None, 0))
    return jax.vmap(per_landmark, in_axes=(0, None))(z, zhat)


def pairwise_mahalanobis_sq(
    z: Float[ArrayLike, "K 2"],
    valid: Bool[ArrayLike, " K"],
    zhat: Float[ArrayLike, "M 2"],
    S_diag: Float[ArrayLike, "M 2 2"],
    active: Bool[ArrayLike, " M"],
    residual: Callable[[Float[Array, " 2"], Float[Array, " 2"]], Float[Array, " 2"]] = difference_residual,
) -> Float[Array, "K M"]:
    """Squared Mahalanobis distances D2 (K, M) of observations to landmarks.

    z (K, 2), valid (K,), zhat (M, 2), S_diag (M, 2, 2) innovation covariances
    (C[i, i] + R), active (M,). D2 is +inf where the slot is invalid or the
    landmark inactive. One 2x2 Cholesky factor per landmark, triangular solves.
    """
    _, M = check_scan(z, valid, zhat, active)
    check_shape("S_diag", S_diag, (M, 2, 2))
    return _pairwise_mahalanobis_sq(z, valid, zhat, S_diag, active, residual)


@functools.partial(jax.jit, static_argnames="residual")
def _pairwise_mahalanobis_sq(z, valid, zhat, S_diag, active, residual):
    nu = pairwise_residuals(z, valid, zhat, active, residual)
    eye = jnp.eye(2, dtype=nu.dtype)
    S = jnp.where(active[:, None, None], S_diag, eye)
    d2 = mahalanobis_sq(cholesky(S), nu)
    return jnp.where(valid[:, None] & active[None, :], d2, jnp.inf)


def unpaired_labels(D2: Float[Array, "K M"], valid: Bool[ArrayLike, " K"], gate_new: Float[ArrayLike, ""]) -> Int[Array, " K"]:
    """NEW or REJECT (K,) for observations left unpaired, from D2 (K, M).

    NEW where the slot is valid and its smallest D2 exceeds `gate_new` (inf
    when no landmark is active), REJECT otherwise.
    """
    new = valid & (jnp.min(D2, axis=1, initial=jnp.inf) > gate_new)
    return jnp.where(new, NEW, REJECT).astype(jnp.int32)


def check_shape(name: str, x: Shaped[ArrayLike, "..."], shape: tuple) -> None:
    """Raise ValueError unless x has `shape` (None = any size); works on tracers."""
    got = np.shape(x)
    if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(got)}")


def check_gate(name: str, value: Float[ArrayLike, ""]) -> None:
    """Raise ValueError unless a concrete gate is a positive scalar (tracers pass)."""
    if np.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}")
    if isinstance(value, jax.core.Tracer):
        return
    if not float(value) > 0.0:
        raise ValueError(f"{name} must be positive, got {value}")


def check_gate_order(gate_accept: Float[ArrayLike, ""], gate_new: Float[ArrayLike, ""]) -> None:
    """Raise ValueError if concrete gates have gate_new < gate_accept."""
    if isinstance(gate_accept, jax.core.Tracer) or isinstance(gate_new, jax.core.Tracer):
        return
    if float(gate_new) < float(gate_accept):
        raise ValueError(
            f"gate_new ({gate_new}) must not be below gate_accept ({gate_accept}): "
            "an observation compatible with a landmark would start a duplicate"
        )


def check_mask(name: str, mask: Bool[ArrayLike, " size"], size: int) -> None:
    """Raise ValueError unless mask is a bool array of shape (size,)."""
    check_shape(name, mask, (size,))
    dtype = jnp.result_type(mask)
    if dtype != jnp.bool_:
        raise ValueError(f"{name} must be a bool mask, got dtype {dtype}")


def check_scan(z: Float[ArrayLike, "K 2"], valid: Bool[ArrayLike, " K"], zhat: Float[ArrayLike, "M 2"], active: Bool[ArrayLike, " M"]) -> tuple[int, int]:
    """Check z (K, 2), valid (K,), zhat (M, 2), active (M,); return (K, M)."""
    check_shape("z", z, (None, 2))
    check_shape("zhat", zhat, (None, 2))
    K, M = np.shape(z)[0], np.shape(zhat)[0]
    if K < 1 or M < 1:
        raise ValueError(f"need at least one observation slot and one map slot, got K={K}, M={M}")
    check_mask("valid", valid, K)
    check_mask("active", active, M)
    return K, M
