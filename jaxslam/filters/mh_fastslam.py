"""Multiple-hypothesis FastSLAM (MH-FastSLAM): FastSLAM 1.0 whose particles branch over data associations.

The vector-based benchmark of the RFS-SLAM tutorial of Adams, Vo, Mahler and
Mullane (Section VIII-B): every particle is split, observation by
observation, into one child per possible association of that observation
(multiple hypothesis tracking inside the Rao-Blackwellised particle filter),
the children are weighted, and the set is resampled back to N particles, so
that a wrong association lives only as long as its weight does.
Shapes below: N particles, M = `max_hypotheses`, D vehicle state size, L
landmark capacity per particle, K observation slots.

One step:
1. Every particle samples its pose from the motion model, u + chol(Q) eps
   pushed through it (the FastSLAM 1.0 proposal).
2. Pairing table, per particle: for observation k and active landmark j the
   innovation nu = z_k - h(x, m_j) with S = Hm P_j Hm^T + R at the sampled
   pose; the pairing is gated when nu^T S^-1 nu < chi2_2^-1(gate_confidence)
   (99 % by default).
3. Hypotheses: the N particles with their log-weights, padded by M - N
   empty hypotheses of zero weight. The valid observations are taken in slot
   order, and every hypothesis is expanded into its children
   - pair with landmark j, for every gated j not yet paired in this
     hypothesis in this scan (mutual exclusion): factor P_D N(nu; 0, S);
   - NEW (a new landmark): factor `new_landmark_weight`, by default
     p0 = N(d; 0, R) at d^T R^-1 d = 25 (Bailey's new-landmark gate, the
     p0 rule of `jaxslam.filters.fastslam`; it follows R). Its ratio to
     kappa is the odds that an observation no landmark explains starts a
     landmark rather than being clutter;
   - CLUTTER (no landmark): factor kappa = `clutter_intensity(sensor,
     clutter_rate)`; without clutter (rate 0) the branch has zero weight;
   of the M (L + 2) candidates the M of highest weight are kept
   (`jax.lax.top_k`). A hypothesis weighs its parent's weight times its
   factors; missed detections contribute no factor.
4. The M hypothesis weights are normalised and N particles are drawn from
   them with the resampling scheme at every scan (the outputs' `resampled`
   is True at every step with an observation; a step whose slots are all
   empty only moves the particles, and its empty slots cost nothing unless
   the filter is vmapped, where both sides of a branch run). Only the drawn hypotheses are made into maps: a pairing
   is an EKF update of the landmark at the pose, the NEW observations of a
   hypothesis take the free slots of its parent's map in slot order (a NEW
   observation with no free slot is dropped and counted as overflow), and
   landmark management follows `jaxslam.filters.fastslam`: every landmark
   counts its sightings and its misses (in view at the pose in a scan with an
   observation, not paired), and one with `max_misses` misses and fewer than
   `min_seen` sightings is deleted (min_seen = 0 switches deletion off).

Per-step outputs (`FastSLAMOutput`) come from the weighted hypotheses before
resampling: pose mean (heading on the circle) and covariance; ess, the
effective sample size of the hypothesis weights, in [1, M]; nis and nis_dof
of the highest-weight hypothesis over its pairings (2 per pairing);
log_likelihood = log sum_h W_h w_h over the kept hypotheses (parents' weights
W, factors w), the estimate of log p(z_t | z_1:t-1). map_index is the drawn
particle of highest hypothesis weight; `final_map` returns its map. The state
is a `FastSLAMState` (poses without covariance) and the parameters are
`FastSLAMParams`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from jaxslam.association.gating import BAILEY_GATE_AUGMENT, NEW, chi2_gate
from jaxslam.filters import fastslam
from jaxslam.filters import particle_options
from jaxslam.baselines import numpy_mhfastslam
from jaxslam.filters.base import BenchSetup, Built, Family, Option
from jaxslam.filters.fastslam import FastSLAMOutput, FastSLAMParams, FastSLAMState, Particles, final_map, particle_maps
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel, clutter_intensity
from jaxslam.sim import cluttered_bench
from jaxslam.validation import check_int, is_number
from jaxslam.particles.estimate import weighted_estimate
from jaxslam.particles.gaussian import sample_motions
from jaxslam.particles.landmarks import innovation, new_landmark_log_likelihood
from jaxslam.particles.resampling import effective_sample_size, get_resampler, resample, uniform_log_weights
from jaxslam.types import Gaussian, NormalisedInnovation, MapEstimate, Observations, ParticleDiagnostics, StepOutput, Truth

__all__ = [
    "CLUTTER",
    "EMPTY",
    "NEW",
    "Hypotheses",
    "MHFastSLAMConfig",
    "final_map",
    "hypotheses",
    "init",
    "make_params",
    "build",
    "make",
    "particle_maps",
    "step",
]

CLUTTER = -2  # the observation is declared clutter (no landmark)
EMPTY = -3  # an invalid observation slot


@dataclasses.dataclass(frozen=True)
class MHFastSLAMConfig:
    """Static choices of MH-FastSLAM (hashable; changing them recompiles).

    motion, sensor: the models; num_landmarks: map capacity L per particle;
    dt: step [s]; num_particles: N; max_hypotheses: M >= N, hypotheses kept
    per scan before resampling; gate_confidence: chi-square confidence of
    the pairing gate (2 dof); detection_prob: P_D in (0, 1]; clutter_rate:
    mean clutter points per scan (> 0 needs a sensor with a bounded field of
    view, see `clutter_intensity`); new_landmark_weight: factor of a
    new-landmark hypothesis [1 / measurement units], None for fastslam's p0
    at squared Mahalanobis distance 25 (`BAILEY_GATE_AUGMENT`);
    resampler: scheme name (`jaxslam.particles.RESAMPLERS`); max_misses,
    min_seen: deletion of tentative landmarks (min_seen = 0 switches it off).
    """

    motion: MotionModel
    sensor: SensorModel
    num_landmarks: int
    dt: float
    num_particles: int = 100
    max_hypotheses: int = 2000
    gate_confidence: float = 0.99
    detection_prob: float = 1.0
    clutter_rate: float = 0.0
    new_landmark_weight: float | None = None
    resampler: str = "systematic"
    max_misses: int = 3
    min_seen: int = 3

    def __post_init__(self):
        _fastslam_config(self)  # raises on the sizes, dt, landmark management and resampler shared with FastSLAM
        check_int("max_hypotheses", self.max_hypotheses)
        if self.max_hypotheses < self.num_particles:
            raise ValueError(f"max_hypotheses ({self.max_hypotheses}) must be at least num_particles ({self.num_particles})")
        if not (is_number(self.gate_confidence) and 0.0 < self.gate_confidence < 1.0):
            raise ValueError(f"gate_confidence must lie in (0, 1), got {self.gate_confidence!r}")
        if not (is_number(self.detection_prob) and 0.0 < self.detection_prob <= 1.0):
            raise ValueError(f"detection_prob must lie in (0, 1], got {self.detection_prob!r}")
        if not (is_number(self.clutter_rate) and self.clutter_rate >= 0.0):
            raise ValueError(f"clutter_rate must be a non-negative number (points per scan), got {self.clutter_rate!r}")
        if self.clutter_rate > 0.0:
            if not hasattr(self.sensor, "measurement_space_volume"):
                raise ValueError(f"clutter_rate > 0 needs a sensor with a measurement space volume; {type(self.sensor).__name__} has none")
            clutter_intensity(self.sensor, self.clutter_rate)  # raises on an unbounded field of view
        if self.new_landmark_weight is not None and not (is_number(self.new_landmark_weight) and self.new_landmark_weight > 0):
            raise ValueError(f"new_landmark_weight must be None or a positive number, got {self.new_landmark_weight!r}")

    @property
    def gate(self) -> float:
        """Squared Mahalanobis distance below which a pairing is gated."""
        return chi2_gate(self.gate_confidence)

    @property
    def log_clutter_intensity(self) -> float:
        """log kappa [log 1 / measurement units]; -inf without clutter."""
        if self.clutter_rate == 0.0:
            return -math.inf
        return math.log(clutter_intensity(self.sensor, self.clutter_rate))


def _fastslam_config(config: MHFastSLAMConfig) -> fastslam.FastSLAMConfig:
    """The FastSLAM 1.0 configuration with the same models, sizes and landmark management."""
    return fastslam.FastSLAMConfig(
        config.motion,
        config.sensor,
        config.num_landmarks,
        config.dt,
        num_particles=config.num_particles,
        version=1,
        association="ml",
        resampler=config.resampler,
        max_misses=config.max_misses,
        min_seen=config.min_seen,
    )


def make_params(control_cov: Float[ArrayLike, "m m"], meas_cov: Float[ArrayLike, "2 2"], config: MHFastSLAMConfig) -> FastSLAMParams:
    """Checked params: control_cov (m, m) positive semi-definite, meas_cov (2, 2) positive definite."""
    return fastslam.make_params(control_cov, meas_cov, _fastslam_config(config))


class Hypotheses(NamedTuple):
    """The association hypotheses of one scan (M of them).

    parent (M,) int32: the particle a hypothesis extends; assignment (M, K)
    int32: per observation slot a landmark slot in [0, L), NEW, CLUTTER, or
    EMPTY for an invalid slot; log_weight (M,): the parent's log-weight plus
    the log factors (-inf: no hypothesis); nis (M,): sum of nu^T S^-1 nu
    over the pairings.
    """

    parent: jax.Array
    assignment: jax.Array
    log_weight: jax.Array
    nis: jax.Array


def _clean(obs: Observations):
    """Measurements (K, 2) with invalid slots set to zero (padding never reaches the arithmetic)."""
    return jnp.where(obs.valid[:, None], obs.z, 0.0)


def _pairing_table(params: FastSLAMParams, particles: Particles, obs: Observations, config: MHFastSLAMConfig):
    """Log factors (N, K, L + 2) of every child (pairings, NEW, CLUTTER) and NIS (N, K, L) of the pairings."""
    r = params.meas_cov
    z = _clean(obs)
    k = z.shape[0]
    log_new = (
        new_landmark_log_likelihood(r, BAILEY_GATE_AUGMENT)
        if config.new_landmark_weight is None
        else jnp.asarray(math.log(config.new_landmark_weight), r.dtype)
    )
    unexplained = jnp.stack([jnp.full((k,), log_new, r.dtype), jnp.full((k,), config.log_clutter_intensity, r.dtype)], axis=1)

    def one(pose, means, covs, active):
        per_landmark = jax.vmap(functools.partial(innovation, config.sensor, pose, None), (0, 0, None, None))
        inn = jax.vmap(per_landmark, (None, None, None, 0))(means, covs, r, z)  # leaves (K, L, ...)
        gated = active[None, :] & (inn.nis < config.gate)
        pair = jnp.where(gated, math.log(config.detection_prob) + inn.log_lik, -jnp.inf)
        return jnp.concatenate([pair, unexplained], axis=1), jnp.where(gated, inn.nis, 0.0)

    return jax.vmap(one)(particles.pose, particles.means, particles.covs, particles.active)


def hypotheses(params: FastSLAMParams, particles: Particles, log_weights: Float[ArrayLike, " N"], obs: Observations, *, config: MHFastSLAMConfig) -> Hypotheses:
    """The M kept hypotheses of one scan (z (K, 2), valid (K,)) for particles at their sampled poses.

    log_weights (N,): the particles' log-weights. Observations are expanded
    one at a time in slot order, keeping the M children of highest weight
    (sorted by decreasing weight when the scan holds an observation).
    """
    n, m, num_landmarks = config.num_particles, config.max_hypotheses, config.num_landmarks
    if jnp.shape(log_weights) != (n,) or jnp.shape(particles.pose)[0] != n:
        raise ValueError(f"need {n} particles and log_weights of shape ({n},), got poses {jnp.shape(particles.pose)} and {jnp.shape(log_weights)}")
    log_factor, pair_nis = _pairing_table(params, particles, obs, config)
    children = num_landmarks + 2
    codes = jnp.concatenate([jnp.arange(num_landmarks), jnp.array([NEW, CLUTTER])]).astype(jnp.int32)
    dtype = log_factor.dtype
    start = Hypotheses(
        jnp.minimum(jnp.arange(m), n - 1).astype(jnp.int32),
        jnp.full((m, obs.z.shape[0]), EMPTY, jnp.int32),
        jnp.full((m,), -jnp.inf, dtype).at[:n].set(jnp.asarray(log_weights, dtype)),
        jnp.zeros((m,), dtype),
    )

    def expand(carry, factor, nis, k):
        hyp, used = carry
        blocked = jnp.concatenate([used, jnp.zeros((m, 2), bool)], axis=1)
        candidates = jnp.where(blocked, -jnp.inf, hyp.log_weight[:, None] + factor[hyp.parent])
        log_w, flat = jax.lax.top_k(candidates.reshape(-1), m)
        h, c = flat // children, flat % children
        parent = hyp.parent[h]
        pairing = c < num_landmarks
        child_nis = hyp.nis[h] + jnp.where(pairing, nis[parent, jnp.minimum(c, num_landmarks - 1)], 0.0)
        return Hypotheses(parent, hyp.assignment[h].at[:, k].set(codes[c]), log_w, child_nis), used[h] | (jnp.arange(num_landmarks) == c[:, None])

    def body(carry, inputs):
        factor, nis, valid, k = inputs  # factor (N, L + 2), nis (N, L)
        # an empty slot is skipped (a real branch unless the filter is vmapped, where both sides run)
        return jax.lax.cond(valid, expand, lambda carry, *_: carry, carry, factor, nis, k), None

    inputs = (jnp.swapaxes(log_factor, 0, 1), jnp.swapaxes(pair_nis, 0, 1), obs.valid, jnp.arange(obs.z.shape[0]))
    (hyp, _), _ = jax.lax.scan(body, (start, jnp.zeros((m, num_landmarks), bool)), inputs)
    return hyp


def _apply_assignment(params: FastSLAMParams, particle: Particles, assignment, obs: Observations, config: MHFastSLAMConfig):
    """One particle's map after one hypothesis (assignment (K,)) at its pose; returns (particle, dropped () int32)."""
    num_landmarks = config.num_landmarks
    is_update = assignment >= 0
    wants_new = assignment == NEW
    free_slots = jnp.nonzero(~particle.active, size=num_landmarks, fill_value=num_landmarks)[0]
    rank = jnp.clip(jnp.cumsum(wants_new) - 1, 0, num_landmarks - 1)
    new_slot = jnp.where(wants_new, free_slots[rank], num_landmarks)
    is_new = wants_new & (new_slot < num_landmarks)
    target = jnp.where(is_update, assignment, new_slot).astype(jnp.int32)  # L: no landmark
    dropped = jnp.sum(wants_new & ~is_new).astype(jnp.int32)
    cleaned = obs._replace(z=_clean(obs))
    return fastslam.apply_update(_fastslam_config(config), particle, target, is_new, cleaned, params.meas_cov), dropped


