"""FastSLAM 1.0 and 2.0 (Montemerlo, Thrun, Koller and Wegbreit, AAAI 2002 and IJCAI 2003).

A Rao-Blackwellised particle filter: N particles, each a vehicle pose and a
map of independent 2x2 landmark EKFs conditioned on that particle's path.
Shapes below: N particles, D vehicle state size, m control size, L landmark
capacity per particle, K observation slots.

One step, for every particle (one code path, `jax.vmap` over particles):
1. Pose prediction.
   - version 1: sample the control, u + chol(Q) eps, and push it through the
     motion model (the pose stays a point).
   - version 2: propagate the pose as a Gaussian, mean f(x, u), covariance
     F P F^T + G Q G^T. As in Bailey's fastslam2 the pose is sampled only at
     a scan that observes something, so through steps without observations
     (e.g. between the 0.2 s scans of `webmap`) the particle's pose stays
     Gaussian and its covariance accumulates.
2. Association and proposal, observation by observation (`lax.scan` over the
   K slots). For each observation the predictive innovation covariance of a
   landmark is S = Hx Sigma Hx^T + Hm P Hm^T + R at the current pose mean
   (Sigma = 0 in version 1, where the pose is already sampled).
   - association="known": the label names the landmark (labels >= L are
     counted as overflow; -1 is clutter and ignored). Labels must be unique
     within a scan; a repeated label is ignored.
   - association="ml": per-particle maximum likelihood over the active
     landmarks not yet used in this scan (mutual exclusion), against the
     new-landmark likelihood log p0 = log N(d; 0, R) at squared Mahalanobis
     distance d^T R^-1 d = `new_landmark_gate`, i.e. a new landmark is made
     when no landmark explains the observation better than an exactly known
     landmark at that distance would (Montemerlo's p0 rule). New landmarks
     take the next free slot; with none free the observation is overflow.
   Version 2 folds each associated observation into the pose proposal in
   covariance form, K = Sigma Hx^T S^-1, mu <- mu + K nu, Sigma <- (I - K Hx)
   Sigma (I - K Hx)^T + K Z K^T with Z = Hm P Hm^T + R (Joseph form). This is
   Sigma <- (Hx^T Z^-1 Hx + Sigma^-1)^-1, mu <- mu + Sigma Hx^T Z^-1 nu of
   the paper without inverting Sigma, so a rank-deficient G Q G^T (two
   controls, three pose entries) needs no regularisation; the Jacobians are
   re-evaluated at the refined mean for every observation (Bailey's
   `sample_proposal`).
3. Version 2 samples the pose from N(mu, Sigma) (if the scan observed
   anything). The Cholesky factor used for sampling adds a jitter of
   100 eps_machine times each diagonal entry plus eps_machine^2, so singular
   covariances (rank-deficient or zero) can be sampled; the same factor
   samples the control noise of version 1.
4. Importance weight.
   - version 1: the product over updated landmarks of N(nu; 0, Hm P Hm^T + R)
     at the sampled pose.
   - version 2: the product over updated landmarks of the predictive
     N(nu; 0, Hx Sigma Hx^T + Hm P Hm^T + R) of step 2. The first factor is
     the FastSLAM 2.0 weight at the predicted pose; each later factor is the
     same formula conditioned on the observations before it, so that for
     several observations the product is the joint likelihood of the scan
     (exactly so for a linear model: the observations share the pose
     uncertainty) rather than a product that counts the pose uncertainty
     once per observation.
   With ML association every observation without a landmark (new or
   overflow) contributes the factor p0.
5. Landmark EKF updates at the (sampled) pose, Jacobian w.r.t. the landmark
   only; new landmarks from the inverse sensor model, P = Gz R Gz^T.
6. Landmark management (ML only): every active landmark counts its sightings
   and its misses (predicted in view at the particle's pose in a scan that
   holds at least one observation, but not associated). A landmark with
   `max_misses` misses and fewer than `min_seen` sightings is deleted and its
   slot reused; min_seen = 0 switches deletion off.
Then the log-weights are normalised and resampled when the effective sample
size falls below `ess_threshold` N (`jaxslam.particles.adaptive`).

Per-step estimates use the weighted particles before resampling: the pose
mean (circular mean for the heading) and covariance (spread of the particles
plus, in version 2, their own pose covariances). The MAP particle is the one
of highest weight; `final_map` returns its map.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

from jaxslam.filters import particle_options
from jaxslam.baselines import numpy_fastslam
from jaxslam.filters.base import BenchSetup, Built, Family, Option
from jaxslam.linalg import joseph_update, symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.sim import bench_scenario
from jaxslam.validation import check_int, check_noise_covariances, check_positive_number
from jaxslam.particles.estimate import weighted_estimate
from jaxslam.particles.gaussian import sample_motion, sample_normal, sampling_factor
from jaxslam.particles.landmarks import Innovation, innovation, landmark_init, landmark_posterior, new_landmark_log_likelihood
from jaxslam.particles.resampling import adaptive, effective_sample_size, get_resampler, resample, uniform_log_weights
from jaxslam.types import Gaussian, MapEstimate, NormalisedInnovation, Observations, ParticleDiagnostics, StepOutput, Truth


@dataclasses.dataclass(frozen=True)
class FastSLAMConfig:
    """Static choices of FastSLAM (hashable; changing them recompiles).

    motion, sensor: the models; num_landmarks: map capacity L per particle;
    dt: step [s]; num_particles: N; version: 1 (motion-model proposal) or 2
    (proposal and weights from the current observations);
    association: "known" (labels) or "ml" (per-particle maximum likelihood);
    resampler: scheme name (`jaxslam.particles.RESAMPLERS`); ess_threshold:
    resample when ESS < ess_threshold N; stop_gradient: stop-gradient
    resampling (Scibior and Wood 2021) for gradient-based tuning;
    new_landmark_gate: squared Mahalanobis distance that sets the
    new-landmark likelihood p0 (ML only); max_misses, min_seen: deletion of
    tentative landmarks (ML only; min_seen = 0 switches it off).
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    num_particles: int = 100
    version: int = 1
    association: str = "known"
    resampler: str = "systematic"
    ess_threshold: float = 0.75
    stop_gradient: bool = False
    new_landmark_gate: float = 25.0
    max_misses: int = 3
    min_seen: int = 3

    def __post_init__(self):
        for name in ("num_landmarks", "num_particles", "max_misses"):
            check_int(name, getattr(self, name))
        check_int("min_seen", self.min_seen, allow_zero=True)
        if self.version not in (1, 2):
            raise ValueError(f"version must be 1 or 2, got {self.version!r}")
        if self.association not in ("known", "ml"):
            raise ValueError(f"association must be 'known' or 'ml', got {self.association!r}")
        check_positive_number("dt", self.dt, "s")
        check_positive_number("new_landmark_gate", self.new_landmark_gate)
        adaptive(get_resampler(self.resampler), self.ess_threshold)  # raises on a bad scheme or threshold


