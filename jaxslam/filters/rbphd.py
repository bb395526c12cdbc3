"""RB-PHD-SLAM: Rao-Blackwellised PHD SLAM (Mullane, Vo, Adams and Vo 2011,
as presented in Adams, Vo, Mahler and Mullane, "SLAM gets a PHD", Sec. VII).

The SLAM posterior factorises into a trajectory posterior and a map
conditioned on the trajectory (Eq. 18): N trajectory particles, each a pose
and a Gaussian-mixture PHD of the map (`jaxslam.filters.gmphd`, capacity C
components). No data association and no map management: measurements are a
random finite set with detection probability P_D and Poisson clutter.
Shapes: N particles, D vehicle state size, m control size, C mixture
capacity, K observation slots.

One step (a control and a scan), for every particle (one code path,
`jax.vmap` over particles):
1. Pose prediction, by the `proposal`:
   - "motion" (default): the control perturbed by N(0, Q) is pushed through
     the motion model (the trajectory is sampled, as in FastSLAM 1.0);
   - "measurement": the measurement-driven importance density of PHD-SLAM
     2.0 / 3.0 (`jaxslam.filters.rbphd_proposal`): the predicted pose
     N(m-, P-), P- = F Q_n F^T + G Q G^T with the small pose noise Q_n
     (`pose_noise`, PHD-SLAM 3.0's diag(1e-9 m^2, 1e-9 m^2, 1e-18 rad^2),
     `simulation_setup.m` line 217, which makes P- positive definite when
     Q is singular in the pose: a sampled pose has no covariance of its
     own, `predict.m` lines 68-78), the predicted map of step 2a, the J
     best assignments of its M heaviest in-view components to the scan
     (Murty, stopped at hypotheses 1e3 times less likely than the best:
     `kBest2DAssign.m`), their iterated posterior linearisations (at most
     L passes), and the pose drawn from their mixture with the prior; the
     particle's weight gains log N(x; m-, P-) - log q(x). A step without a
     scan draws the pose from N(m-, P-) with no correction (`rbpf_phd.m`,
     lines 46-51). With
   `initial_scan` the first step is the scan at t = 0: its control is not
   applied and its scan is taken at the prior's poses (PHD-SLAM 3.0 does
   this: its `main.m`, lines 60-71, filters the scan of k = 1 with a single
   time stamp, for which `predict.m`, lines 170-179, moves nothing, from the
   exact initial pose of `initialize.m`).
2. At a scan, i.e. a step with at least one valid slot (a step whose slots
   are all empty is no scan: maps and weights stay as they are):
   a. map prediction (Eq. 20): the map is static, so v_k|k-1 = v_k-1 + b_k
      with b_k the birth GM of the previous scan's measurements Z_k-1 at the
      pose where this particle took them, weight `birth_weight` each. With
      births="unassociated" (default) only the measurements of Z_k-1 that
      no in-view component of this particle's predicted map gated at the
      previous scan give a birth; births="all" gives every measurement one.
      The previous scan, not this one, as in PHD-SLAM 3.0: `update.m`, lines
      273 and 313-315, keeps the measurements with no gated pair (DA == 0)
      and `predict.m`, lines 135-167, gives them birth components of weight
      P_B (1e-6 in `simulation_setup.m`, line 195) at the next step, from
      the pose where they were taken (before the pose is moved);
   b. GM-PHD correction at the sampled pose (Eq. 21), P_D at each component
      mean from the field of view and range, clutter intensity
      c(z) = clutter_rate / |FoV| uniform over the field of view in
      measurement space (Eq. 22), the measurement-component pairs gated at
      squared Mahalanobis distance `gate` (q_j(z) = 0 outside; PHD-SLAM 3.0's
      `update.m`, lines 255-259, with chi2inv(1 - 1e-9, 2) = 41.4 from
      `simulation_setup.m`, lines 196-197; the same gate decides which
      measurements are associated, step a). For a range-bearing sensor
      |FoV| = max_range x field-of-view angle [m rad]; PHD-SLAM 3.0 divides
      its 5 clutter points by the field of view's area, pi 150^2 / 2 [m^2]
      (`simulation_setup.m`, lines 192-193), and uses that against densities
      in (range, bearing): 75 times lower than the uniform density in
      measurement space it simulates (lines 147-151);
   c. particle weight, the likelihood g(Z_k | Z^k-1, X^k) of Eq. 23 for a
      chosen map M_k (any choice is exact for the exact posterior):
      - weighting="empty_map" (M_k = {}, Eqs. 24-28):
            g = prod_z c(z) exp(m_k|k - m_k|k-1 - lambda),
        lambda = clutter_rate = int c(z) dz, m_k|k-1 and m_k|k the predicted
        and updated PHD masses (Eq. 29: the relative weight is
        exp(m_k|k - m_k|k-1), the clutter factor is common to all particles);
      - weighting="single_feature" (M_k = {m_1}, m_1 the mean of the heaviest
        updated component):
            g = g(Z | {m_1}) v_k|k-1(m_1) / v_k|k(m_1) exp(m_k|k - m_k|k-1),
            g(Z | {m}) = exp(-lambda) prod_z c(z) [1 - P_D(m) + P_D(m) sum_z g(z | m) / c(z)],
        with v the PHD densities before reduction; a particle whose PHD is
        empty uses the empty map;
      - weighting="cluster" (the single-cluster PHD weight of Lee, Clark and
        Salvi, the tutorial's ref. [13]): the scan's likelihood when the
        predicted map alone is taken as Poisson (no approximation of the
        updated map),
            g = exp(-lambda - sum_j P_D,j w_j) prod_z [c(z) + sum_j P_D,j w_j q_j(z)],
        every measurement's likelihood under every predicted component;
   d. reduction of the updated PHD (`gmphd.reduce`): prune weights <=
      `prune_threshold`, greedy merge within squared distance
      `merge_threshold` in the metric `merge_metric`, cap at C. PHD-SLAM
      3.0's `hypothesisReductionAlgorithm.m` prunes below 1e-6 (line 57,
      `simulation_setup.m` line 198), merges within 50 measured with the
      cluster head's covariance (lines 82-88, `simulation_setup.m` line 199)
      and has no cap; it also gives a merged component whose covariance
      trace exceeds 50 m^2 the weight 1e-18 (lines 136-138) and reduces only
      the components near the field of view, neither of which is done here.
3. Normalise the weights; resample (`jaxslam.particles.adaptive`) when the
   effective sample size falls below `ess_threshold` N. PHD-SLAM 3.0
   resamples when ESS <= 0.2 N (`shared m files/resample.m`, line 428,
   `main.m` line 46, `simulation_setup.m` line 205; ESS < 0.2 N here, the
   same but at equality) by Kitagawa's stratified scheme (one uniform per
   stratum, u_k = (k + U_k) / N: `resampler="stratified"`; `resample.m`,
   lines 432-449, draws the same ancestors from the same uniforms).

Estimates (`map_estimate`, `eap_estimate`): the MAP map is the PHD of the
highest-weight particle; the EAP map is the particle-weighted average PHD
sum_i W_i v_i, reduced like a particle's map. Either gives round(mass)
landmarks at the means of its heaviest components (tutorial Sec. VII-F).
Per-step outputs use the weighted particles before resampling.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.special import logsumexp
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

from jaxslam.association.ranked import murty
from jaxslam.filters import gmphd, rbphd_proposal
from jaxslam.baselines import numpy_rbphd
from jaxslam.filters.base import BenchSetup, Built, Family, Option
from jaxslam.filters import particle_options
from jaxslam.filters.gmphd import GaussianMixture
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel, clutter_intensity, detection_probability
from jaxslam.sim import cluttered_bench
from jaxslam.particles.estimate import weighted_estimate
from jaxslam.particles.gaussian import sample_motions, sample_normal
from jaxslam.particles.resampling import adaptive, effective_sample_size, get_resampler, resample, uniform_log_weights
from jaxslam.types import Gaussian, LandmarkCount, MapEstimate, MixtureUse, Observations, ParticleDiagnostics, StepOutput, Truth
from jaxslam.validation import check_filter_inputs, check_int, check_noise_covariances, check_positive_number, is_concrete

WEIGHTINGS = ("empty_map", "single_feature", "cluster")
BIRTHS = ("unassociated", "all")
"""Which measurements of the previous scan give a birth component: those no in-view component gated, or every one."""
GATE = -2.0 * math.log(1e-9)
"""41.4, the chi-square quantile 1 - 1e-9 of 2 degrees of freedom (PHD-SLAM 3.0's gate, `simulation_setup.m`, lines 196-197)."""
PROPOSALS = ("motion", "measurement")
"""How a particle's pose is drawn: from the motion model, or from the measurement-driven importance density."""
POSE_NOISE = (1e-9, 1e-9, 1e-18)
"""Q_n, the diagonal [m^2, m^2, rad^2] of PHD-SLAM 3.0's pose noise (`simulation_setup.m`, line 217)."""
HYPOTHESIS_RATIO = 1e3
"""The ranked assignment stops at hypotheses this many times less likely than the best (`simulation_setup.m`, line 208: DA_threshold = log 1e-3)."""


@dataclasses.dataclass(frozen=True)
class RBPHDConfig:
    """Static choices of RB-PHD-SLAM (hashable; changing them recompiles).

    motion, sensor: the models (the sensor needs a bounded field of view for
    the clutter intensity); dt: step [s]; num_particles: N; capacity: C
    mixture components per particle; weighting: "cluster" (default),
    "empty_map" or "single_feature", the particle weight (module docstring;
    the cluster weight has every measurement's likelihood in it, the
    empty-map weight only a gate-like term per measurement: on
    `clutter_carpark`, 3 runs of the whole loop, position RMSE 0.51 m
    against 3.62 m empty map, 4.33 m single feature and 3.05 m for odometry
    alone); births: "unassociated" (default) or "all", which measurements
    of the previous scan give a birth; gate: squared Mahalanobis distance of
    the gate of the update's measurement-component pairs and of the birth
    decision (default `GATE`, the chi-square 1 - 1e-9 quantile of 2 degrees
    of freedom, 41.4, PHD-SLAM 3.0's; inf: no gating);
    prune_threshold: components of weight <= it are dropped; merge_threshold:
    squared Mahalanobis distance of the greedy merge; merge_metric:
    "candidate" (Vo and Ma) or "head" (PHD-SLAM 3.0), whose covariance
    measures it (`gmphd.MERGE_METRICS`); resampler: scheme name
    (`jaxslam.particles.RESAMPLERS`); ess_threshold: resample when ESS <
    ess_threshold N; stop_gradient: stop-gradient resampling (Scibior and
    Wood 2021); initial_scan: the first step is the scan at t = 0, taken at
    the prior's poses without applying its control; slots: K, the
    observation slots of the scans to come (the state keeps the last scan
    for the next birth; required); proposal: "motion" (default) or
    "measurement" (module docstring); with "measurement": hypotheses J, the
    ranked assignments per particle and scan (50, PHD-SLAM 3.0's,
    `simulation_setup.m` line 207), proposal_components M, the heaviest in-view
    components they assign (10; PHD-SLAM 3.0's `cost_matrix.m` takes every
    in-view component, a fixed M keeps the shapes fixed), linearisation_passes L, the most
    linearisation passes per hypothesis (5, line 209), and pose_noise, the diagonal of
    Q_n (`POSE_NOISE`, one entry per state component; it must be positive:
    it makes P- positive definite).
    """

    motion: MotionModel
    sensor: SensorModel
    dt: float
    num_particles: int = 50
    capacity: int = 40
    weighting: str = "cluster"
    births: str = "unassociated"
    gate: float = GATE
    prune_threshold: float = 1e-5
    merge_threshold: float = 4.0
    merge_metric: str = "candidate"
    resampler: str = "systematic"
    ess_threshold: float = 0.75
    stop_gradient: bool = False
    initial_scan: bool = False
    slots: int | None = None
    proposal: str = "motion"
    hypotheses: int = 50
    proposal_components: int = 10
    linearisation_passes: int = 5
    pose_noise: tuple[float, ...] = POSE_NOISE

    def __post_init__(self):
        if self.slots is None:
            raise ValueError("RB-PHD-SLAM keeps the last scan for the next birth: give slots, the observation slots K of the scans")
        for name in ("num_particles", "capacity", "slots"):
            check_int(name, getattr(self, name))
        for name, legal in (("weighting", WEIGHTINGS), ("births", BIRTHS), ("merge_metric", gmphd.MERGE_METRICS)):
            if getattr(self, name) not in legal:
                raise ValueError(f"{name} must be one of {legal}, got {getattr(self, name)!r}")
        if isinstance(self.gate, bool) or not isinstance(self.gate, (int, float)) or not self.gate > 0:
            raise ValueError(f"gate must be a number > 0 (a squared Mahalanobis distance; inf: no gating), got {self.gate!r}")
        check_positive_number("dt", self.dt, "s")
        for name in ("prune_threshold", "merge_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not hasattr(self.sensor, "measurement_space_volume"):
            raise ValueError(f"RB-PHD-SLAM needs a sensor with a clutter model (a measurement-space field of view), got {type(self.sensor).__name__}")
        self.sensor.measurement_space_volume()  # raises for an unbounded range
        adaptive(get_resampler(self.resampler), self.ess_threshold)  # raises on a bad scheme or threshold
        if self.proposal not in PROPOSALS:
            raise ValueError(f"proposal must be one of {PROPOSALS}, got {self.proposal!r}")
        if self.proposal == "measurement":
            self._check_measurement_proposal()

    def _check_measurement_proposal(self):
        """The settings of proposal="measurement" (ValueError where it cannot apply)."""
        for name in ("hypotheses", "proposal_components"):
            check_int(name, getattr(self, name))
        check_int("linearisation_passes", self.linearisation_passes, allow_zero=True)
        if not math.isfinite(self.gate):
            raise ValueError("proposal='measurement' needs a finite gate (its hypotheses pair only gated measurements), got gate=inf")
        if self.proposal_components > self.capacity + self.slots:
            raise ValueError(f"proposal_components M = {self.proposal_components} exceed the predicted map's components, capacity + slots = {self.capacity + self.slots}")
        noise = self.pose_noise
        if not isinstance(noise, tuple) or len(noise) != self.motion.dim or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in noise):
            raise ValueError(f"pose_noise must be a tuple of {self.motion.dim} finite numbers > 0 (the diagonal of Q_n for {type(self.motion).__name__}), got {noise!r}")

    @property
    def proposal_config(self) -> rbphd_proposal.ProposalConfig:
        """The settings of the measurement-driven proposal: M candidates, the update's gate, L passes, the 1e3 ratio."""
        return rbphd_proposal.ProposalConfig(components=self.proposal_components, gate=self.gate, passes=self.linearisation_passes, hypothesis_ratio=HYPOTHESIS_RATIO)


class RBPHDParams(NamedTuple):
    """Differentiable parameters: control_cov (m, m), meas_cov (2, 2),
    detection_prob () in (0, 1] inside the field of view, clutter_rate () > 0
    mean clutter points per scan, birth_weight () > 0 PHD weight of each
    birth component."""

    control_cov: jax.Array
    meas_cov: jax.Array
    detection_prob: jax.Array
    clutter_rate: jax.Array
    birth_weight: jax.Array


class PHDParticles(NamedTuple):
    """Every leaf has a leading particle axis N.

    pose (N, D); scan_pose (N, D): the pose at the last scan, where the next
    birth comes from; phd: GaussianMixture with weights (N, C), means
    (N, C, 2) [m], covs (N, C, 2, 2); birth (N, K) bool: the slots of the
    last scan that give this particle a birth at the next scan.
    """

    pose: jax.Array
    scan_pose: jax.Array
    phd: GaussianMixture
    birth: jax.Array


class RBPHDState(NamedTuple):
    """particles; log_weights (N,) normalised; map_index () int32: the
    highest-weight particle; last_z (K, 2): the last scan (the next birth,
    with each particle's `birth` slots); overflow () int32: merged
    components of weight >= 0.5 (`gmphd.LANDMARK_WEIGHT`) dropped by the
    capacity cap (per step, the most any particle dropped). Lighter
    components dropped by the cap are part of the GM-PHD reduction and not
    counted. started () bool: a step has been taken (with `initial_scan`,
    the first moves nothing)."""

    particles: PHDParticles
    log_weights: jax.Array
    map_index: jax.Array
    last_z: jax.Array
    overflow: jax.Array
    started: jax.Array


class RBPHDOutput(NamedTuple):
    """Per-step summary.

    core: pose_mean (D,), pose_cov (D, D) the weighted particle estimate
    (heading averaged on the circle), log_likelihood () = log sum_i W_i g_i,
    the particle estimate of log p(Z_k | Z_1:k-1) (0 without a scan),
    overflow () the most landmark-weight components a particle's cap
    dropped; particles: the highest-weight particle (index into the state
    after resampling), the effective sample size of the updated weights and
    whether they were resampled; cardinality: round(PHD mass) of the MAP
    particle's map; mixture: how full the particles' mixtures are. There is
    no NIS: the PHD update associates no measurement with a landmark, so
    there is no innovation to normalise.
    """

    core: StepOutput
    particles: ParticleDiagnostics
    cardinality: LandmarkCount
    mixture: MixtureUse


class Correction(NamedTuple):
    """What one particle's map did with one scan: log_weight () log g(Z_k | Z^k-1, X^k);
    predicted_mass (), updated_mass (): m_k|k-1 and m_k|k (before reduction);
    capped_landmarks () int32: heavy components dropped by the cap; capped ()
    bool: the cap dropped a component; birth (K,) bool: the slots of this scan
    that give a birth at the next."""

    log_weight: jax.Array
    predicted_mass: jax.Array
    updated_mass: jax.Array
    capped_landmarks: jax.Array
    capped: jax.Array
    birth: jax.Array


def _check_rates(detection_prob, clutter_rate, birth_weight):
    pd, rate, wb = (float(np.asarray(v)) for v in (detection_prob, clutter_rate, birth_weight))
    if not 0.0 < pd <= 1.0:
        raise ValueError(f"detection_prob must lie in (0, 1], got {pd}")
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"clutter_rate must be a finite number > 0 (mean clutter points per scan; the particle weights need a clutter intensity), got {rate}")
    if not (math.isfinite(wb) and wb > 0.0):
        raise ValueError(f"birth_weight must be a finite number > 0, got {wb}")


