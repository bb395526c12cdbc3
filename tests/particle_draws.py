"""The random draws of a particle filter's `run` from its key, for the NumPy references that take them pre-drawn."""

import jax
import jax.numpy as jnp
import numpy as np


def run_draws(key, steps: int, particles: int, width: int = 2):
    """(init_noise (N, 3), step_noise (T, N, width), resample_uniforms (T,)) as the particle filters' `run` draws them.

    The key splitting of `jaxslam.filters.base.run` and the filters'
    steps: an init key (the N prior samples) and T step keys, each split into
    N sampling keys (one standard normal of `width` per particle: the control
    noise, width 2, of `rbphd`, `mh_fastslam` and FastSLAM 1.0; FastSLAM 2.0
    samples its pose proposal, width 3) and the key of the systematic
    resampling uniform.
    """
    k_init, k_steps = jax.random.split(key)
    init_noise = jax.random.normal(k_init, (particles, 3), jnp.float64)

    def per_step(k):
        k_sample, k_resample = jax.random.split(k)
        eps = jax.vmap(lambda kk: jax.random.normal(kk, (width,), jnp.float64))(jax.random.split(k_sample, particles))
        return eps, jax.random.uniform(k_resample, (), jnp.float64)

    eps, uniforms = jax.vmap(per_step)(jax.random.split(k_steps, steps))
    return np.asarray(init_noise), np.asarray(eps), np.asarray(uniforms)
