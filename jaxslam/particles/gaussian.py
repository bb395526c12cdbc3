"""Sampling from Gaussians whose covariance may be singular: priors, control noise, proposals."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from jaxslam.linalg import cholesky, symmetrize
from jaxslam.models.motion import MotionModel


def sampling_factor(cov: Float[ArrayLike, "*batch n n"]) -> Float[Array, "*batch n n"]:
    """Lower factor L with L L^T = cov + jitter, for sampling from a PSD cov (..., n, n).

    jitter = diag(100 eps cov_ii + eps^2) (eps the machine epsilon), so a
    rank-deficient or zero covariance has a finite factor.
    """
    cov = symmetrize(cov)
    eps = jnp.finfo(cov.dtype).eps
    diag = jnp.diagonal(cov, axis1=-2, axis2=-1)
    jitter = 100.0 * eps * jnp.abs(diag) + eps * eps
    return cholesky(cov + jitter[..., None] * jnp.eye(cov.shape[-1], dtype=cov.dtype))


def sample_normal(key: PRNGKeyArray, mean: Float[ArrayLike, " D"], cov: Float[ArrayLike, "D D"], n: int) -> Float[Array, "n D"]:
    """(n, D) draws from N(mean (D,), cov (D, D)) (PSD, `sampling_factor`), in the dtype of `mean`."""
    return mean + jax.random.normal(key, (n,) + mean.shape, mean.dtype) @ sampling_factor(cov).T


def sample_motion(
    motion: MotionModel, pose: Float[ArrayLike, " D"], control: Float[ArrayLike, " m"], control_cov: Float[ArrayLike, "m m"], dt: Float[ArrayLike, ""], key: PRNGKeyArray
) -> Float[Array, " D"]:
    """(D,) pose after `control` (m,) perturbed by N(0, control_cov (m, m)) over dt [s].

    The motion-model proposal of FastSLAM 1.0 and of the bootstrap filter.
    """
    eps = jax.random.normal(key, (motion.control_dim,), pose.dtype)
    return motion(pose, control + sampling_factor(control_cov) @ eps, dt)


def sample_motions(
    motion: MotionModel, poses: Float[ArrayLike, "N D"], control: Float[ArrayLike, " m"], control_cov: Float[ArrayLike, "m m"], dt: Float[ArrayLike, ""], key: PRNGKeyArray
) -> Float[Array, "N D"]:
    """(N, D) `sample_motion` of every pose (N, D), with the keys split(key, N)."""
    one = lambda pose, k: sample_motion(motion, pose, control, control_cov, dt, k)  # noqa: E731
    return jax.vmap(one)(poses, jax.random.split(key, poses.shape[0]))
