"""The measurement-driven importance density of PHD-SLAM 2.0/3.0 (`jaxslam.filters.rbphd_proposal`)
against NumPy references written plainly: the Kalman filter, an iterated posterior linearisation
with stacked updates, and the mixture of every assignment enumerated by brute force."""

import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.filters import rbphd_proposal as rp
from jaxslam.filters.gmphd import GaussianMixture
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition, Unicycle
from jaxslam.types import Gaussian

SENSOR = RangeBearing(max_range=30.0, fov_half_angle=math.pi / 2)
MOTION = Unicycle()
DT = 1.0
POSE_NOISE = np.diag([1e-9, 1e-9, 1e-18])  # the reference's Q_n
M, K, C, BATCH = 3, 3, 5, 8
CONFIG = rp.ProposalConfig(components=M)
CLUTTER_RATE = 5.0


def all_assignments(m: int, k: int) -> np.ndarray:
    """(J, m) every assignment of m rows to k measurement columns (distinct) or their own miss column k + i."""
    rows = itertools.product(*[list(range(k)) + [k + i] for i in range(m)])
    return np.array([cols for cols in rows if len({c for c in cols if c < k}) == sum(c < k for c in cols)], np.int32)


TABLE = all_assignments(M, K)


def enumeration_ranked(costs):
    """A ranked-assignment routine for tests: all of TABLE in increasing cost, valid where finite."""
    table = jnp.asarray(TABLE)
    cost = jnp.sum(jnp.take_along_axis(costs, table.T, axis=1), axis=0)
    order = jnp.argsort(cost)
    return table[order], cost[order], jnp.isfinite(cost[order])


class Case(NamedTuple):
    pose: np.ndarray
    control: np.ndarray
    control_cov: np.ndarray
    phd: GaussianMixture
    z: np.ndarray
    valid: np.ndarray
    meas_cov: np.ndarray
    detection_prob: np.ndarray


# -- NumPy references ----------------------------------------------------------------------------


def np_wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def np_h(x, m):
    d = m - x[:2]
    return np.array([math.hypot(d[0], d[1]), np_wrap(math.atan2(d[1], d[0]) - x[2])])


def np_jacobians(x, m):
    d = m - x[:2]
    q = d @ d
    r = math.sqrt(q)
    hm = np.array([[d[0] / r, d[1] / r], [-d[1] / q, d[0] / q]])
    return np.hstack([-hm, [[0.0], [-1.0]]]), hm


def np_unicycle(x, u, dt):
    v, w = u
    return np.array([x[0] + v / w * (math.sin(x[2] + w * dt) - math.sin(x[2])), x[1] - v / w * (math.cos(x[2] + w * dt) - math.cos(x[2])), x[2] + w * dt])


def np_predict(x, u, q):
    """m- and P- = F Q_n F^T + G Q G^T with central-difference Jacobians."""
    eps = 1e-6
    f = np.stack([(np_unicycle(x + eps * e, u, DT) - np_unicycle(x - eps * e, u, DT)) / (2 * eps) for e in np.eye(3)], 1)
    g = np.stack([(np_unicycle(x, u + eps * e, DT) - np_unicycle(x, u - eps * e, DT)) / (2 * eps) for e in np.eye(2)], 1)
    return np_unicycle(x, u, DT), f @ POSE_NOISE @ f.T + g @ q @ g.T


def np_logpdf(r, s):
    return -0.5 * (r @ np.linalg.solve(s, r) + math.log(np.linalg.det(s)) + len(r) * math.log(2 * math.pi))


def np_candidates(case, mean):
    """Indices of the M heaviest present components in view of `mean` (fewer when fewer are)."""
    w, mu = np.asarray(case.phd.weights), np.asarray(case.phd.means)
    seen = [i for i in range(C) if w[i] > 0 and np.hypot(*(mu[i] - mean[:2])) <= SENSOR.max_range and abs(np_h(mean, mu[i])[1]) <= SENSOR.fov_half_angle]
    return sorted(seen, key=lambda i: -w[i])[:M]