def make_params(
    control_cov: Float[ArrayLike, "m m"],
    meas_cov: Float[ArrayLike, "2 2"],
    detection_prob: Float[ArrayLike, ""],
    clutter_rate: Float[ArrayLike, ""],
    birth_weight: Float[ArrayLike, ""],
    config: RBPHDConfig,
) -> RBPHDParams:
    """Checked params: control_cov (m, m) PSD, meas_cov (2, 2) PD, detection_prob in
    (0, 1], clutter_rate > 0 [points per scan], birth_weight > 0."""
    q, r = check_noise_covariances(control_cov, meas_cov, config.motion.control_dim)
    for name, value in (("detection_prob", detection_prob), ("clutter_rate", clutter_rate), ("birth_weight", birth_weight)):
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}")
    _check_rates(detection_prob, clutter_rate, birth_weight)
    return RBPHDParams(*(jnp.asarray(v, float) for v in (q, r, detection_prob, clutter_rate, birth_weight)))


def empty_map_log_likelihood(
    num_measurements: Int[ArrayLike, ""],
    predicted_mass: Float[ArrayLike, ""],
    updated_mass: Float[ArrayLike, ""],
    log_clutter: Float[ArrayLike, ""],
    clutter_rate: Float[ArrayLike, ""],
) -> Float[Array, ""]:
    """log g(Z | Z^k-1, X^k) with the empty map (Eq. 28):
    |Z| log c - lambda + m_k|k - m_k|k-1 (uniform clutter, c constant)."""
    return num_measurements * log_clutter - clutter_rate + updated_mass - predicted_mass


