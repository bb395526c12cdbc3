"""The measurement-driven importance density of PHD-SLAM 2.0 / 3.0, for one RB-PHD particle.

Kaltiokallio et al., "A Multihypotheses Importance Density for SLAM in
Cluttered Scenarios" (IEEE T-RO 40, 2024), as its MATLAB code computes it
(`Shared Files/m source`: cost_matrix.m, kBest2DAssign.m, gmiplid.m,
sample.m; `shared m files/rbpf_phd.m`). Instead of pushing the particle
through the motion model, the pose is drawn from a Gaussian mixture built
from the scan. Per particle and scan:

(a) `predict_pose`: m- = f(x, u), P- = F P F^T + G Q_u G^T, with P the pose
    covariance before the step (Q_n for a pose that was sampled: predict.m
    l. 68-78 adds Q_n to the zero covariance of the sampled pose, then
    propagates; this equals G Q_u G^T + Q_n up to the terms of (F - I) Q_n).
(b) `select_candidates`, `pair_terms` and `jaxslam.association.phd_costs.assignment_cost_matrix`: the M heaviest
    components of the particle's (predicted) GM-PHD in view of m- and the
    K measurement slots (cost_matrix.m l. 41-72). Inside the gate
        detect_ij = log P_D,i + log w_i - log c + log N(z_j; h(m-, mu_i), S_ij),
        S_ij = Hl P_i Hl^T + Hx P- Hx^T + R,
    and miss_i = log(1 - P_D,i) + log w_i; P_D at m- (adaptiveDetectionProbability.m).
    Components beyond the M candidates (or out of view) are missed in every
    hypothesis: their factor is common to all and cancels.
(c) a ranked-assignment routine (`RankedAssignment`, passed in) gives the J
    best assignments of the cost matrix -[detect | diag(miss)] (rbpf_phd.m
    l. 57); `kept_assignments` keeps those at most `hypothesis_ratio` times
    less likely than the best (kBest2DAssign.m l. 190: 1e3) and drops the
    all-missed assignment, which the prior component below already is (the
    reference code, when Murty returns it, carries it twice).
(d) `hypotheses`: per assignment, iterated posterior linearisation of the
    pose given its pairs (gmiplid.m l. 53-117). Pass l linearises every
    assigned pair at the previous pass's posterior (m_l-1, P_l-1), the prior
    at pass 1. The code's linearisation (gmiplid.m l. 76-83) with its
    analytic Jacobians is A = Pys Ppi^-1 = Hx, b = h(m_l-1) - Hx m_l-1,
    Omega = Py - A Ppi A^T = Hl P_i Hl^T + R, so a pass is the sequential
    Kalman update of (m-, P-) by z_i ~ N(h(m_l-1) + Hx (x - m_l-1), Omega_i)
    (the bearing of each innovation wrapped).
    A pass whose covariance is not positive definite is discarded and ends
    the iteration; from the second pass on the iteration stops when
    KL(N(m_l-1, P_l-1) || N(m_l, P_l)) < tolerance (1e-3), and after at most
    `passes` passes (5). A masked `lax.fori_loop`: always `passes` passes of
    work, reverse-differentiable.
    The log weight of a hypothesis (`hypothesis_weight`):
      - "posterior" (gmiplid.m l. 119-139, the reference's): the cost-matrix
        terms of its pairs and misses evaluated again at the final
        linearisation (m_f, P_f): sum over pairs of log P_D + log w - log c +
        log N(z; h(m_f, mu_i), Hl P_i Hl^T + Hx P_f Hx^T + R), plus the miss
        terms. The assignment's own weight (the cost) only ranks and
        thresholds; the pair likelihoods are independent factors at the
        posterior, not the marginal likelihood of the scan.
      - "marginal": the same association terms with the marginal likelihood
        of the assigned measurements under the final pass's linearisation,
        prod_i N(nu_i; 0, S_i) of the sequential update from the prior
        (the predictive of each measurement given the ones before it), which
        for a linear model is the exact evidence of the hypothesis.
(e) `proposal_mixture`, `sample_proposal`: the mixture of the kept
    hypotheses and the prior N(m-, P-) (the "all missed" hypothesis, log
    weight sum_i miss_i: gmiplid.m l. 148-155), normalised; a component by
    `jax.random.categorical`, a Gaussian draw from it, and the particle's
    log-weight correction log N(x; m-, P-) - log q(x) (sample.m l. 28-88).
    The mixture's heading deviations are not wrapped: every component lies
    on the unwrapped branch of m-.

`measurement_proposal` chains (b)-(e). In an RB-PHD step it takes the place
of the motion-model sample, per particle: `predict_pose` from the particle's
pose with Q_n; the predicted map (the particle's mixture and the births of
the previous scan, the mixture the GM-PHD update of this scan starts from);
`measurement_proposal` on it; the GM-PHD update at `sample.pose`; the
particle's log weight gains `sample.log_weight_correction` on top of the
scan's likelihood. A step without measurements draws from N(m-, P-) with no
correction (rbpf_phd.m l. 46-51).

The assignments are integer decisions under `jax.lax.stop_gradient`; the
moments (means, covariances, weights) and the correction are differentiable
in the pose, the map, the measurements and the noise parameters. Shapes: D pose size, M candidates,
K measurement slots, J assignments. All functions are pure, have fixed
shapes and `jax.vmap` over particles.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp
from jaxtyping import Array, ArrayLike, Bool, Float, Int, PRNGKeyArray

from jaxslam.association.phd_costs import assignment_cost_matrix
from jaxslam.filters import gmphd
from jaxslam.filters.gmphd import GaussianMixture
from jaxslam.linalg import cholesky, gaussian_logpdf_chol, inverse_2x2, joseph_update, log_det_chol, solve_lower, symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import SensorModel
from jaxslam.particles.landmarks import innovation, log_normal_2d
from jaxslam.types import Gaussian
from jaxslam.validation import check_int, check_positive_number

HYPOTHESIS_WEIGHTS = ("posterior", "marginal")


@dataclasses.dataclass(frozen=True)
class ProposalConfig:
    """Static settings of the measurement-driven proposal (hashable).

    components: M, the in-view map components the hypotheses are about;
    gate: squared Mahalanobis distance of a measurement-component pair
    (default chi2inv(1 - 1e-9, 2) = -2 log 1e-9 = 41.45, simulation_setup.m
    l. 196-197); passes: L, at most this many linearisation passes (5);
    tolerance: stop when the KL change of a pass is below it (1e-3);
    hypothesis_ratio: keep the assignments at most this many times less
    likely than the best (1e3, the reference's DA_threshold = log 1e-3);
    hypothesis_weight: "posterior" (the reference's) or "marginal" (module
    docstring).
    """

    components: int = 10
    gate: float = -2.0 * math.log(1e-9)
    passes: int = 5
    tolerance: float = 1e-3
    hypothesis_ratio: float = 1e3
    hypothesis_weight: str = "posterior"

    def __post_init__(self):
        check_int("components", self.components)
        check_int("passes", self.passes, allow_zero=True)
        check_positive_number("gate", self.gate)
        check_positive_number("tolerance", self.tolerance, "nats")
        if isinstance(self.hypothesis_ratio, bool) or not isinstance(self.hypothesis_ratio, (int, float)) or not self.hypothesis_ratio >= 1:
            raise ValueError(f"hypothesis_ratio must be a number >= 1, got {self.hypothesis_ratio!r}")
        if self.hypothesis_weight not in HYPOTHESIS_WEIGHTS:
            raise ValueError(f"hypothesis_weight must be one of {HYPOTHESIS_WEIGHTS}, got {self.hypothesis_weight!r}")


class Candidates(NamedTuple):
    """The M map components a scan's hypotheses are about.

    index (M,) int32: slot in the particle's mixture (-1 for an empty row);
    valid (M,) bool; log_weights (M,) log w_i (0 where not valid); means
    (M, 2) [m]; covs (M, 2, 2); detection_prob (M,) P_D at the predicted pose.
    """

    index: jax.Array
    valid: jax.Array
    log_weights: jax.Array
    means: jax.Array
    covs: jax.Array
    detection_prob: jax.Array


class PairTerms(NamedTuple):
    """Log terms of the assignment problem.

    detect (M, K): log P_D + log w - log c + log N(z_j; h(m-, mu_i), S_ij) of
    component i taking measurement j, -inf outside the gate or for an invalid
    row or slot; gated (M, K) bool: where detect is finite; miss (M,):
    log(1 - P_D) + log w of component i missed (0 for an invalid row).
    """

    detect: jax.Array
    gated: jax.Array
    miss: jax.Array


class RankedAssignment(Protocol):
    """A J-best assignment routine over a rectangular cost matrix.

    costs (M, K + M): rows the components, the first K columns the
    measurements, then one miss column per component, +inf forbidden.
    Returns (assignments (J, M) int32, the column of each row; costs (J,);
    valid (J,) bool), in increasing cost.
    """

    def __call__(self, costs: Float[Array, "M KM"]) -> tuple[Int[Array, "J M"], Float[Array, " J"], Bool[Array, " J"]]: ...


class Linearisation(NamedTuple):
    """The iterated posterior linearisation of one hypothesis.

    mean (D,), cov (D, D): the final linearisation density (the posterior of
    the last accepted pass; the prior if none); log_marginal (): log of the
    marginal likelihood of the assigned measurements under the linearisation
    of that pass (of the first pass when none was accepted); passes () int32: accepted passes; kl_change (): KL of the
    last pass from the one before (inf before a second pass).
    """

    mean: jax.Array
    cov: jax.Array
    log_marginal: jax.Array
    passes: jax.Array
    kl_change: jax.Array


class Hypotheses(NamedTuple):
    """The J Gaussian hypotheses of a scan: assignments (J, M) int32 (the
    column of each candidate row), log_weights (J,) unnormalised (-inf where
    not kept), means (J, D), covs (J, D, D), passes (J,) int32, kl_change (J,)
    (`Linearisation`), kept (J,) bool."""

    assignments: jax.Array
    log_weights: jax.Array
    means: jax.Array
    covs: jax.Array
    passes: jax.Array
    kl_change: jax.Array
    kept: jax.Array


class ProposalMixture(NamedTuple):
    """The importance density: J + 1 Gaussians, the prior last.

    log_weights (J + 1,) normalised (-inf for a dropped hypothesis); means
    (J + 1, D); covs (J + 1, D, D) (a dropped hypothesis carries the prior's).
    """

    log_weights: jax.Array
    means: jax.Array
    covs: jax.Array


class ProposalSample(NamedTuple):
    """pose (D,): the drawn pose; log_weight_correction (): log N(pose; m-, P-)
    - log q(pose), to add to the particle's log weight; component () int32:
    the mixture component drawn (J for the prior)."""

    pose: jax.Array
    log_weight_correction: jax.Array
    component: jax.Array


def predict_pose(
    motion: MotionModel,
    pose: Float[Array, " D"],
    pose_cov: Float[ArrayLike, "D D"],
    control: Float[ArrayLike, " m"],
    control_cov: Float[ArrayLike, "m m"],
    dt: Float[ArrayLike, ""],
) -> Gaussian:
    """(a) The predicted pose N(m-, P-): m- = f(pose, control, dt) (D,),
    P- = F pose_cov F^T + G control_cov G^T (D, D), F, G the motion Jacobians
    at (pose, control). pose_cov: the pose's covariance before the step (Q_n
    for a sampled pose); control_cov (m, m) [control units^2]; dt [s]."""
    f, g = motion.jacobians(pose, control, dt)
    return Gaussian(motion(pose, control, dt), symmetrize(f @ pose_cov @ f.T + g @ control_cov @ g.T))


def _masked_log(x, mask):
    """log x where mask, 0 elsewhere, with finite gradients."""
    return jnp.where(mask, jnp.log(jnp.where(mask, x, 1.0)), 0.0)


def select_candidates(sensor: SensorModel, pose: Float[Array, " D"], phd: GaussianMixture, detection_prob: Float[ArrayLike, ""], count: int) -> Candidates:
    """(b) The `count` = M heaviest components of `phd` (C >= M) with P_D > 0
    at `pose` (D,), heaviest first (the first on ties); rows beyond those in
    view are invalid. The choice is made on stop-gradient weights; the
    candidates' values are those of `phd` (differentiable)."""
    c = phd.weights.shape[0]
    if count > c:
        raise ValueError(f"the proposal's components M = {count} exceed the mixture capacity C = {c}")
    pd = gmphd.detection_probabilities(sensor, pose, phd.means, detection_prob)
    w = lax.stop_gradient(phd.weights)
    eligible = (w > 0) & (lax.stop_gradient(pd) > 0)
    order = jnp.argsort(jnp.where(eligible, -w, jnp.inf), stable=True)[:count]
    valid = eligible[order]
    weights = phd.weights[order]
    return Candidates(
        jnp.where(valid, order, -1).astype(jnp.int32),
        valid,
        _masked_log(weights, valid),
        phd.means[order],
        phd.covs[order],
        jnp.where(valid, pd[order], 0.0),
    )


def _association_terms(candidates: Candidates, clutter_intensity):
    """(M,) log P_D + log w - log c of a detection and (M,) log(1 - P_D) + log w of a miss (0 for invalid rows)."""
    pd, valid = candidates.detection_prob, candidates.valid
    detect = _masked_log(pd, valid) + candidates.log_weights - jnp.log(clutter_intensity)
    can_miss = pd < 1
    log_miss = jnp.where(can_miss, jnp.log1p(-jnp.where(can_miss, pd, 0.0)), -jnp.inf)
    return jnp.where(valid, detect, -jnp.inf), jnp.where(valid, log_miss + candidates.log_weights, 0.0)


def pair_terms(
    sensor: SensorModel,
    prior: Gaussian,
    candidates: Candidates,
    z: Float[Array, "K 2"],
    valid: Bool[Array, " K"],
    meas_cov: Float[Array, "2 2"],
    clutter_intensity: Float[ArrayLike, ""],
    gate: float,
) -> PairTerms:
    """(b) The detection terms (M, K) and miss terms (M,) at the predicted pose
    `prior` (mean (D,), cov (D, D)); z (K, 2), valid (K,); meas_cov R (2, 2);
    clutter_intensity c [1 / measurement-space volume]; gate on
    nu^T S^-1 nu (cost_matrix.m l. 41-72)."""
    detect, miss = _association_terms(candidates, clutter_intensity)

    def row(m, p):
        return jax.vmap(lambda zk: innovation(sensor, prior.mean, prior.cov, m, p, meas_cov, zk))(z)

    inn = jax.vmap(row)(candidates.means, candidates.covs)
    gated = candidates.valid[:, None] & valid[None, :] & (inn.nis <= gate)
    return PairTerms(jnp.where(gated, detect[:, None] + inn.log_lik, -jnp.inf), gated, miss)


def kept_assignments(
    costs: Float[Array, "M KM"], assignments: Int[Array, "J M"], valid: Bool[Array, " J"], hypothesis_ratio: float
) -> tuple[Bool[Array, " J"], Float[Array, " J"]]:
    """(c) Which of J assignments (J, M) (columns of `costs` (M, K + M)) make
    hypotheses, and their costs (J,) recomputed from `costs`.

    Kept: valid (J,), of finite cost, at most `hypothesis_ratio` times less
    likely than the cheapest valid assignment (cost - best <= log ratio) and
    not the all-missed assignment (the prior component stands for it).
    """
    m, width = costs.shape
    k = width - m
    cols = jnp.clip(assignments, 0, width - 1)
    cost = jnp.sum(jnp.take_along_axis(costs, cols.T, axis=1), axis=0)
    usable = valid & jnp.isfinite(cost)
    best = jnp.min(jnp.where(usable, cost, jnp.inf))
    detects = jnp.any(assignments < k, axis=1)
    return usable & (cost - best <= math.log(hypothesis_ratio)) & detects, cost


def _is_positive_definite(factor):
    """() bool: the closed-form Cholesky factor (D, D) of a covariance has finite positive pivots (else it is not PD)."""
    pivots = jnp.diagonal(factor)
    return jnp.all(jnp.isfinite(pivots) & (pivots > 0))


def _kl_divergence(old: Gaussian, l_old, new: Gaussian, l_new):
    """KL(N(old) || N(new)) of two D-dim Gaussians, given their lower Cholesky
    factors (the reference's dkls, gmiplid.m l. 106)."""
    spread = solve_lower(l_new, l_old)
    shift = solve_lower(l_new, (new.mean - old.mean)[:, None])
    d = old.mean.shape[0]
    return 0.5 * (jnp.sum(spread * spread) + jnp.sum(shift * shift) - d + log_det_chol(l_new) - log_det_chol(l_old))


def _linearised_pass(sensor, prior: Gaussian, lin: Gaussian, candidates, z_rows, detected, meas_cov):
    """One IPL pass: the prior updated by the assigned pairs linearised at `lin`. Returns (Gaussian, log marginal)."""

    def linearised(m, p, zk):
        hx, hm = sensor.jacobians(lin.mean, m)
        return sensor.residual(zk, sensor.h(lin.mean, m)), hm @ p @ hm.T + meas_cov, hx

    rows = jax.vmap(linearised)(candidates.means, candidates.covs, z_rows)

    def update(carry, pair):
        mean, cov, log_marginal = carry
        nu_lin, omega, hx, use = pair
        nu = sensor.residual(nu_lin, hx @ (mean - lin.mean))
        s_inv, det = inverse_2x2(symmetrize(hx @ cov @ hx.T + omega))
        gain = cov @ hx.T @ s_inv
        new = (mean + gain @ nu, joseph_update(cov, gain, hx, omega), log_marginal + log_normal_2d(nu @ s_inv @ nu, jnp.log(det)))
        return jax.tree.map(lambda a, b: jnp.where(use, a, b), new, carry), None

    init = (prior.mean, prior.cov, jnp.zeros((), prior.mean.dtype))
    (mean, cov, log_marginal), _ = lax.scan(update, init, (*rows, detected))
    return Gaussian(mean, cov), log_marginal


def linearise(
    sensor: SensorModel,
    prior: Gaussian,
    candidates: Candidates,
    z: Float[Array, "K 2"],
    meas_cov: Float[Array, "2 2"],
    assignment: Int[Array, " M"],
    passes: int,
    tolerance: float,
) -> Linearisation:
    """(d) Iterated posterior linearisation of the pose given one assignment.

    prior: N(m-, P-) (D,), (D, D); candidates (M rows); z (K, 2);
    assignment (M,) int32: the column of each row (< K: that measurement,
    >= K: missed); `passes` L, `tolerance` (module docstring, gmiplid.m
    l. 53-117).
    """
    k = z.shape[0]
    detected = candidates.valid & (assignment < k)
    z_rows = z[jnp.clip(assignment, 0, k - 1)]

    def body(l, carry):
        lin, l_lin, log_marginal, accepted, done, kl = carry
        new, new_log_marginal = _linearised_pass(sensor, prior, lin, candidates, z_rows, detected, meas_cov)
        l_new = cholesky(lax.stop_gradient(new.cov))
        ok = _is_positive_definite(l_new)
        accept = ~done & ok
        kl_new = jnp.where(ok & (l > 0), _kl_divergence(lax.stop_gradient(lin), l_lin, lax.stop_gradient(new), l_new), jnp.inf)
        lin = jax.tree.map(lambda a, b: jnp.where(accept, a, b), new, lin)
        l_lin = jnp.where(accept, l_new, l_lin)
        log_marginal = jnp.where(accept | (l == 0), new_log_marginal, log_marginal)
        kl = jnp.where(accept, kl_new, kl)
        done = done | ~ok | (kl_new < tolerance)
        return lin, l_lin, log_marginal, accepted + accept.astype(jnp.int32), done, kl

    dtype = prior.mean.dtype
    init = (prior, cholesky(lax.stop_gradient(prior.cov)), jnp.zeros((), dtype), jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.full((), jnp.inf, dtype))
    lin, _, log_marginal, accepted, _, kl = lax.fori_loop(0, passes, body, init)
    return Linearisation(lin.mean, lin.cov, log_marginal, accepted, kl)


def hypotheses(
    sensor: SensorModel,
    prior: Gaussian,
    candidates: Candidates,
    z: Float[Array, "K 2"],
    meas_cov: Float[Array, "2 2"],
    clutter_intensity: Float[ArrayLike, ""],
    assignments: Int[Array, "J M"],
    kept: Bool[Array, " J"],
    config: ProposalConfig,
) -> Hypotheses:
    """(d) The Gaussian hypotheses of J assignments (J, M) (`linearise`, with
    `config.passes` and `config.tolerance`) and their log weights
    (`config.hypothesis_weight`, module docstring), -inf where not `kept` (J,)."""
    detect, miss = _association_terms(candidates, clutter_intensity)
    k = z.shape[0]

    def one(assignment):
        lin = linearise(sensor, prior, candidates, z, meas_cov, assignment, config.passes, config.tolerance)
        detected = candidates.valid & (assignment < k)
        association = jnp.sum(jnp.where(detected, detect, miss))
        if config.hypothesis_weight == "marginal":
            likelihood = lin.log_marginal
        else:
            z_rows = z[jnp.clip(assignment, 0, k - 1)]
            pairs = jax.vmap(lambda m, p, zk: innovation(sensor, lin.mean, lin.cov, m, p, meas_cov, zk))(candidates.means, candidates.covs, z_rows)
            likelihood = jnp.sum(jnp.where(detected, pairs.log_lik, 0.0))
        return lin, association + likelihood

    assignments = lax.stop_gradient(assignments)
    lin, log_w = jax.vmap(one)(assignments)
    return Hypotheses(assignments, jnp.where(kept, log_w, -jnp.inf), lin.mean, lin.cov, lin.passes, lin.kl_change, kept)


def proposal_mixture(prior: Gaussian, hyps: Hypotheses, terms: PairTerms) -> ProposalMixture:
    """(e) The J kept hypotheses and the prior N(m-, P-) (the all-missed
    hypothesis, log weight sum_i miss_i, last), weights normalised. With no
    finite weight at all (P_D = 1 and nothing kept) the prior alone."""
    j = hyps.kept.shape[0]
    log_w = jnp.concatenate([hyps.log_weights, jnp.sum(terms.miss)[None]])
    total = logsumexp(log_w)
    prior_only = jnp.where(jnp.arange(j + 1) == j, 0.0, -jnp.inf).astype(log_w.dtype)
    log_w = jnp.where(jnp.isfinite(total), log_w - jnp.where(jnp.isfinite(total), total, 0.0), prior_only)
    means = jnp.concatenate([jnp.where(hyps.kept[:, None], hyps.means, prior.mean), prior.mean[None]])
    covs = jnp.concatenate([jnp.where(hyps.kept[:, None, None], hyps.covs, prior.cov), prior.cov[None]])
    return ProposalMixture(log_w, means, covs)


def mixture_moments(mixture: ProposalMixture) -> Gaussian:
    """Mean (D,) and covariance (D, D) of the mixture (spread of the means included)."""
    w = jnp.exp(mixture.log_weights)
    mean = w @ mixture.means
    dev = mixture.means - mean
    return Gaussian(mean, symmetrize(jnp.einsum("j,jab->ab", w, mixture.covs) + jnp.einsum("j,ja,jb->ab", w, dev, dev)))


def _log_density(mixture: ProposalMixture, factors, x):
    """log q(x) given the lower Cholesky factors (J + 1, D, D) of the covariances."""
    present = mixture.log_weights > -jnp.inf
    log_n = gaussian_logpdf_chol(x - mixture.means, factors)
    return logsumexp(jnp.where(present, mixture.log_weights + log_n, -jnp.inf))


def mixture_log_density(mixture: ProposalMixture, x: Float[Array, " D"]) -> Float[Array, ""]:
    """log q(x) of the mixture at a pose x (D,) (no heading wrap: module docstring)."""
    return _log_density(mixture, cholesky(mixture.covs), x)


def sample_proposal(key: PRNGKeyArray, prior: Gaussian, mixture: ProposalMixture) -> ProposalSample:
    """(e) A pose from the mixture: a component j by `jax.random.categorical`
    of its log weights, then m_j + L_j eps with L_j the Cholesky factor of
    P_j, and the log-weight correction log N(x; m-, P-) - log q(x) (sample.m
    l. 28-88). The covariances must be positive definite (the prior's is when
    `predict_pose` was given a positive-definite Q_n; the hypotheses' are)."""
    k_component, k_normal = jax.random.split(key)
    j = jax.random.categorical(k_component, lax.stop_gradient(mixture.log_weights))
    factors = cholesky(mixture.covs)
    x = mixture.means[j] + factors[j] @ jax.random.normal(k_normal, prior.mean.shape, prior.mean.dtype)
    correction = gaussian_logpdf_chol(x - prior.mean, cholesky(prior.cov)) - _log_density(mixture, factors, x)
    return ProposalSample(x, correction, j.astype(jnp.int32))


class Proposal(NamedTuple):
    """What `measurement_proposal` gives: sample (`ProposalSample`), mixture
    (`ProposalMixture`), hypotheses (`Hypotheses`), candidates (`Candidates`),
    terms (`PairTerms`)."""

    sample: ProposalSample
    mixture: ProposalMixture
    hypotheses: Hypotheses
    candidates: Candidates
    terms: PairTerms


def measurement_proposal(
    key: PRNGKeyArray,
    sensor: SensorModel,
    prior: Gaussian,
    phd: GaussianMixture,
    z: Float[Array, "K 2"],
    valid: Bool[Array, " K"],
    meas_cov: Float[Array, "2 2"],
    detection_prob: Float[ArrayLike, ""],
    clutter_intensity: Float[ArrayLike, ""],
    ranked: RankedAssignment,
    config: ProposalConfig,
) -> Proposal:
    """(b)-(e) for one particle: the pose drawn from the measurement-driven
    importance density of the scan (z (K, 2), valid (K,)) and its log-weight
    correction.

    prior: the predicted pose (`predict_pose`); phd: the particle's
    predicted map (C >= config.components components, births included);
    meas_cov R (2, 2); detection_prob P_D in view; clutter_intensity c;
    ranked: the J-best assignment routine (its cost matrix and assignments
    under stop-gradient). A scan with no measurement or no candidate in view
    gives the prior alone and a zero correction.
    """
    candidates = select_candidates(sensor, prior.mean, phd, detection_prob, config.components)
    terms = pair_terms(sensor, prior, candidates, z, valid, meas_cov, clutter_intensity, config.gate)
    costs = lax.stop_gradient(assignment_cost_matrix(terms.detect, terms.miss, candidates.valid))
    assignments, _, ok = jax.tree.map(lax.stop_gradient, ranked(costs))
    kept, _ = kept_assignments(costs, assignments, ok, config.hypothesis_ratio)
    hyps = hypotheses(sensor, prior, candidates, z, meas_cov, clutter_intensity, assignments, kept, config)
    mixture = proposal_mixture(prior, hyps, terms)
    return Proposal(sample_proposal(key, prior, mixture), mixture, hyps, candidates, terms)
