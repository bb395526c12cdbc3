"""Weighted estimates of a particle set: normalised weights, log-likelihood and pose moments."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp
from jaxtyping import Array, ArrayLike, Float, Int

from jaxslam.linalg import symmetrize, wrap_angle

HEADING = 2
"""Index of the heading [rad] in every motion model's state."""


def weighted_pose(
    poses: Float[ArrayLike, "N D"], pose_covs: Float[ArrayLike, "N D D"] | None, log_weights: Float[ArrayLike, " N"], reference: Int[ArrayLike, ""]
) -> tuple[Float[Array, " D"], Float[Array, "D D"]]:
    """Weighted mean (D,) and covariance (D, D) of particle poses (N, D).

    log_weights (N,) normalised; pose_covs (N, D, D): each particle's own pose
    covariance, added to the spread (None: the poses are points). The heading
    is averaged on the circle around the heading of particle `reference`
    (so the mean stays on its unwrapped branch) and its deviations are wrapped.
    """
    w = jnp.exp(log_weights)
    th = poses[:, HEADING]
    rel = wrap_angle(th - th[reference])
    mean_th = th[reference] + jnp.arctan2(w @ jnp.sin(rel), w @ jnp.cos(rel))
    mean = (w @ poses).at[HEADING].set(mean_th)
    dev = poses - mean
    dev = dev.at[:, HEADING].set(wrap_angle(dev[:, HEADING]))
    cov = jnp.einsum("n,ni,nj->ij", w, dev, dev)
    if pose_covs is not None:
        cov = cov + jnp.einsum("n,nij->ij", w, pose_covs)
    return mean, symmetrize(cov)


class WeightedEstimate(NamedTuple):
    """log_weights (N,) normalised (logsumexp = 0); log_likelihood (): logsumexp
    of the unnormalised log-weights; best () int: the highest-weight particle;
    pose_mean (D,), pose_cov (D, D): `weighted_pose` around it."""

    log_weights: jax.Array
    log_likelihood: jax.Array
    best: jax.Array
    pose_mean: jax.Array
    pose_cov: jax.Array


def weighted_estimate(log_weights: Float[ArrayLike, " N"], poses: Float[ArrayLike, "N D"], pose_covs: Float[ArrayLike, "N D D"] | None = None) -> WeightedEstimate:
    """Normalise unnormalised log-weights (N,) of particle poses (N, D) and estimate the pose.

    With the previous normalised log-weights plus the incremental ones,
    log_likelihood is log sum_i W_i w_i, the particle estimate of the
    log-likelihood increment. pose_covs (N, D, D) or None as in `weighted_pose`.
    """
    log_lik = logsumexp(log_weights)
    log_w = log_weights - log_lik
    best = jnp.argmax(log_w)
    pose_mean, pose_cov = weighted_pose(poses, pose_covs, log_w, best)
    return WeightedEstimate(log_w, log_lik, best, pose_mean, pose_cov)