def cluster_log_likelihood(updated: gmphd.PHDUpdate, clutter_rate: Float[ArrayLike, ""]) -> Float[Array, ""]:
    """log g(Z | Z^k-1, X^k) with the predicted map taken as Poisson:
    -lambda - sum_j P_D,j w_j + sum_z log(c(z) + sum_j P_D,j w_j q_j(z))."""
    return -clutter_rate - updated.detected_mass + jnp.sum(jnp.log(updated.denominators))


def single_feature_log_likelihood(
    params: RBPHDParams,
    pose: Float[Array, " D"],
    obs: Observations,
    predicted: GaussianMixture,
    updated: gmphd.PHDUpdate,
    log_clutter: Float[ArrayLike, ""],
    config: RBPHDConfig,
) -> Float[Array, ""]:
    """log g(Z | Z^k-1, X^k) with the one-feature map {m_1}, m_1 the mean of the
    heaviest updated component (the empty map when the PHD is empty).

    predicted: the J predicted components; updated: their GM-PHD update;
    log_clutter: log c(z)."""
    sensor = config.sensor
    n_z = jnp.sum(obs.valid)
    empty = empty_map_log_likelihood(n_z, updated.predicted_mass, updated.updated_mass, log_clutter, params.clutter_rate)
    w = updated.mixture.weights
    j = jnp.argmax(w)
    present = w[j] > 0
    m_star = updated.mixture.means[j]
    pd = detection_probability(sensor, pose, m_star, params.detection_prob)
    log_g = jax.vmap(gmphd.measurement_log_likelihood, (None, None, None, 0, None))(sensor, pose, m_star, obs.z, params.meas_cov)
    miss_pd = jnp.where(pd < 1, pd, 0.0)
    log_miss = jnp.where(pd < 1, jnp.log1p(-miss_pd), jnp.where(n_z > 0, -jnp.inf, 0.0))
    hit_pd = jnp.where(pd > 0, pd, 1.0)
    log_hit = jnp.where(obs.valid & (pd > 0), jnp.log(hit_pd) + log_g - log_clutter, -jnp.inf)
    log_set = n_z * log_clutter - params.clutter_rate + logsumexp(jnp.concatenate([log_miss[None], log_hit]))
    log_pred = jnp.where(present, gmphd.log_density(predicted, m_star), 0.0)
    log_upd = jnp.where(present, gmphd.log_density(updated.mixture, m_star), 0.0)
    single = log_set + log_pred - log_upd + updated.updated_mass - updated.predicted_mass
    return jnp.where(present, single, empty)