class FastSLAMParams(NamedTuple):
    """Differentiable noise parameters: control_cov (m, m), meas_cov (2, 2)."""

    control_cov: jax.Array
    meas_cov: jax.Array


class Particles(NamedTuple):
    """Every leaf has a leading particle axis N.

    pose (N, D); pose_cov (N, D, D): covariance of a pose not yet sampled
    (version 2 between scans; always zero in version 1); means (N, L, 2) [m],
    covs (N, L, 2, 2), active (N, L) bool (inactive slots are zero);
    seen, missed (N, L) int32: sightings and misses of each landmark (misses
    are counted only while tentative-landmark deletion is on).
    """

    pose: jax.Array
    pose_cov: jax.Array
    means: jax.Array
    covs: jax.Array
    active: jax.Array
    seen: jax.Array
    missed: jax.Array


class FastSLAMState(NamedTuple):
    """particles; log_weights (N,) normalised (logsumexp = 0); map_index ()
    int32: the highest-weight particle; overflow () int32: observations
    dropped for lack of map capacity (per step, the most any particle dropped)."""

    particles: Particles
    log_weights: jax.Array
    map_index: jax.Array
    overflow: jax.Array


class FastSLAMOutput(NamedTuple):
    """Per-step summary.

    core: pose_mean (D,), pose_cov (D, D) the weighted particle estimate
    (heading averaged on the circle, its deviations wrapped), log_likelihood
    () = log sum_i W_i w_i, the particle estimate of log p(z_t | z_1:t-1),
    overflow () the most observations a particle dropped for lack of map
    capacity; innovation: the MAP particle's normalised innovation squared
    over its updates of existing landmarks (with the innovation covariances
    that weighted it) and 2 x their number; particles: the highest-weight
    particle (index into the state after resampling), the effective sample
    size of the updated weights and whether they were resampled.
    """

    core: StepOutput
    innovation: NormalisedInnovation
    particles: ParticleDiagnostics