def np_pair_terms(case, prior, rows, clutter):
    """detect (M, K) with -inf outside the gate, miss (M,), for the candidate rows."""
    w, mu, p = (np.asarray(a) for a in case.phd)
    detect, miss = np.full((M, K), -np.inf), np.zeros(M)
    for r, i in enumerate(rows):
        hx, hm = np_jacobians(prior[0], mu[i])
        s = hm @ p[i] @ hm.T + hx @ prior[1] @ hx.T + case.meas_cov
        miss[r] = math.log(1 - case.detection_prob) + math.log(w[i])
        for j in range(K):
            nu = case.z[j] - np_h(prior[0], mu[i])
            nu[1] = np_wrap(nu[1])
            if case.valid[j] and nu @ np.linalg.solve(s, nu) <= CONFIG.gate:
                detect[r, j] = math.log(case.detection_prob) + math.log(w[i]) - math.log(clutter) + np_logpdf(nu, s)
    return detect, miss


def np_ipl(prior, lms, covs, zs, r, passes, tolerance):
    """Iterated posterior linearisation with the stacked (batch) Kalman update of the prior at each pass.

    Returns (mean, cov, accepted passes, last KL change, log marginal of the last accepted pass)."""
    m0, p0 = prior
    mean, cov, kl, accepted, log_marginal = m0, p0, np.inf, 0, 0.0
    for l in range(passes):
        hs, res, omegas = [], [], []
        for lm, pl, z in zip(lms, covs, zs):
            hx, hm = np_jacobians(mean, lm)
            nu = z - np_h(mean, lm) - hx @ (m0 - mean)
            nu[1] = np_wrap(nu[1])
            hs.append(hx), res.append(nu), omegas.append(hm @ pl @ hm.T + r)
        h, nu = np.vstack(hs), np.concatenate(res)
        omega = np.zeros((len(nu), len(nu)))
        for i, o in enumerate(omegas):
            omega[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = o
        s = h @ p0 @ h.T + omega
        gain = p0 @ h.T @ np.linalg.inv(s)
        new_mean, new_cov = m0 + gain @ nu, p0 - gain @ s @ gain.T
        if np.any(np.linalg.eigvalsh(new_cov) <= 0):
            break
        if l == 0:
            log_marginal = np_logpdf(nu, s)
        else:
            d = new_mean - mean
            kl = 0.5 * (np.trace(np.linalg.solve(new_cov, cov)) - 3 + d @ np.linalg.solve(new_cov, d) + math.log(np.linalg.det(new_cov) / np.linalg.det(cov)))
            log_marginal = np_logpdf(nu, s)
        mean, cov, accepted = new_mean, new_cov, accepted + 1
        if l > 0 and kl < tolerance:
            break
    return mean, cov, accepted, kl, log_marginal


def np_hypothesis(case, prior, rows, assignment, clutter, weight="posterior"):
    """(mean, cov, passes, kl, log weight) of one assignment of the candidate rows."""
    w, mu, p = (np.asarray(a) for a in case.phd)
    pairs = [(rows[r], int(assignment[r])) for r in range(len(rows)) if assignment[r] < K]
    mean, cov, passes, kl, log_marginal = np_ipl(prior, [mu[i] for i, _ in pairs], [p[i] for i, _ in pairs], [case.z[j] for _, j in pairs], case.meas_cov, CONFIG.passes, CONFIG.tolerance)
    log_w = sum(math.log(1 - case.detection_prob) + math.log(w[rows[r]]) for r in range(len(rows)) if assignment[r] >= K)
    log_w += sum(math.log(case.detection_prob) + math.log(w[i]) - math.log(clutter) for i, _ in pairs)
    if weight == "marginal":
        return mean, cov, passes, kl, log_w + log_marginal
    for i, j in pairs:
        hx, hm = np_jacobians(mean, mu[i])
        nu = case.z[j] - np_h(mean, mu[i])
        nu[1] = np_wrap(nu[1])
        log_w += np_logpdf(nu, hx @ cov @ hx.T + hm @ p[i] @ hm.T + case.meas_cov)
    return mean, cov, passes, kl, log_w


def np_mixture(case, prior, clutter):
    """Brute force: every assignment of the candidates, kept as the proposal keeps them, and the prior.

    Returns {assignment tuple (M,): (normalised log weight, mean, cov)} and the prior's normalised log weight."""
    rows = np_candidates(case, prior[0])
    detect, miss = np_pair_terms(case, prior, rows, clutter)
    scored = []
    for a in TABLE:
        cost = -sum(detect[r, a[r]] if a[r] < K else miss[r] for r in range(M) if r < len(rows))
        if len(rows) < M and any(a[r] != K + r for r in range(len(rows), M)):
            cost = np.inf  # an empty row takes only its miss column
        scored.append((tuple(a), cost))
    best = min(c for _, c in scored)
    out = {}
    for a, cost in scored:
        if np.isfinite(cost) and cost - best <= math.log(CONFIG.hypothesis_ratio) and any(c < K for c in a):
            mean, cov, _, _, log_w = np_hypothesis(case, prior, rows, a, clutter)
            out[a] = (log_w, mean, cov)
    prior_log_w = sum(miss[: len(rows)])
    total = np.logaddexp.reduce([v[0] for v in out.values()] + [prior_log_w])
    return {a: (v[0] - total, v[1], v[2]) for a, v in out.items()}, prior_log_w - total


# -- cases and the compiled chain ------------------------------------------------------------------


def make_cases(rng, n):
    """n scans: a pose, a control, 4 landmarks ahead (weights 0.4-1) and one behind, three slots
    holding two landmark measurements (from a pose drawn from the predicted density) and a clutter point."""
    cases = []
    for _ in range(n):
        pose = np.array([rng.normal(0, 2), rng.normal(0, 2), rng.uniform(-np.pi, np.pi)])
        control = np.array([rng.uniform(1.0, 3.0), rng.uniform(-0.3, 0.3)])
        q = np.diag([rng.uniform(0.2, 0.5), rng.uniform(0.02, 0.06)]) ** 2
        m_pred, p_pred = np_predict(pose, control, q)
        th = m_pred[2]
        ranges, bearings = rng.uniform(6, 20, 4), rng.uniform(-1.2, 1.2, 4)
        ahead = m_pred[:2] + ranges[:, None] * np.stack([np.cos(th + bearings), np.sin(th + bearings)], 1)
        behind = m_pred[:2] - 8.0 * np.array([np.cos(th), np.sin(th)])
        means = np.vstack([ahead, behind])
        covs = np.stack([np.diag(rng.uniform(0.02, 0.2, 2)) for _ in range(C)])
        weights = np.concatenate([rng.uniform(0.4, 1.0, 4), [0.9]])
        r = np.diag([rng.uniform(0.1, 0.3), math.radians(rng.uniform(0.5, 2.0))]) ** 2
        true_pose = rng.multivariate_normal(m_pred, p_pred)
        seen = rng.choice(4, 2, replace=False)
        z = np.stack([np_h(true_pose, rng.multivariate_normal(means[i], covs[i])) + rng.multivariate_normal(np.zeros(2), r) for i in seen])
        z = np.vstack([z, [rng.uniform(1, 30), rng.uniform(-1.5, 1.5)]])
        z[:, 1] = np_wrap(z[:, 1])
        valid = np.array([True, True, rng.random() < 0.6])
        pd = rng.uniform(0.6, 0.95)
        cases.append(Case(pose, control, q, GaussianMixture(weights, means, covs), z, valid, r, np.float64(pd)))
    return jax.tree.map(lambda *leaves: np.stack(leaves), *cases)


def clutter_intensity():
    return CLUTTER_RATE / SENSOR.measurement_space_volume()


def chain(case: Case, key):
    """The predicted pose and the whole proposal of one scan."""
    prior = rp.predict_pose(MOTION, case.pose, POSE_NOISE, case.control, case.control_cov, DT)
    return prior, rp.measurement_proposal(key, SENSOR, prior, case.phd, case.z, case.valid, case.meas_cov, case.detection_prob, clutter_intensity(), enumeration_ranked, CONFIG)




MEAN_FUNCTIONAL = np.array([1.0, -0.5, 2.0])
COV_FUNCTIONAL = np.array([[1.0, 0.3, 0.2], [0.3, 2.0, -0.4], [0.2, -0.4, 3.0]])
DIRECTIONS = np.random.default_rng(11).normal(size=(2, 2 * K + 2 * C + 3)) * 0.05
"""Two directions in (measurements (K, 2), map means (C, 2), log R scale, control (2,))."""


def moved(case: Case, theta):
    """The case moved by theta (2,) along DIRECTIONS."""
    parts = theta @ DIRECTIONS
    means = case.phd.means + parts[2 * K : 2 * K + 2 * C].reshape(C, 2)
    return case._replace(z=case.z + parts[: 2 * K].reshape(K, 2), phd=case.phd._replace(means=means), meas_cov=case.meas_cov * jnp.exp(parts[-3]), control=case.control + parts[-2:])


def moments_functional(mixture):
    """A fixed linear functional of the mixture's mean and covariance."""
    moments = rp.mixture_moments(mixture)
    return jnp.sum(moments.mean * MEAN_FUNCTIONAL) + jnp.sum(moments.cov * COV_FUNCTIONAL)


def chain_and_gradient(case: Case, key):
    """`chain`, `moments_functional` of its mixture and its derivatives along DIRECTIONS (forward mode;
    one program for all)."""

    def objective(theta):
        prior, proposal = chain(moved(case, theta), key)
        value = moments_functional(proposal.mixture)
        return value, (prior, proposal, value)

    grad, (prior, proposal, value) = jax.jacfwd(objective, has_aux=True)(jnp.zeros(2, case.z.dtype))
    return prior, proposal, (value, grad)


@jax.jit
def chain_batch(cases: Case, keys):
    """`chain_and_gradient` of each case (a `lax.map`: traced once, not batched)."""
    return jax.lax.map(lambda case_key: chain_and_gradient(*case_key), (cases, keys))


def case_at(cases, b):
    return jax.tree.map(lambda leaf: np.asarray(leaf[b]), cases)


@pytest.fixture(scope="module")
def batch():
    cases = make_cases(np.random.default_rng(3), BATCH)
    keys = jax.random.split(jax.random.PRNGKey(0), BATCH)
    return cases, keys, jax.tree.map(np.asarray, chain_batch(cases, keys))


# -- tests ---------------------------------------------------------------------------------------------


def test_the_linear_case_with_one_assignment_is_the_kalman_update():
    """World-frame relative positions (linear): the first pass is the Kalman update of the stacked
    pairs, the second changes nothing (KL 0, two passes), the "marginal" log weight is the
    association terms plus the Kalman evidence of the assigned measurements, and the reverse-mode
    derivative of the posterior mean in the measurements is the Kalman gain."""
    sensor = RelativePosition(frame="world")
    config = rp.ProposalConfig(components=M, hypothesis_weight="marginal")
    rng = np.random.default_rng(1)
    n = 4
    a = rng.normal(size=(n, 3, 3))
    pose_cov = 0.1 * (a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3))
    pose, control, q = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), np.diag([0.2, 0.1, 0.05]) ** 2
    lms = rng.uniform(-5, 5, (n, M, 2))
    lm_covs = np.stack([[np.diag(rng.uniform(0.05, 0.3, 2)) for _ in range(M)] for _ in range(n)])
    log_w = np.log(rng.uniform(0.3, 1.0, (n, M)))
    z = rng.uniform(-5, 5, (n, K, 2))
    r, pd, clutter = np.diag([0.1, 0.2]) ** 2, 0.9, 0.05
    assignment = np.array([[0, 2, K + 2], [1, K + 1, 0], [2, 1, 0], [K, K + 1, K + 2]], np.int32)

    def one(pose, pose_cov, control, lms, lm_covs, log_w, z, assignment):
        def posterior_mean(z):
            prior = rp.predict_pose(RandomWalk(), pose, pose_cov, control, q, DT)
            candidates = rp.Candidates(jnp.arange(M), jnp.ones(M, bool), log_w, lms, lm_covs, jnp.full(M, pd))
            hyps = rp.hypotheses(sensor, prior, candidates, z, r, clutter, assignment[None], jnp.ones(1, bool), config)
            return hyps.means[0], (prior, hyps)

        gain, (prior, hyps) = jax.jacrev(posterior_mean, has_aux=True)(z)
        return prior, hyps, gain

    prior, hyps, gains = jax.tree.map(np.asarray, jax.jit(jax.vmap(one))(pose, pose_cov, control, lms, lm_covs, log_w, z, assignment))
    for b in range(n):
        m0, p0 = pose[b] + control[b], pose_cov[b] + q
        np.testing.assert_allclose(prior.mean[b], m0, rtol=1e-12)
        np.testing.assert_allclose(prior.cov[b], p0, rtol=1e-12)
        pairs = [(i, j) for i, j in enumerate(assignment[b]) if j < K]
        association = sum(math.log(pd) + log_w[b, i] - math.log(clutter) for i, _ in pairs)
        association += sum(math.log(1 - pd) + log_w[b, i] for i in range(M) if assignment[b, i] >= K)
        if not pairs:
            np.testing.assert_allclose(hyps.means[b, 0], m0, rtol=1e-12)
            np.testing.assert_allclose(hyps.covs[b, 0], p0, rtol=1e-12)
            np.testing.assert_allclose(hyps.log_weights[b, 0], association, rtol=1e-12)
            continue
        h = np.vstack([np.hstack([-np.eye(2), np.zeros((2, 1))]) for _ in pairs])
        nu = np.concatenate([z[b, j] - (lms[b, i] - m0[:2]) for i, j in pairs])
        omega = np.zeros((2 * len(pairs),) * 2)
        for t, (i, _) in enumerate(pairs):
            omega[2 * t : 2 * t + 2, 2 * t : 2 * t + 2] = lm_covs[b, i] + r
        s = h @ p0 @ h.T + omega
        gain = p0 @ h.T @ np.linalg.inv(s)
        np.testing.assert_allclose(hyps.means[b, 0], m0 + gain @ nu, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(hyps.covs[b, 0], p0 - gain @ s @ gain.T, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(hyps.log_weights[b, 0], association + np_logpdf(nu, s), rtol=1e-10)
        assert hyps.passes[b, 0] == 2 and hyps.kl_change[b, 0] < 1e-10
        expected = np.zeros((3, K, 2))
        for t, (_, j) in enumerate(pairs):
            expected[:, j] = gain[:, 2 * t : 2 * t + 2]
        np.testing.assert_allclose(gains[b], expected, rtol=1e-9, atol=1e-12)  # reverse mode: d mean / d z = Kalman gain


def test_predicted_pose_and_pair_terms_match_numpy(batch):
    cases, _, (prior, proposal, _) = batch
    terms = proposal.terms
    for b in range(BATCH):
        case = case_at(cases, b)
        m0, p0 = np_predict(case.pose, case.control, case.control_cov)
        np.testing.assert_allclose(prior.mean[b], m0, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(prior.cov[b], p0, rtol=1e-6, atol=1e-14)
        rows = np_candidates(case, m0)
        assert list(proposal.candidates.index[b][: len(rows)]) == rows and not proposal.candidates.valid[b][len(rows) :].any()
        detect, miss = np_pair_terms(case, (prior.mean[b], prior.cov[b]), rows, clutter_intensity())
        np.testing.assert_array_equal(terms.gated[b], np.isfinite(detect))
        np.testing.assert_allclose(np.where(terms.gated[b], terms.detect[b], 0.0), np.where(np.isfinite(detect), detect, 0.0), rtol=1e-10)
        np.testing.assert_allclose(terms.miss[b], miss, rtol=1e-12)
    assert terms.gated.any(axis=(1, 2)).all() and not terms.gated.all()


def test_the_linearisation_converges_to_the_numpy_iterated_update(batch):
    """Every kept hypothesis: the IPL mean, covariance, pass count and KL change of a NumPy IPL with
    stacked updates; it converges (KL change below the tolerance within L passes), and the
    iteration matters (some hypotheses take more than two passes)."""
    cases, _, (prior, proposal, _) = batch
    assignments = proposal.hypotheses.assignments
    hyps = proposal.hypotheses
    checked = 0
    for b in range(BATCH):
        case = case_at(cases, b)
        rows = list(proposal.candidates.index[b][proposal.candidates.valid[b]])
        for j in np.flatnonzero(hyps.kept[b]):
            mean, cov, passes, kl, _ = np_hypothesis(case, (prior.mean[b], prior.cov[b]), rows, assignments[b, j], clutter_intensity())
            np.testing.assert_allclose(hyps.means[b, j], mean, rtol=1e-9, atol=1e-10)
            np.testing.assert_allclose(hyps.covs[b, j], cov, rtol=1e-7, atol=1e-13)
            assert hyps.passes[b, j] == passes
            np.testing.assert_allclose(hyps.kl_change[b, j], kl, rtol=1e-6, atol=1e-9)  # a difference of O(1) terms
            checked += 1
    kept = hyps.kept
    assert checked >= 2 * BATCH
    assert (hyps.kl_change[kept] < CONFIG.tolerance).all() and (hyps.passes[kept] <= CONFIG.passes).all()
    assert (hyps.passes[kept] > 2).any()


def test_mixture_weights_equal_brute_force_over_all_assignments(batch):
    """The normalised weights, means and covariances of the mixture, against every assignment of the
    3 x 3 problem enumerated in NumPy (threshold 1e3, the all-missed assignment as the prior)."""
    cases, _, (prior, proposal, _) = batch
    assignments = proposal.hypotheses.assignments
    mixture = proposal.mixture
    for b in range(BATCH):
        reference, prior_log_w = np_mixture(case_at(cases, b), (prior.mean[b], prior.cov[b]), clutter_intensity())
        found = {tuple(assignments[b, j]): j for j in np.flatnonzero(proposal.hypotheses.kept[b])}
        assert set(found) == set(reference)
        for a, (log_w, mean, cov) in reference.items():
            j = found[a]
            np.testing.assert_allclose(mixture.log_weights[b, j], log_w, rtol=1e-8, atol=1e-9)
            np.testing.assert_allclose(mixture.means[b, j], mean, rtol=1e-9, atol=1e-10)
            np.testing.assert_allclose(mixture.covs[b, j], cov, rtol=1e-7, atol=1e-13)
        np.testing.assert_allclose(mixture.log_weights[b, -1], prior_log_w, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(mixture.means[b, -1], prior.mean[b])
        assert np.isneginf(mixture.log_weights[b, :-1][~proposal.hypotheses.kept[b]]).all()
    np.testing.assert_allclose(np.logaddexp.reduce(mixture.log_weights, axis=1), 0.0, atol=1e-12)
    assert (np.sum(proposal.hypotheses.kept, axis=1) >= 2).any()


def mixture_of(weights, means, covs):
    return rp.ProposalMixture(jnp.log(jnp.asarray(weights)), jnp.asarray(means), jnp.asarray(covs))


def np_moments(weights, means, covs):
    mean = weights @ means
    dev = means - mean
    return mean, np.einsum("j,jab->ab", weights, covs) + np.einsum("j,ja,jb->ab", weights, dev, dev)


def test_draws_match_the_mixture_and_the_weights_correct_to_the_prior():
    """20000 draws of one vmapped call: the component frequencies, the empirical mean and covariance
    of the mixture; exp(correction) = prior / proposal averages 1 (importance weights); the
    correction of a draw equals NumPy's."""
    weights = np.array([0.45, 0.25, 0.1, 0.2])
    means = np.array([[1.0, 0.5, 0.1], [1.4, 0.2, 0.15], [0.8, 0.9, 0.05], [1.1, 0.4, 0.1]])
    a = np.random.default_rng(5).normal(size=(4, 3, 3))
    covs = 0.01 * (a @ np.swapaxes(a, 1, 2) + 0.2 * np.eye(3))
    covs[-1] *= 4.0
    prior = Gaussian(jnp.asarray(means[-1]), jnp.asarray(covs[-1]))
    mixture = mixture_of(weights, means, covs)
    n = 20000
    keys = jax.random.split(jax.random.PRNGKey(7), n)
    draws = jax.tree.map(np.asarray, jax.jit(jax.vmap(rp.sample_proposal, (0, None, None)))(keys, prior, mixture))
    freq = np.bincount(draws.component, minlength=4) / n
    assert np.all(np.abs(freq - weights) <= 4 * np.sqrt(weights * (1 - weights) / n))
    mean, cov = np_moments(weights, means, covs)
    assert np.all(np.abs(draws.pose.mean(0) - mean) <= 4 * np.sqrt(np.diag(cov) / n))
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    np.testing.assert_allclose(np.cov(draws.pose.T), cov, atol=0.06 * scale.max(), rtol=0.06)
    ratio = np.exp(draws.log_weight_correction)
    assert abs(ratio.mean() - 1.0) < 4 * ratio.std() / np.sqrt(n)
    for t in range(3):
        x = draws.pose[t]
        log_q = np.logaddexp.reduce([math.log(w) + np_logpdf(x - m, p) for w, m, p in zip(weights, means, covs)])
        np.testing.assert_allclose(draws.log_weight_correction[t], np_logpdf(x - means[-1], covs[-1]) - log_q, rtol=1e-10, atol=1e-12)
    moments = rp.mixture_moments(mixture)
    np.testing.assert_allclose(np.asarray(moments.mean), mean, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(moments.cov), cov, rtol=1e-12)


def test_a_scan_without_measurements_gives_the_prior_and_no_correction(batch):
    cases, keys, _ = batch
    empty = cases._replace(valid=np.zeros_like(cases.valid))
    prior, proposal, _ = jax.tree.map(np.asarray, chain_batch(empty, keys))
    assert not proposal.hypotheses.kept.any()
    np.testing.assert_array_equal(proposal.mixture.log_weights[:, -1], 0.0)
    np.testing.assert_array_equal(proposal.sample.log_weight_correction, 0.0)
    np.testing.assert_array_equal(proposal.sample.component, TABLE.shape[0])


def test_the_gradient_of_the_mixture_moments_matches_finite_differences(batch):
    """d/dtheta of the mixture moments (through the hypotheses' weights, means and covariances)
    along two random directions in (measurements, map means, log R scale, control), against
    central differences of the compiled chain; the functional computed eagerly equals the compiled one."""
    cases, keys, (_, proposal, (values, grads)) = batch
    mixture = jax.tree.map(lambda leaf: leaf[0], proposal.mixture)
    np.testing.assert_allclose(float(moments_functional(mixture)), values[0], rtol=1e-13)  # eager = jit
    h = 1e-5
    thetas = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    for b in (0, 1):
        steps = [moved(case_at(cases, b), theta) for theta in thetas] + [case_at(cases, b)] * (BATCH - len(thetas))
        stacked = jax.tree.map(lambda *leaves: np.stack(leaves), *steps)
        mixture = jax.tree.map(np.asarray, chain_batch(stacked, jnp.stack([keys[b]] * BATCH))[1].mixture)
        values = []
        for t in range(len(thetas)):
            mean, cov = np_moments(np.exp(mixture.log_weights[t]), mixture.means[t], mixture.covs[t])
            values.append(mean @ MEAN_FUNCTIONAL + np.sum(cov * COV_FUNCTIONAL))
        fd = np.array([values[0] - values[1], values[2] - values[3]]) / (2 * h)
        np.testing.assert_allclose(grads[b], fd, rtol=1e-5, atol=1e-8)
        assert np.all(np.abs(grads[b]) > 1e-6)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="hypothesis_weight"):
        rp.ProposalConfig(hypothesis_weight="joint")
    with pytest.raises(ValueError, match="passes"):
        rp.ProposalConfig(passes=-1)
    with pytest.raises(ValueError, match="hypothesis_ratio"):
        rp.ProposalConfig(hypothesis_ratio=0.5)


def test_the_compiled_chain_holds_no_custom_call(batch):
    """No LAPACK (or any other custom call) in the program of the whole proposal and its gradient."""
    cases, keys, _ = batch
    assert "custom_call" not in chain_batch.lower(cases, keys).as_text()