def init(params: FastSLAMParams, prior: Gaussian, config: MHFastSLAMConfig, key: PRNGKeyArray) -> FastSLAMState:
    """N particles with poses sampled from the prior (mean (D,), cov (D, D)), empty maps, equal weights."""
    return fastslam.init(params, prior, _fastslam_config(config), key)


def step(
    params: FastSLAMParams, state: FastSLAMState, control: Float[Array, " m"], obs: Observations, key: PRNGKeyArray, *, config: MHFastSLAMConfig
) -> tuple[FastSLAMState, FastSLAMOutput]:
    """One control (m,) and one scan (z (K, 2), valid (K,); labels are ignored).

    `key` is split into the particles' motion-noise keys and the resampling
    key. Returns (state, FastSLAMOutput).
    """
    n = config.num_particles
    k_motion, k_resample = jax.random.split(key)
    poses = sample_motions(config.motion, state.particles.pose, control, params.control_cov, config.dt, k_motion)
    particles = state.particles._replace(pose=poses)

    zero = jnp.zeros((), state.log_weights.dtype)

    def observe(_):
        hyp = hypotheses(params, particles, state.log_weights, obs, config=config)
        est = weighted_estimate(hyp.log_weight, poses[hyp.parent], particles.pose_cov[hyp.parent])
        log_w, best = est.log_weights, est.best
        ancestors = get_resampler(config.resampler)(k_resample, log_w, n)
        apply = functools.partial(_apply_assignment, params, config=config)
        drawn, dropped = jax.vmap(apply, (0, 0, None))(resample(particles, hyp.parent[ancestors]), hyp.assignment[ancestors], obs)
        map_index = jnp.argmax(log_w[ancestors]).astype(jnp.int32)
        new_state = FastSLAMState(drawn, uniform_log_weights(n, log_w.dtype), map_index, state.overflow + jnp.max(dropped))
        nis_dof = 2.0 * jnp.sum(hyp.assignment[best] >= 0).astype(log_w.dtype)
        core = StepOutput(est.pose_mean, est.pose_cov, est.log_likelihood, jnp.max(dropped))
        diagnostics = ParticleDiagnostics(map_index, effective_sample_size(log_w), jnp.ones((), bool))
        return new_state, FastSLAMOutput(core, NormalisedInnovation(hyp.nis[best], nis_dof), diagnostics)

    def skip(_):
        est = weighted_estimate(state.log_weights, poses, particles.pose_cov)
        map_index = jnp.argmax(est.log_weights).astype(jnp.int32)
        core = StepOutput(est.pose_mean, est.pose_cov, est.log_likelihood, jnp.zeros((), jnp.int32))
        diagnostics = ParticleDiagnostics(map_index, effective_sample_size(est.log_weights), jnp.zeros((), bool))
        return FastSLAMState(particles, est.log_weights, map_index, state.overflow), FastSLAMOutput(core, NormalisedInnovation(zero, zero), diagnostics)

    # a step without a scan only moves the particles (a real branch unless the filter is vmapped)
    return jax.lax.cond(jnp.any(obs.valid), observe, skip, None)