class ParticleUpdate(NamedTuple):
    """What one particle did with one scan.

    target (K,) int32: landmark slot of each observation (L when none);
    is_update (K,), is_new (K,) bool: updated an existing landmark / created
    one; log_weight (): log of the incremental weight; nis (), nis_dof ():
    over the updates; dropped () int32: observations lost to capacity.
    """

    target: jax.Array
    is_update: jax.Array
    is_new: jax.Array
    log_weight: jax.Array
    nis: jax.Array
    nis_dof: jax.Array
    dropped: jax.Array


def make_params(control_cov: Float[ArrayLike, "m m"], meas_cov: Float[ArrayLike, "2 2"], config: FastSLAMConfig) -> FastSLAMParams:
    """Checked params: control_cov (m, m) positive semi-definite, meas_cov (2, 2) positive definite."""
    q, r = check_noise_covariances(control_cov, meas_cov, config.motion.control_dim)
    return FastSLAMParams(jnp.asarray(q), jnp.asarray(r))


def _associate(config: FastSLAMConfig, particle: Particles, pose, pose_cov, used, z, valid, label, r, log_p0):
    """Choose the landmark slot of one observation.

    Returns (target () int32, L when none; is_update, is_new, dropped () bool;
    the chosen landmark's innovation; log factor for an unexplained observation).
    """
    L = config.num_landmarks
    predict = functools.partial(innovation, config.sensor, pose, pose_cov, r=r, z=z)
    if config.association == "known":
        j = jnp.clip(label, 0, L - 1)
        fresh = valid & (label >= 0) & (label < L) & ~used[j]
        is_update = fresh & particle.active[j]
        is_new = fresh & ~particle.active[j]
        dropped = valid & (label >= L)
        chosen = predict(particle.means[j], particle.covs[j])
        unexplained = jnp.zeros((), r.dtype)
    else:
        every = jax.vmap(predict)(particle.means, particle.covs)
        score = jnp.where(particle.active & ~used, every.log_lik, -jnp.inf)
        j = jnp.argmax(score)
        is_update = valid & (score[j] >= log_p0)
        free = ~particle.active & ~used
        is_new = valid & ~is_update & jnp.any(free)
        dropped = valid & ~is_update & ~jnp.any(free)
        j = jnp.where(is_update, j, jnp.argmax(free))
        chosen = jax.tree.map(lambda leaf: leaf[j], every)
        unexplained = jnp.where(valid & ~is_update, log_p0, 0.0)
    target = jnp.where(is_update | is_new, j, L).astype(jnp.int32)
    return target, is_update, is_new, dropped, chosen, unexplained


def _scan_observations(config: FastSLAMConfig, particle: Particles, pose, pose_cov, obs: Observations, r, log_p0):
    """Associate the K observations in order (and refine the version-2 proposal).

    pose (D,) and pose_cov (D, D) (None in version 1) are the pose belief
    before the scan. Returns (proposal mean (D,), proposal cov (D, D) or None,
    ParticleUpdate, the chosen landmarks' innovations stacked over K).
    """
    L = config.num_landmarks

    def body(carry, slot):
        mu, sigma, used = carry
        z, valid, label = slot
        target, is_update, is_new, dropped, inn, unexplained = _associate(
            config, particle, mu, sigma, used, z, valid, label, r, log_p0
        )
        if sigma is not None:
            gain = sigma @ inn.hx.T @ inn.s_inv  # (D, 2)
            mu = jnp.where(is_update, mu + gain @ inn.nu, mu)
            sigma = jnp.where(is_update, joseph_update(sigma, gain, inn.hx, inn.meas_term), sigma)
        used = used.at[target].set(True, mode="drop")
        log_factor = jnp.where(is_update, inn.log_lik, 0.0) + unexplained
        nis = jnp.where(is_update, inn.nis, 0.0)
        return (mu, sigma, used), (target, is_update, is_new, dropped, log_factor, nis, inn)

    carry = (pose, pose_cov, jnp.zeros(L, bool))
    (mu, sigma, _), (target, is_update, is_new, dropped, log_factor, nis, inn) = jax.lax.scan(body, carry, tuple(obs))
    update = ParticleUpdate(
        target,
        is_update,
        is_new,
        jnp.sum(log_factor),
        jnp.sum(nis),
        2.0 * jnp.sum(is_update).astype(r.dtype),
        jnp.sum(dropped).astype(jnp.int32),
    )
    return mu, sigma, update, inn