def predicted_map(
    params: RBPHDParams, scan_pose: Float[Array, " D"], phd: GaussianMixture, last_z: Float[Array, "K_last 2"], birth: Bool[Array, " K_last"], config: RBPHDConfig
) -> GaussianMixture:
    """v_k|k-1 of one particle (step 2a): its mixture (C components) and the
    births of the `birth` slots of the last scan (K', 2) at `scan_pose` (D,);
    C + K' components."""
    born = gmphd.birth_mixture(config.sensor, scan_pose, last_z, birth, params.meas_cov, params.birth_weight)
    return gmphd.concatenate(phd, born)


def update_map(params: RBPHDParams, pose: Float[Array, " D"], predicted: GaussianMixture, obs: Observations, config: RBPHDConfig) -> tuple[GaussianMixture, Correction]:
    """The predicted map of one particle through one scan (obs, K slots) at
    `pose` (D,): gated GM-PHD update, weight, reduction. Returns (reduced phd
    (C components), Correction)."""
    sensor, r = config.sensor, params.meas_cov
    kappa = clutter_intensity(sensor, params.clutter_rate)
    updated = gmphd.update(sensor, pose, predicted, obs.z, obs.valid, r, params.detection_prob, kappa, config.gate)
    log_clutter = jnp.log(kappa)
    if config.weighting == "empty_map":
        log_w = empty_map_log_likelihood(jnp.sum(obs.valid), updated.predicted_mass, updated.updated_mass, log_clutter, params.clutter_rate)
    elif config.weighting == "cluster":
        log_w = cluster_log_likelihood(updated, params.clutter_rate)
    else:
        log_w = single_feature_log_likelihood(params, pose, obs, predicted, updated, log_clutter, config)
    reduced = gmphd.reduce(updated.mixture, config.capacity, config.prune_threshold, config.merge_threshold, config.merge_metric)
    next_birth = obs.valid & ~updated.associated if config.births == "unassociated" else obs.valid
    return reduced.mixture, Correction(log_w, updated.predicted_mass, updated.updated_mass, reduced.capped_landmarks, reduced.capped_components > 0, next_birth)


