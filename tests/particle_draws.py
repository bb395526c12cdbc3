"""The random draws of a particle filter's `run` from its key, for the NumPy references that take them pre-drawn."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam.baselines.numpy_rbphd_proposal import ProposalNoise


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


def proposal_draws(key, steps: int, particles: int, hypotheses: int):
    """(init_noise (N, 3), ProposalNoise, resample_uniforms (T,)) as `rbphd` with proposal="measurement" draws them.

    Each particle's key of a step (split as in `run_draws`) is split into the
    key of `jax.random.categorical` (Gumbel noise of the J + 1 mixture
    components, its argmax rule) and that of the standard normals of the
    pose; at a step without a scan the particle's key draws the normals of
    N(m-, P-) (`sample_normal` of one sample).
    """
    init_noise, _, uniforms = run_draws(key, steps, particles)
    return init_noise, ProposalNoise(*(np.asarray(a) for a in _proposal_step_draws(key, steps, particles, hypotheses))), uniforms


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _proposal_step_draws(key, steps, particles, hypotheses):
    def per_particle(kk):
        k_component, k_normal = jax.random.split(kk)
        gumbel = jax.random.gumbel(k_component, (hypotheses + 1,), jnp.float64)
        return gumbel, jax.random.normal(k_normal, (3,), jnp.float64), jax.random.normal(kk, (1, 3), jnp.float64)[0]

    def per_step(k):
        k_sample, _ = jax.random.split(k)
        return jax.vmap(per_particle)(jax.random.split(k_sample, particles))

    return jax.vmap(per_step)(jax.random.split(jax.random.split(key)[1], steps))