def apply_update(
    config: FastSLAMConfig,
    particle: Particles,
    target: Int[Array, " K"],
    is_new: Bool[Array, " K"],
    obs: Observations,
    r: Float[Array, "2 2"],
    innovations: Innovation | None = None,
) -> Particles:
    """The map of one particle after one scan, at the particle's pose.

    target (K,) int32: landmark slot of each observation (L when none);
    is_new (K,) bool: the observation creates its landmark (else it updates
    it); r (2, 2): meas_cov; innovations: those of the K observations for
    their targets at this pose (stacked `Innovation`), None to compute them.
    Landmark EKF updates, new landmarks from the inverse sensor model,
    sightings and, with ML association and min_seen > 0, misses and deletion
    of tentative landmarks (see the module docstring).
    """
    sensor, L, pose = config.sensor, config.num_landmarks, particle.pose
    j = jnp.minimum(target, L - 1)
    m_old, p_old = particle.means[j], particle.covs[j]
    if innovations is None:
        innovations = jax.vmap(functools.partial(innovation, sensor, pose, None, r=r))(m_old, p_old, z=obs.z)
    m_upd, p_upd = jax.vmap(landmark_posterior, (0, 0, 0, None))(innovations, m_old, p_old, r)
    m_new, p_new = jax.vmap(functools.partial(landmark_init, sensor, pose, r))(obs.z)
    m_slot = jnp.where(is_new[:, None], m_new, m_upd)
    p_slot = jnp.where(is_new[:, None, None], p_new, p_upd)
    means = particle.means.at[target].set(m_slot, mode="drop")
    covs = particle.covs.at[target].set(p_slot, mode="drop")
    active = particle.active.at[target].set(True, mode="drop")

    hit = jnp.zeros(L, bool).at[target].set(True, mode="drop")
    created = hit & ~particle.active
    seen = jnp.where(created, 1, particle.seen + hit)
    missed = particle.missed
    if config.association == "ml" and config.min_seen > 0:
        in_view = jax.vmap(sensor.in_view, (None, 0))(pose, particle.means)
        missed = jnp.where(created, 0, missed + (jnp.any(obs.valid) & particle.active & in_view & ~hit))
        keep = ~(active & (missed >= config.max_misses) & (seen < config.min_seen))
        active, seen, missed = active & keep, seen * keep, missed * keep
        means = means * keep[:, None]
        covs = covs * keep[:, None, None]
    return particle._replace(means=means, covs=covs, active=active, seen=seen.astype(jnp.int32), missed=missed.astype(jnp.int32))


def particle_step(
    params: FastSLAMParams, particle: Particles, control: Float[Array, " m"], obs: Observations, key: PRNGKeyArray, config: FastSLAMConfig
) -> tuple[Particles, ParticleUpdate]:
    """One particle (leaves without the N axis) through one control and scan.

    Returns (particle, ParticleUpdate).
    """
    motion, r = config.motion, params.meas_cov
    log_p0 = new_landmark_log_likelihood(r, config.new_landmark_gate)
    if config.version == 1:
        pose = sample_motion(motion, particle.pose, control, params.control_cov, config.dt, key)
        _, _, update, inn = _scan_observations(config, particle, pose, None, obs, r, log_p0)
        pose_cov = particle.pose_cov
    else:
        f, g = motion.jacobians(particle.pose, control, config.dt)
        prior_cov = symmetrize(f @ particle.pose_cov @ f.T + g @ params.control_cov @ g.T)
        prior_mean = motion(particle.pose, control, config.dt)
        mu, sigma, update, _ = _scan_observations(config, particle, prior_mean, prior_cov, obs, r, log_p0)
        observed = jnp.any(update.is_update | update.is_new)
        sample = mu + sampling_factor(sigma) @ jax.random.normal(key, mu.shape, mu.dtype)
        pose = jnp.where(observed, sample, mu)
        pose_cov = jnp.where(observed, jnp.zeros_like(sigma), sigma)
        inn = None  # the landmark updates linearise at the sampled pose, not at the proposal
    particle = apply_update(config, particle._replace(pose=pose, pose_cov=pose_cov), update.target, update.is_new, obs, r, inn)
    return particle, update