def correct(
    params: RBPHDParams,
    pose: Float[Array, " D"],
    scan_pose: Float[Array, " D"],
    phd: GaussianMixture,
    last_z: Float[Array, "K_last 2"],
    birth: Bool[Array, " K_last"],
    obs: Observations,
    config: RBPHDConfig,
) -> tuple[GaussianMixture, Correction]:
    """One particle's map through one scan: birth from the `birth` slots of the
    last scan at `scan_pose`, gated GM-PHD update at `pose`, weight, reduction.

    pose, scan_pose (D,); phd with C components; last_z (K', 2), birth
    (K',); obs with K slots. Returns (reduced phd (C components), Correction).
    """
    return update_map(params, pose, predicted_map(params, scan_pose, phd, last_z, birth, config), obs, config)


def predicted_pose(params: RBPHDParams, pose: Float[Array, " D"], control: Float[Array, " m"], config: RBPHDConfig) -> Gaussian:
    """N(m-, P-) of a particle at `pose` (D,) after `control` (m,): P- = F Q_n F^T + G Q G^T (`rbphd_proposal.predict_pose`)."""
    pose_noise = jnp.diag(jnp.asarray(config.pose_noise, pose.dtype))
    return rbphd_proposal.predict_pose(config.motion, pose, pose_noise, control, params.control_cov, config.dt)