@dataclasses.dataclass(frozen=True)
class MHFastSLAM:
    """MH-FastSLAM with its config bound: the `jaxslam.filters.base.Filter` of this module."""

    config: MHFastSLAMConfig
    name: str = "mhfastslam"
    uses_key: ClassVar[bool] = True
    needs_truth: ClassVar[bool] = False
    labelled_map: ClassVar[bool] = False
    remat: ClassVar[bool] = False

    def check(self, params: FastSLAMParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        fastslam.check_run_inputs(self.config.motion, controls, observations)

    def init(self, params: FastSLAMParams, prior: Gaussian, key: PRNGKeyArray) -> FastSLAMState:
        return init(params, prior, self.config, key)

    def step(
        self, params: FastSLAMParams, state: FastSLAMState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray, truth: Truth | None = None
    ) -> tuple[FastSLAMState, FastSLAMOutput]:
        return step(params, state, control, observations, key, config=self.config)

    def final_map(self, state: FastSLAMState) -> MapEstimate:
        return final_map(state)


def build(config: MHFastSLAMConfig, name: str = "mhfastslam") -> MHFastSLAM:
    """The filter object of `config`."""
    return MHFastSLAM(config, name)


VARIANTS = {"mhfastslam": "multiple-hypothesis FastSLAM, branching over the associations of every observation (Adams et al. 2014)"}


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
    particles: int = fastslam.DEFAULT_PARTICLES,
    **options: Any,
) -> Built:
    """The filter "mhfastslam" with N = `particles` and its params; `options` are the other
    `OPTIONS` (fields of `MHFastSLAMConfig`); `slots` is not needed."""
    del slots
    if name not in VARIANTS:
        raise ValueError(f"unknown MH-FastSLAM variant {name!r}; known: {', '.join(VARIANTS)}")
    config = MHFastSLAMConfig(motion, sensor, num_landmarks, float(dt), num_particles=particles, **options)
    return Built(build(config, name), make_params(control_cov, meas_cov, config))