def init(params: FastSLAMParams, prior: Gaussian, config: FastSLAMConfig, key: PRNGKeyArray) -> FastSLAMState:
    """N particles with empty maps and equal weights.

    Version 1 samples the N poses from the prior (mean (D,), cov (D, D)) with
    `key`; version 2 gives every particle the prior as its unsampled pose.
    """
    del params
    n, d, L = config.num_particles, config.motion.dim, config.num_landmarks
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    mean, cov = jnp.asarray(prior.mean, dtype), jnp.asarray(prior.cov, dtype)
    if config.version == 1:
        pose = sample_normal(key, mean, cov, n)
        pose_cov = jnp.zeros((n, d, d), dtype)
    else:
        pose = jnp.broadcast_to(mean, (n, d))
        pose_cov = jnp.broadcast_to(cov, (n, d, d))
    counts = jnp.zeros((n, L), jnp.int32)
    means, covs = jnp.zeros((n, L, 2), dtype), jnp.zeros((n, L, 2, 2), dtype)
    particles = Particles(pose, pose_cov, means, covs, jnp.zeros((n, L), bool), counts, counts)
    return FastSLAMState(particles, uniform_log_weights(n, dtype), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def step(
    params: FastSLAMParams, state: FastSLAMState, control: Float[Array, " m"], obs: Observations, key: PRNGKeyArray, *, config: FastSLAMConfig
) -> tuple[FastSLAMState, FastSLAMOutput]:
    """One control (m,) and one scan (z (K, 2), valid (K,), label (K,)).

    `key` is split into the particles' sampling keys (motion noise in version
    1, proposal in version 2) and the resampling key. Returns (state, FastSLAMOutput).
    """
    n = config.num_particles
    k_sample, k_resample = jax.random.split(key)
    per_particle = functools.partial(particle_step, config=config)
    particles, update = jax.vmap(per_particle, (None, 0, None, None, 0))(
        params, state.particles, control, obs, jax.random.split(k_sample, n)
    )
    est = weighted_estimate(state.log_weights + update.log_weight, particles.pose, particles.pose_cov)
    resampler = adaptive(get_resampler(config.resampler), config.ess_threshold, config.stop_gradient)
    ancestors, new_log_w, resampled = resampler(k_resample, est.log_weights, n)
    map_index = jnp.argmax(est.log_weights[ancestors]).astype(jnp.int32)
    state = FastSLAMState(resample(particles, ancestors), new_log_w, map_index, state.overflow + jnp.max(update.dropped))
    step_overflow = jnp.max(update.dropped)
    core = StepOutput(est.pose_mean, est.pose_cov, est.log_likelihood, step_overflow)
    diagnostics = ParticleDiagnostics(map_index, effective_sample_size(est.log_weights), resampled)
    return state, FastSLAMOutput(core, NormalisedInnovation(update.nis[est.best], update.nis_dof[est.best]), diagnostics)


def check_run_inputs(motion: MotionModel, controls: Float[ArrayLike, "T m"], observations: Observations) -> Float[Array, "T m"]:
    """controls as an array (T, m), or a ValueError naming the bad shape (observations.z must be (T, K, 2))."""
    controls = jnp.asarray(controls)
    if controls.ndim != 2 or controls.shape[1] != motion.control_dim:
        raise ValueError(f"controls must have shape (T, {motion.control_dim}), got {controls.shape}")
    z = observations.z
    if z.ndim != 3 or z.shape[0] != controls.shape[0] or z.shape[2] != 2:
        raise ValueError(f"observations.z must have shape ({controls.shape[0]}, K, 2), got {z.shape}")
    return controls


def final_map(state: FastSLAMState) -> MapEstimate:
    """The MAP particle's map: means (L, 2), covs (L, 2, 2), active (L,) (no joint covariance)."""
    p, i = state.particles, state.map_index
    return MapEstimate(p.means[i], p.covs[i], p.active[i])


def particle_maps(state: FastSLAMState) -> tuple[Float[Array, "N L 2"], Float[Array, "N L 2 2"], Bool[Array, "N L"], Float[Array, " N"]]:
    """(means (N, L, 2), covs (N, L, 2, 2), active (N, L), weights (N,)) of every particle."""
    p = state.particles
    return p.means, p.covs, p.active, jnp.exp(state.log_weights)


@dataclasses.dataclass(frozen=True)
class FastSLAM:
    """FastSLAM with its config bound: the `jaxslam.filters.base.Filter` of this module.

    `key` in init samples the version-1 poses; in step it is split into the
    particles' keys and the resampling key.
    """

    config: FastSLAMConfig
    name: str = "fastslam"
    uses_key: ClassVar[bool] = True
    needs_truth: ClassVar[bool] = False
    remat: ClassVar[bool] = False

    @property
    def labelled_map(self) -> bool:
        return self.config.association == "known"

    def check(self, params: FastSLAMParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        check_run_inputs(self.config.motion, controls, observations)

    def init(self, params: FastSLAMParams, prior: Gaussian, key: PRNGKeyArray) -> FastSLAMState:
        return init(params, prior, self.config, key)

    def step(
        self, params: FastSLAMParams, state: FastSLAMState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray, truth: Truth | None = None
    ) -> tuple[FastSLAMState, FastSLAMOutput]:
        return step(params, state, control, observations, key, config=self.config)

    def final_map(self, state: FastSLAMState) -> MapEstimate:
        return final_map(state)


def build(config: FastSLAMConfig, name: str | None = None) -> FastSLAM:
    """The filter object of `config` (registry name `name`, default "fastslam1" or "fastslam2" by version)."""
    return FastSLAM(config, name or f"fastslam{config.version}")


VERSIONS = {"fastslam1": 1, "fastslam2": 2}
VARIANTS = {
    "fastslam1": "FastSLAM 1.0, motion-model proposal (Montemerlo et al. 2002)",
    "fastslam2": "FastSLAM 2.0, proposal from the current observations (Montemerlo et al. 2003)",
}
DEFAULT_PARTICLES = 100


def make(
    name: str,
    motion: MotionModel,
    sensor: SensorModel,
    num_landmarks: int,
    dt: float,
    control_cov: Float[ArrayLike, "m m"],
    meas_cov: Float[ArrayLike, "2 2"],
    *,
    slots: int | None = None,
    particles: int = DEFAULT_PARTICLES,
    **options: Any,
) -> Built:
    """The filter "fastslam1" or "fastslam2" with N = `particles` and its params; `options` are
    the other `OPTIONS` (fields of `FastSLAMConfig`); `slots` is not needed."""
    del slots
    if name not in VERSIONS:
        raise ValueError(f"unknown FastSLAM variant {name!r}; known: {', '.join(VERSIONS)}")
    config = FastSLAMConfig(motion, sensor, num_landmarks, float(dt), num_particles=particles, version=VERSIONS[name], **options)
    return Built(build(config, name), make_params(control_cov, meas_cov, config))


OPTIONS = (
    particle_options.PARTICLES,
    Option("association", str, "known", "fastslam1/2: known (the labels) or ml (per-particle maximum likelihood)", choices=("known", "ml")),
    particle_options.RESAMPLER,
    particle_options.ESS_THRESHOLD,
    particle_options.STOP_GRADIENT,
    Option("new_landmark_gate", float, 25.0, "fastslam1/2 with ml: squared Mahalanobis distance that sets the new-landmark likelihood p0 (default 25)"),
    particle_options.MAX_MISSES,
    particle_options.MIN_SEEN,
)


def _numpy_reference(filt: FastSLAM, params: FastSLAMParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_fastslam` (known association) on the first `runs` runs of `data`, noise from NumPy with `seed`."""
    c = filt.config
    numpy_fastslam.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.label[:runs], data.initial_pose[:runs],
        initial_cov, np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64), version=c.version,
        num_particles=c.num_particles, motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt, seed=seed,
    )  # fmt: skip


FAMILY = Family(
    VARIANTS,
    make,
    OPTIONS,
    bench=BenchSetup(scenario=bench_scenario, options=lambda particles, landmarks: {"particles": particles}, reference=_numpy_reference, numpy_runs=2),
)
"""FastSLAM 1.0 and 2.0 as the registry, the command line and `bench` see them (bench: known association)."""