def propose_and_correct(
    params: RBPHDParams,
    pose: Float[Array, " D"],
    scan_pose: Float[Array, " D"],
    phd: GaussianMixture,
    last_z: Float[Array, "K_last 2"],
    birth: Bool[Array, " K_last"],
    control: Float[Array, " m"],
    obs: Observations,
    move: Bool[ArrayLike, ""],
    key: PRNGKeyArray,
    config: RBPHDConfig,
) -> tuple[Float[Array, " D"], GaussianMixture, Correction]:
    """One particle through one scan with the measurement-driven proposal: the
    predicted map (`predicted_map`), the pose drawn from
    `rbphd_proposal.measurement_proposal` of N(m-, P-) (`predicted_pose`) and
    the scan, the map's update at it (`update_map`); the weight gains the
    sample's log N(x; m-, P-) - log q(x). Where `move` is false (the scan at
    t = 0) the pose stays and the weight has no correction.

    Shapes as in `correct`, control (m,). Returns (pose (D,), reduced phd,
    Correction).
    """
    predicted = predicted_map(params, scan_pose, phd, last_z, birth, config)
    prior = predicted_pose(params, pose, control, config)
    ranked = functools.partial(murty, count=config.hypotheses, threshold=math.log(HYPOTHESIS_RATIO))
    kappa = clutter_intensity(config.sensor, params.clutter_rate)
    sample = rbphd_proposal.measurement_proposal(
        key, config.sensor, prior, predicted, obs.z, obs.valid, params.meas_cov, params.detection_prob, kappa, ranked, config.proposal_config
    ).sample
    new_pose = jnp.where(move, sample.pose, pose)
    phd, correction = update_map(params, new_pose, predicted, obs, config)
    return new_pose, phd, correction._replace(log_weight=correction.log_weight + jnp.where(move, sample.log_weight_correction, 0.0))


def init(params: RBPHDParams, prior: Gaussian, config: RBPHDConfig, key: PRNGKeyArray) -> RBPHDState:
    """N poses sampled from the prior (mean (D,), cov (D, D)) with `key`, empty
    maps, equal weights, no previous scan."""
    del params
    slots = config.slots
    n = config.num_particles
    dtype = jnp.result_type(prior.mean, prior.cov, float)
    mean, cov = jnp.asarray(prior.mean, dtype), jnp.asarray(prior.cov, dtype)
    pose = sample_normal(key, mean, cov, n)
    phd = jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (n,) + leaf.shape), gmphd.empty_mixture(config.capacity, dtype))
    particles = PHDParticles(pose, pose, phd, jnp.zeros((n, slots), bool))
    zero = jnp.zeros((), jnp.int32)
    return RBPHDState(particles, uniform_log_weights(n, dtype), zero, jnp.zeros((slots, 2), dtype), zero, jnp.zeros((), bool))


def step(
    params: RBPHDParams, state: RBPHDState, control: Float[Array, " m"], obs: Observations, key: PRNGKeyArray, *, config: RBPHDConfig
) -> tuple[RBPHDState, RBPHDOutput]:
    """One control (m,) and one scan (z (K, 2), valid (K,); label ignored).

    `key` is split into the particles' proposal keys (motion noise, or the
    measurement-driven draw) and the resampling key. With `initial_scan`, the first step keeps the poses (its control is
    not applied). Returns (state, RBPHDOutput).
    """
    n = config.num_particles
    k_motion, k_resample = jax.random.split(key)
    particles = state.particles
    move = state.started | (not config.initial_scan)
    scan = jnp.any(obs.valid)
    dtype = state.log_weights.dtype

    def skip_correction():
        mass = gmphd.mixture_mass(particles.phd)
        return Correction(jnp.zeros(n, dtype), mass, mass, jnp.zeros(n, jnp.int32), jnp.zeros(n, bool), particles.birth)

    if config.proposal == "motion":
        poses = sample_motions(config.motion, particles.pose, control, params.control_cov, config.dt, k_motion)
        poses = jnp.where(move, poses, particles.pose)

        def observe(_):
            per_particle = functools.partial(correct, config=config)
            return poses, *jax.vmap(per_particle, (None, 0, 0, 0, None, 0, None))(params, poses, particles.scan_pose, particles.phd, state.last_z, particles.birth, obs)

        def skip(_):
            return poses, particles.phd, skip_correction()

    else:
        keys = jax.random.split(k_motion, n)

        def observe(_):
            per_particle = functools.partial(propose_and_correct, config=config)
            in_axes = (None, 0, 0, 0, None, 0, None, None, None, 0)
            return jax.vmap(per_particle, in_axes)(params, particles.pose, particles.scan_pose, particles.phd, state.last_z, particles.birth, control, obs, move, keys)

        def skip(_):
            def draw(pose, k):
                prior = predicted_pose(params, pose, control, config)
                return jnp.where(move, sample_normal(k, prior.mean, prior.cov, 1)[0], pose)

            return jax.vmap(draw)(particles.pose, keys), particles.phd, skip_correction()

    poses, phd, correction = lax.cond(scan, observe, skip, None)
    est = weighted_estimate(state.log_weights + correction.log_weight, poses)
    log_w = est.log_weights
    landmark_count = jnp.round(gmphd.mixture_mass(jax.tree.map(lambda leaf: leaf[est.best], phd))).astype(jnp.int32)

    resampler = adaptive(get_resampler(config.resampler), config.ess_threshold, config.stop_gradient)
    ancestors, new_log_w, resampled = resampler(k_resample, log_w, n)
    map_index = jnp.argmax(log_w[ancestors]).astype(jnp.int32)
    particles = PHDParticles(poses, jnp.where(scan, poses, particles.scan_pose), phd, correction.birth)
    state = RBPHDState(
        resample(particles, ancestors),
        new_log_w,
        map_index,
        jnp.where(scan, obs.z.astype(state.last_z.dtype), state.last_z),
        state.overflow + jnp.max(correction.capped_landmarks),
        jnp.ones((), bool),
    )
    core = StepOutput(est.pose_mean, est.pose_cov, est.log_likelihood, jnp.max(correction.capped_landmarks))
    diagnostics = ParticleDiagnostics(map_index, effective_sample_size(log_w), resampled)
    use = MixtureUse(jnp.max(jnp.sum(phd.weights > 0, axis=1)).astype(jnp.int32), jnp.any(correction.capped))
    return state, RBPHDOutput(core, diagnostics, LandmarkCount(landmark_count), use)