OPTIONS = (
    particle_options.PARTICLES,
    Option("max_hypotheses", int, None, "mhfastslam: hypotheses M >= N kept per scan before resampling (default 2000)"),
    Option("gate_confidence", float, 0.99, "mhfastslam: chi-square confidence of the pairing gate (2 dof; default 0.99)"),
    particle_options.DETECTION_PROB,
    Option("clutter_rate", float, None, "mhfastslam: the filter's clutter rate [points per scan] (default: the scenario's, else 0)", from_scenario=lambda sensing: sensing.get("clutter_rate")),
    Option("new_landmark_weight", float, None, "mhfastslam: factor of a new-landmark hypothesis [1 / measurement units] (default: p0 at squared Mahalanobis distance 25)"),
    particle_options.RESAMPLER,
    particle_options.MAX_MISSES,
    particle_options.MIN_SEEN,
)


HYPOTHESES_PER_PARTICLE = 10
"""`bench` keeps M = 10 N hypotheses per scan."""


def _numpy_reference(filt: MHFastSLAM, params: FastSLAMParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_mhfastslam` on the first `runs` runs of `data`, noise from NumPy with `seed`."""
    c = filt.config
    numpy_mhfastslam.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.initial_pose[:runs],
        initial_cov, np.asarray(params.control_cov, np.float64), np.asarray(params.meas_cov, np.float64), num_particles=c.num_particles, seed=seed,
        motion=c.motion, sensor=c.sensor, num_landmarks=c.num_landmarks, dt=c.dt, max_hypotheses=c.max_hypotheses,
        gate_confidence=c.gate_confidence, detection_prob=c.detection_prob, clutter_rate=c.clutter_rate,
        max_misses=c.max_misses, min_seen=c.min_seen,
    )  # fmt: skip


FAMILY = Family(
    VARIANTS,
    make,
    OPTIONS,
    bench=BenchSetup(
        scenario=cluttered_bench,
        options=lambda particles, landmarks: {"particles": particles, "max_hypotheses": HYPOTHESES_PER_PARTICLE * particles},
        reference=_numpy_reference,
        numpy_runs=2,
        capacity=lambda landmarks: 2 * landmarks,
    ),
)
"""MH-FastSLAM as the registry, the command line and `bench` see it (bench: the cluttered `bench`, map capacity 2 L)."""