def _mixture_map(phd: GaussianMixture) -> MapEstimate:
    """The map of a PHD: its components, active for the round(mass) heaviest, with their weights."""
    return MapEstimate(phd.means, phd.covs, gmphd.extract(phd), weights=phd.weights)


def map_estimate(state: RBPHDState) -> MapEstimate:
    """The MAP map: the highest-weight particle's PHD, means (C, 2), covs (C, 2, 2),
    active (C,) marking its round(mass) heaviest components, weights (C,)."""
    return _mixture_map(jax.tree.map(lambda leaf: leaf[state.map_index], state.particles.phd))


def eap_estimate(state: RBPHDState, config: RBPHDConfig) -> MapEstimate:
    """The EAP map: the average PHD sum_i W_i v_i over the particles, reduced
    (prune, merge, cap at C) with the config's thresholds: (means (C, 2),
    covs (C, 2, 2), active (C,), weights (C,)) as in `map_estimate`."""
    phd = state.particles.phd
    n, c = phd.weights.shape
    pooled = GaussianMixture((jnp.exp(state.log_weights)[:, None] * phd.weights).reshape(n * c), phd.means.reshape(n * c, 2), phd.covs.reshape(n * c, 2, 2))
    return _mixture_map(gmphd.reduce(pooled, config.capacity, config.prune_threshold, config.merge_threshold, config.merge_metric).mixture)


@dataclasses.dataclass(frozen=True)
class RBPHD:
    """RB-PHD-SLAM with its config bound: the `jaxslam.filters.base.Filter` of this module.

    `final_map` is the MAP map (`map_estimate`); `key` in init samples the
    poses, in step it is split into the motion-noise and resampling keys.
    """

    config: RBPHDConfig
    name: str = "rbphd"
    uses_key: ClassVar[bool] = True
    needs_truth: ClassVar[bool] = False
    labelled_map: ClassVar[bool] = False
    remat: ClassVar[bool] = False

    def check(self, params: RBPHDParams, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        check_filter_inputs(
            state_dim=self.config.motion.dim,
            control_dim=self.config.motion.control_dim,
            covariances={"control_cov": (params.control_cov, self.config.motion.control_dim), "meas_cov": (params.meas_cov, 2)},
            prior=prior,
            controls=controls,
            observations=observations,
        )
        if observations.z.shape[-2] != self.config.slots:
            raise ValueError(f"rbphd was built for scans of {self.config.slots} observation slots, got {observations.z.shape[-2]}: build it with slots={observations.z.shape[-2]}")
        rates = (params.detection_prob, params.clutter_rate, params.birth_weight)
        if all(is_concrete(v) for v in rates):
            _check_rates(*rates)

    def init(self, params: RBPHDParams, prior: Gaussian, key: PRNGKeyArray) -> RBPHDState:
        return init(params, prior, self.config, key)

    def step(
        self, params: RBPHDParams, state: RBPHDState, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray, truth: Truth | None = None
    ) -> tuple[RBPHDState, RBPHDOutput]:
        return step(params, state, control, observations, key, config=self.config)

    def final_map(self, state: RBPHDState) -> MapEstimate:
        return map_estimate(state)


def build(config: RBPHDConfig, name: str = "rbphd") -> RBPHD:
    """The filter object of `config`."""
    return RBPHD(config, name)


VARIANTS = {"rbphd": "RB-PHD-SLAM, a GM-PHD map per trajectory particle, no association (Mullane et al. 2011)"}
DEFAULT_PARTICLES = 50
MIN_CLUTTER_RATE = 0.1
"""Clutter rate [per scan] assumed for a clutter-free scenario (the weights need a positive clutter intensity)."""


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
    mixture_capacity: int | None = None,
    detection_prob: float = 0.95,
    clutter_rate: float = 1.0,
    birth_weight: float = 0.01,
    **options: Any,
) -> Built:
    """The filter "rbphd" and its params: N = `particles`, mixture capacity C =
    `mixture_capacity` (default 2 num_landmarks), K = `slots`, the `RBPHDParams`
    rates; `options` are the other `OPTIONS` (fields of `RBPHDConfig`)."""
    if name not in VARIANTS:
        raise ValueError(f"unknown RB-PHD variant {name!r}; known: {', '.join(VARIANTS)}")
    check_int("num_landmarks", num_landmarks)
    config = RBPHDConfig(motion, sensor, float(dt), num_particles=particles, capacity=2 * num_landmarks if mixture_capacity is None else mixture_capacity, slots=slots, **options)
    return Built(build(config, name), make_params(control_cov, meas_cov, detection_prob, clutter_rate, birth_weight, config))


def _scenario_clutter(sensing: dict):
    rate = sensing.get("clutter_rate")
    return None if rate is None else max(float(rate), MIN_CLUTTER_RATE)


OPTIONS = (
    particle_options.PARTICLES,
    Option("mixture_capacity", int, None, "rbphd: mixture components C per particle (default: twice the map capacity)"),
    particle_options.DETECTION_PROB,
    Option("clutter_rate", float, None, f"rbphd: the filter's clutter rate [points per scan], > 0 (default: the scenario's, at least {MIN_CLUTTER_RATE}, else 1)", from_scenario=_scenario_clutter),
    Option("birth_weight", float, 0.01, "rbphd: PHD weight of each birth component (default 0.01)"),
    Option("weighting", str, "cluster", "rbphd: the particle weight (default cluster; see jaxslam.filters.rbphd)", choices=WEIGHTINGS),
    Option("births", str, "unassociated", "rbphd: which measurements of the previous scan give a birth: unassociated (no in-view component gated them; default) or all", choices=BIRTHS),
    Option("gate", float, GATE, f"rbphd: squared Mahalanobis gate of the measurement-component pairs and of the birth decision (default {GATE:.1f}; inf: none)"),
    Option("prune_threshold", float, 1e-5, "rbphd: mixture components of weight <= this are dropped (default 1e-5)"),
    Option("merge_threshold", float, 4.0, "rbphd: squared Mahalanobis distance of the greedy merge (default 4)"),
    Option("merge_metric", str, "candidate", "rbphd: whose covariance measures the merge distance: candidate (default) or head (the cluster head's)", choices=gmphd.MERGE_METRICS),
    particle_options.RESAMPLER,
    particle_options.ESS_THRESHOLD,
    particle_options.STOP_GRADIENT,
    Option("initial_scan", bool, False, "rbphd: the first step is the scan at t = 0, taken at the prior's poses without its control (default: off)"),
    Option("proposal", str, "motion", "rbphd: how a particle's pose is drawn: motion (the motion model; default) or measurement (PHD-SLAM 3.0's importance density from the scan)", choices=PROPOSALS),
    Option("hypotheses", int, 50, "rbphd with --proposal measurement: ranked assignments J per particle and scan (default 50)"),
    Option("proposal_components", int, 10, "rbphd with --proposal measurement: the heaviest in-view components M the assignments are about (default 10)"),
    Option("linearisation_passes", int, 5, "rbphd with --proposal measurement: most iterated-linearisation passes L per hypothesis (default 5)"),
)


def _numpy_reference(filt: RBPHD, params: RBPHDParams, data, initial_cov, runs: int, seed: int) -> None:
    """`jaxslam.baselines.numpy_rbphd` (with the filter's proposal) on the first `runs` runs of `data`, noise from NumPy with `seed`."""
    c = filt.config
    f64 = lambda a: np.asarray(a, np.float64)  # noqa: E731
    numpy_rbphd.filter_runs(
        data.controls[:runs], data.z[:runs], data.valid[:runs], data.initial_pose[:runs],
        initial_cov, f64(params.control_cov), f64(params.meas_cov),
        detection_prob=float(params.detection_prob), clutter_rate=float(params.clutter_rate), birth_weight=float(params.birth_weight),
        num_particles=c.num_particles, motion=c.motion, sensor=c.sensor, dt=c.dt, capacity=c.capacity, prune_threshold=c.prune_threshold,
        merge_threshold=c.merge_threshold, ess_threshold=c.ess_threshold, weighting=c.weighting, births=c.births, gate=c.gate,
        merge_metric=c.merge_metric, initial_scan=c.initial_scan, proposal=c.proposal, hypotheses=c.hypotheses,
        proposal_components=c.proposal_components, linearisation_passes=c.linearisation_passes, pose_noise=c.pose_noise,
        tolerance=c.proposal_config.tolerance, hypothesis_ratio=HYPOTHESIS_RATIO, seed=seed,
    )  # fmt: skip


FAMILY = Family(
    VARIANTS,
    make,
    OPTIONS,
    bench=BenchSetup(scenario=cluttered_bench, options=lambda particles, landmarks: {"particles": particles}, reference=_numpy_reference, numpy_runs=2),
)
"""RB-PHD-SLAM as the registry, the command line and `bench` see it (bench: the cluttered `bench`, C = 2 L, birth weight 0.01)."""
