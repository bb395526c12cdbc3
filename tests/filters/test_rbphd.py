"""GM-PHD map (against the Kalman filter, Eq. 21 and the plain greedy reduction) and RB-PHD-SLAM."""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam import mc
from jaxslam.baselines import numpy_rbphd
from jaxslam.filters import gmphd
from jaxslam.filters import rbphd as rb
from jaxslam.filters.gmphd import GaussianMixture
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition
from jaxslam.models.sensors import clutter_intensity
from jaxslam.particles.gaussian import sample_motions
from jaxslam.sim import get_scenario
from jaxslam.types import Gaussian, Observations

SENSOR = RangeBearing(max_range=10.0)
R = np.diag([0.1, math.radians(1.0)]) ** 2
reduce_jit = jax.jit(gmphd.reduce, static_argnums=(1, 4))
update_jit = jax.jit(gmphd.update, static_argnums=0)


def random_covs(rng, n, scale):
    a = rng.normal(size=(n, 2, 2))
    return scale * (a @ np.swapaxes(a, -1, -2) + 0.2 * np.eye(2))


def random_mixture(rng, n, spread=3.0, scale=0.05, empty=0):
    """n components in a spread x spread box, a few with weight below 1e-3 and `empty` empty slots."""
    w = rng.exponential(0.3, n) * (rng.random(n) > 0.15)
    mu, p = rng.uniform(0.0, spread, (n, 2)), random_covs(rng, n, scale)
    w[n - empty :], mu[n - empty :], p[n - empty :] = 0.0, 0.0, 0.0
    return GaussianMixture(jnp.asarray(w), jnp.asarray(mu), jnp.asarray(p))


def reference_reduce(mixture, capacity, prune, merge, metric="candidate"):
    """Vo and Ma's pruning and merging, written plainly (NumPy): (weights, means, covs) padded to capacity.
    The merge distance in the candidate's covariance, or the cluster head's (metric="head")."""
    w, mu, p = (np.asarray(a) for a in mixture)
    remaining = [i for i in range(len(w)) if w[i] > prune]
    merged = []
    while remaining:
        j = max(remaining, key=lambda i: (w[i], -i))  # the heaviest, the first on ties
        close = [i for i in remaining if (mu[i] - mu[j]) @ np.linalg.solve(p[j if metric == "head" else i], mu[i] - mu[j]) <= merge]
        weight = w[close].sum()
        mean = (w[close, None] * mu[close]).sum(0) / weight
        dev = mean - mu[close]
        cov = (w[close, None, None] * (p[close] + dev[:, :, None] * dev[:, None, :])).sum(0) / weight
        merged.append((weight, mean, cov))
        remaining = [i for i in remaining if i not in close]
    merged = sorted(merged, key=lambda c: -c[0])[:capacity]  # stable: the earlier pick on ties
    out = (np.zeros(capacity), np.zeros((capacity, 2)), np.zeros((capacity, 2, 2)))
    for k, (weight, mean, cov) in enumerate(merged):
        out[0][k], out[1][k], out[2][k] = weight, mean, cov
    return out


def test_certain_detection_without_clutter_is_the_kalman_update():
    sensor = RelativePosition(frame="world")
    pose = jnp.array([1.0, -2.0, 0.4])
    m0, p0 = np.array([3.0, 1.5]), np.array([[0.5, 0.1], [0.1, 0.3]])
    r = np.array([[0.04, 0.01], [0.01, 0.09]])
    z = np.array([2.3, 3.1])
    prior = GaussianMixture(jnp.ones(1), jnp.asarray(m0[None]), jnp.asarray(p0[None]))
    scan_z = jnp.zeros((3, 2)).at[1].set(z)
    out = update_jit(sensor, pose, prior, scan_z, jnp.array([False, True, False]), jnp.asarray(r), 1.0, 0.0)

    s = p0 + r
    gain = p0 @ np.linalg.inv(s)
    mean = m0 + gain @ (z - (m0 - np.asarray(pose[:2])))
    cov = (np.eye(2) - gain) @ p0
    w = np.asarray(out.mixture.weights)
    assert w.shape == (4,) and w[0] == 0.0  # undetected part (1 - P_D) w
    np.testing.assert_allclose(w, [0.0, 0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(out.mixture.means[2], mean, atol=1e-12)
    np.testing.assert_allclose(out.mixture.covs[2], cov, atol=1e-12)
    assert float(out.predicted_mass) == 1.0 and abs(float(out.updated_mass) - 1.0) < 1e-15


def test_update_weights_follow_the_phd_corrector():
    """Eq. 21 with two components (one outside the range), three measurements, P_D 0.8 and clutter."""
    pose = jnp.array([0.5, -0.2, 0.3])
    mu = np.array([[3.0, 1.0], [2.0, 2.5], [30.0, 0.0]])
    p = np.stack([0.04 * np.eye(2), np.array([[0.09, 0.02], [0.02, 0.05]]), 0.04 * np.eye(2)])
    w = np.array([0.9, 0.6, 0.7])
    z = np.asarray(jax.vmap(SENSOR.h, (None, 0))(pose, jnp.asarray(mu[:2]))) + np.array([[0.05, -0.01], [-0.1, 0.02]])
    z = np.concatenate([z, [[4.0, -1.0]]])
    pd, kappa = 0.8, 0.05
    out = update_jit(SENSOR, pose, GaussianMixture(*map(jnp.asarray, (w, mu, p))), jnp.asarray(z), jnp.ones(3, bool), jnp.asarray(R), pd, kappa)

    pds = np.array([pd, pd, 0.0])  # the third component is beyond 10 m
    q, maha = np.zeros((3, 3)), np.zeros((3, 3))
    for j in range(3):
        hm = np.asarray(SENSOR.jacobians(pose, jnp.asarray(mu[j]))[1])
        s = hm @ p[j] @ hm.T + R
        for k in range(3):
            nu = np.asarray(SENSOR.residual(jnp.asarray(z[k]), SENSOR.h(pose, jnp.asarray(mu[j]))))
            maha[j, k] = nu @ np.linalg.solve(s, nu)
            q[j, k] = math.exp(-0.5 * maha[j, k]) / (2 * math.pi * math.sqrt(np.linalg.det(s)))
    detected = (pds * w)[:, None] * q / (kappa + ((pds * w)[:, None] * q).sum(0))
    np.testing.assert_allclose(out.mixture.weights, np.concatenate([(1 - pds) * w, detected.T.ravel()]), rtol=1e-10)
    np.testing.assert_allclose(out.updated_mass, (1 - pds) @ w + detected.sum(), rtol=1e-12)
    assert float(out.predicted_mass) == pytest.approx(w.sum())
    np.testing.assert_array_equal(out.associated, [True, True, True])  # no gate: every in-view component gates every measurement

    # gated at 9: q = 0 for the pairs farther than 3 sigma; a measurement no in-view component gates is unassociated
    q_gated = np.where(maha <= 9.0, q, 0.0)
    assert 0 < np.sum(q_gated[:2] > 0) < 6  # some pairs in view are gated out, some not
    gated = update_jit(SENSOR, pose, GaussianMixture(*map(jnp.asarray, (w, mu, p))), jnp.asarray(z), jnp.ones(3, bool), jnp.asarray(R), pd, kappa, 9.0)
    detected = (pds * w)[:, None] * q_gated / (kappa + ((pds * w)[:, None] * q_gated).sum(0))
    np.testing.assert_allclose(gated.mixture.weights, np.concatenate([(1 - pds) * w, detected.T.ravel()]), rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(gated.denominators, kappa + ((pds * w)[:, None] * q_gated).sum(0), rtol=1e-12)
    np.testing.assert_array_equal(gated.associated, np.any((maha <= 9.0) & (pds > 0)[:, None], axis=0))
    assert not np.all(gated.associated)


def simulate_static_scans(rng, pose, landmarks, pd, rate, scans, slots):
    """Range-bearing scans of `landmarks` from a fixed pose: detections with probability pd, Poisson clutter."""
    noise = np.sqrt(np.diag(R))
    for _ in range(scans):
        zs = [np.asarray(SENSOR.h(pose, jnp.asarray(m))) + rng.normal(0.0, noise) for m in landmarks if rng.random() < pd]
        zs += [[rng.uniform(0.0, 10.0), rng.uniform(-math.pi, math.pi)] for _ in range(rng.poisson(rate))]
        z = np.zeros((slots, 2))
        z[: len(zs)] = zs[:slots]
        yield jnp.asarray(z), jnp.arange(slots) < len(zs)


@pytest.mark.parametrize("pd,mean_tol,max_tol", [(1.0, 0.05, 0.2), (0.9, 0.3, 2.0)])
def test_phd_mass_tracks_the_landmark_count_on_a_static_scene(pd, mean_tol, max_tol):
    """Known static pose, five landmarks in view, two clutter points per scan.
    With P_D = 1 every landmark holds weight 1; with P_D = 0.9 a landmark's
    weight is 1/(1 - 0.1) after a detection and 0.1 of that after a miss,
    1 on average, so the mass averages 5."""
    pose = jnp.array([0.0, 0.0, 0.3])
    landmarks = np.array([[3.0, 1.0], [-4.0, 2.0], [0.5, -6.0], [6.0, 5.0], [-2.0, -3.0]])
    kappa = clutter_intensity(SENSOR, 2.0)

    @jax.jit
    def scan(mixture, last_z, last_valid, z, valid):
        born = gmphd.birth_mixture(SENSOR, pose, last_z, last_valid, jnp.asarray(R), 0.01)
        updated = gmphd.update(SENSOR, pose, gmphd.concatenate(mixture, born), z, valid, jnp.asarray(R), pd, kappa)
        return gmphd.reduce(updated.mixture, 20, 1e-5, 4.0).mixture

    mixture, last = gmphd.empty_mixture(20), (jnp.zeros((12, 2)), jnp.zeros(12, bool))
    masses = []
    for z, valid in simulate_static_scans(np.random.default_rng(0), pose, landmarks, pd, 2.0, 40, 12):
        mixture, last = scan(mixture, *last, z, valid), (z, valid)
        masses.append(float(gmphd.mixture_mass(mixture)))
    masses = np.array(masses[5:])
    assert abs(masses.mean() - 5.0) < mean_tol and np.abs(masses - 5.0).max() < max_tol
    active = np.asarray(gmphd.extract(mixture))
    assert active.sum() == round(masses[-1])
    # the five heaviest components sit on the five landmarks (weights are sorted)
    heaviest = np.asarray(mixture.means[:5])
    distance = np.linalg.norm(heaviest[:, None] - landmarks[None], axis=-1)
    assert np.all(distance.min(1) < 0.1) and len(set(distance.argmin(1))) == 5


@pytest.mark.parametrize(
    "seed,size,capacity,empty,loop,capped,metric",
    [
        (0, 30, 30, 3, "all", False, "candidate"),
        (1, 30, 6, 0, "all", True, "candidate"),
        (2, 200, 60, 10, "all", False, "candidate"),
        (3, 200, 8, 20, "all", True, "candidate"),
        (4, 200, 30, 150, "short", False, "candidate"),
        (5, 200, 12, 170, "short", True, "candidate"),
        (6, 30, 8, 3, "all", True, "head"),
    ],
)
def test_reduce_equals_the_plain_greedy_algorithm(seed, size, capacity, empty, loop, capped, metric):
    """Random mixtures (merge threshold 4, prune 1e-3) through both loops: over
    all components (size <= 2 capacity, or more than 2 capacity survivors) and
    over the survivors alone; with and without the capacity cap; with a tie;
    the distance in the candidate's or the cluster head's metric."""
    rng = np.random.default_rng(seed)
    mixture = random_mixture(rng, size, empty=empty)
    mixture = mixture._replace(weights=mixture.weights.at[5].set(mixture.weights[9]))  # a tie: the first is picked
    survivors = int(np.sum(np.asarray(mixture.weights) > 1e-3))
    assert (size > 2 * capacity and survivors <= 2 * capacity) == (loop == "short")
    out = reduce_jit(mixture, capacity, 1e-3, 4.0, metric)
    want = reference_reduce(mixture, capacity, 1e-3, 4.0, metric)
    np.testing.assert_allclose(out.mixture.weights, want[0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.mixture.means, want[1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out.mixture.covs, want[2], rtol=1e-9, atol=1e-12)
    assert int(np.sum(want[0] > 0)) < survivors  # something was merged
    kept_mass = np.asarray(mixture.weights)[np.asarray(mixture.weights) > 1e-3].sum()
    np.testing.assert_allclose(float(out.capped_mass), kept_mass - want[0].sum(), atol=1e-12)
    assert (float(out.capped_mass) > 1e-12) == capped
    assert int(out.capped_components) == int(np.sum(reference_reduce(mixture, 10 * size, 1e-3, 4.0, metric)[0] > 0)) - int(np.sum(want[0] > 0))


def test_merge_preserves_mass_and_moments_and_prune_drops_only_light_components():
    rng = np.random.default_rng(5)
    # two tight clusters far apart: merging keeps each cluster's mass, mean and second moment
    centres = np.array([[0.0, 0.0], [10.0, 5.0]])
    mu = np.repeat(centres, 4, axis=0) + rng.normal(0.0, 0.05, (8, 2))
    p = random_covs(rng, 8, 0.01)
    w = rng.uniform(0.2, 1.0, 8)
    out = reduce_jit(GaussianMixture(*map(jnp.asarray, (w, mu, p))), 5, 0.0, 16.0).mixture
    assert np.count_nonzero(np.asarray(out.weights)) == 2
    np.testing.assert_allclose(out.weights.sum(), w.sum(), rtol=1e-14)
    heavier_first = [slice(0, 4), slice(4, 8)] if w[:4].sum() > w[4:].sum() else [slice(4, 8), slice(0, 4)]
    for k, idx in enumerate(heavier_first):
        wc, mc_, pc = w[idx], mu[idx], p[idx]
        np.testing.assert_allclose(out.weights[k], wc.sum(), rtol=1e-14)
        np.testing.assert_allclose(out.means[k], wc @ mc_ / wc.sum(), rtol=1e-13)
        second = np.einsum("n,nij->ij", wc, pc + mc_[:, :, None] * mc_[:, None, :]) / wc.sum()
        np.testing.assert_allclose(out.covs[k] + np.outer(out.means[k], out.means[k]), second, rtol=1e-11)

    # far-apart components, nothing merges: exactly those above the threshold stay
    mu = np.stack([np.arange(8) * 10.0, np.zeros(8)], 1)
    w = np.array([0.5, 1e-4, 0.2, 2e-3, 1e-3, 0.9, 0.0, 5e-3])
    out = reduce_jit(GaussianMixture(jnp.asarray(w), jnp.asarray(mu), jnp.asarray(random_covs(rng, 8, 0.01))), 8, 1e-3, 4.0).mixture
    keep = w > 1e-3
    np.testing.assert_array_equal(out.weights, np.concatenate([np.sort(w[keep])[::-1], np.zeros(8 - keep.sum())]))
    np.testing.assert_array_equal(np.sort(np.asarray(out.means[: keep.sum(), 0])), mu[keep, 0])
    assert np.all(np.asarray(out.covs[keep.sum() :]) == 0.0)


def test_reduce_gradients_are_finite_and_match_finite_differences():
    rng = np.random.default_rng(6)
    mixture = random_mixture(rng, 30, empty=5)

    @jax.jit
    def loss(w, mu):
        out = gmphd.reduce(GaussianMixture(w, mu, mixture.covs), 10, 1e-3, 4.0).mixture
        return jnp.sum(out.weights * jnp.sin(out.means[:, 0])) + jnp.sum(out.covs[:, 0, 1] * out.weights)

    gw, gm = jax.jit(jax.grad(loss, argnums=(0, 1)))(mixture.weights, mixture.means)
    assert np.all(np.isfinite(gw)) and np.all(np.isfinite(gm))
    assert np.all(np.asarray(gw)[-5:] == 0.0)  # empty slots
    h = 1e-6
    for i in (0, 3, 7):
        e = jnp.zeros(30).at[i].set(h)
        fd = (loss(mixture.weights + e, mixture.means) - loss(mixture.weights - e, mixture.means)) / (2 * h)
        np.testing.assert_allclose(gw[i], fd, rtol=1e-6, atol=1e-9)
        e = jnp.zeros((30, 2)).at[i, 0].set(h)
        fd = (loss(mixture.weights, mixture.means + e) - loss(mixture.weights, mixture.means - e)) / (2 * h)
        np.testing.assert_allclose(gm[i, 0], fd, rtol=1e-6, atol=1e-9)


# ---- RB-PHD-SLAM ----

MAP = np.array([[4.0, 1.0], [2.0, -3.0], [-3.0, 2.5], [-1.0, -4.0], [5.0, -2.0], [3.0, 5.0]])
SMALL_SENSOR = RangeBearing(max_range=8.0)
SMALL = rb.RBPHDConfig(RandomWalk(), SMALL_SENSOR, 1.0, num_particles=4, capacity=8, slots=6)
SMALL_PARAMS = rb.make_params(np.diag([0.05, 0.05, 0.01]) ** 2, R, 0.9, 1.0, 0.02, SMALL)


def small_scans(steps=4, slots=6, seed=0, first=1):
    """Observations of MAP from a random walk at (0.5, -0.2, 0.3) + t (0.2, 0.1, 0.05), t = first, first + 1, ...,
    with noise and one clutter point."""
    rng = np.random.default_rng(seed)
    control = np.array([0.2, 0.1, 0.05])
    out = []
    for t in range(steps):
        pose = np.array([0.5, -0.2, 0.3]) + (t + first) * control
        seen = [m for m in MAP if rng.random() < 0.9 and bool(SMALL_SENSOR.in_view(jnp.asarray(pose), jnp.asarray(m)))][: slots - 1]
        z = [np.asarray(SMALL_SENSOR.h(jnp.asarray(pose), jnp.asarray(m))) + rng.normal(0.0, np.sqrt(np.diag(R))) for m in seen]
        z.append([rng.uniform(0.0, 8.0), rng.uniform(-math.pi, math.pi)])
        padded = np.zeros((slots, 2))
        padded[: len(z)] = z
        out.append(Observations(jnp.asarray(padded), jnp.arange(slots) < len(z), jnp.full(slots, -1, jnp.int32)))
    return jnp.asarray(control), out


SMALL_PRIOR = Gaussian(jnp.array([0.5, -0.2, 0.3]), jnp.diag(jnp.array([0.01, 0.01, 1e-4])))
SINGLE = dataclasses.replace(SMALL, weighting="single_feature")
EMPTY = dataclasses.replace(SMALL, weighting="empty_map")
step_jit = jax.jit(rb.step, static_argnames="config")
correct_one = jax.jit(rb.correct, static_argnames="config")
birth_jit = jax.jit(gmphd.birth_mixture, static_argnums=0)
landmark_jacobian = jax.jit(jax.jacfwd(SMALL_SENSOR.h, argnums=1))
sensor_h, sensor_residual, sensor_in_view = jax.jit(SMALL_SENSOR.h), jax.jit(SMALL_SENSOR.residual), jax.jit(SMALL_SENSOR.in_view)


@functools.partial(jax.jit, static_argnames="config")
def correct_all(params, poses, state, obs, *, config):
    """`rb.correct` vmapped over the particles of `state` at the given poses."""
    p = state.particles
    per_particle = functools.partial(rb.correct, config=config)
    return jax.vmap(per_particle, (None, 0, 0, 0, None, 0, None))(params, poses, p.scan_pose, p.phd, state.last_z, p.birth, obs)


@functools.lru_cache(maxsize=None)
def filtered_state(config):
    """The filter after three scans of `small_scans` (its maps hold components)."""
    control, scans = small_scans(3)
    state = rb.init(SMALL_PARAMS, SMALL_PRIOR, config, jax.random.PRNGKey(0))
    for t, obs in enumerate(scans):
        state, _ = step_jit(SMALL_PARAMS, state, control, obs, jax.random.PRNGKey(t), config=config)
    return state


@pytest.mark.slow
def test_jit_equals_eager():
    control, scans = small_scans(4)
    state = filtered_state(SINGLE)
    jit_state, jit_out = step_jit(SMALL_PARAMS, state, control, scans[3], jax.random.PRNGKey(10), config=SINGLE)
    with jax.disable_jit():
        eager_state, eager_out = rb.step(SMALL_PARAMS, state, control, scans[3], jax.random.PRNGKey(10), config=SINGLE)
    for got, want in zip(jax.tree.leaves((jit_state, jit_out)), jax.tree.leaves((eager_state, eager_out))):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.all(np.asarray(jit_state.particles.phd.weights).sum(1) > 2.0)


def test_vmap_over_particles_equals_a_loop_and_weights_follow_the_strategies():
    assert SMALL.weighting == "cluster"
    control, scans = small_scans(4)
    obs = scans[3]
    state = filtered_state(SINGLE)
    p = state.particles
    poses = p.pose + control
    batched = correct_all(SMALL_PARAMS, poses, state, obs, config=SINGLE)
    for i in range(SMALL.num_particles):
        single = correct_one(SMALL_PARAMS, poses[i], p.scan_pose[i], jax.tree.map(lambda a: a[i], p.phd), state.last_z, p.birth[i], obs, config=SINGLE)
        for got, want in zip(jax.tree.leaves(jax.tree.map(lambda a: a[i], batched)), jax.tree.leaves(single)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)

    # the weights against the formulas, from the unreduced PHDs
    n_z, kappa, rate = int(obs.valid.sum()), float(clutter_intensity(SMALL_SENSOR, 1.0)), 1.0
    _, empty = correct_all(SMALL_PARAMS, poses, state, obs, config=EMPTY)
    np.testing.assert_allclose(empty.log_weight, n_z * math.log(kappa) - rate + empty.updated_mass - empty.predicted_mass, rtol=1e-12)
    _, corr = batched
    _, cluster = correct_all(SMALL_PARAMS, poses, state, obs, config=SMALL)
    np.testing.assert_allclose(corr.updated_mass, empty.updated_mass, rtol=1e-14)

    def density(mix, x):
        w, mu, c = (np.asarray(a) for a in mix)
        d = x - mu
        present = np.flatnonzero(w > 0)
        return sum(w[k] * math.exp(-0.5 * d[k] @ np.linalg.solve(c[k], d[k])) / (2 * math.pi * math.sqrt(np.linalg.det(c[k]))) for k in present)

    births = []
    for i in range(SMALL.num_particles):
        born = birth_jit(SMALL_SENSOR, p.scan_pose[i], state.last_z, p.birth[i], SMALL_PARAMS.meas_cov, SMALL_PARAMS.birth_weight)
        predicted = gmphd.concatenate(jax.tree.map(lambda a: a[i], p.phd), born)
        updated = update_jit(SMALL_SENSOR, poses[i], predicted, obs.z, obs.valid, SMALL_PARAMS.meas_cov, SMALL_PARAMS.detection_prob, kappa, rb.GATE).mixture
        m = np.asarray(updated.means[int(np.argmax(updated.weights))])
        pd = 0.9 * bool(sensor_in_view(poses[i], jnp.asarray(m)))
        r = np.asarray(SMALL_PARAMS.meas_cov)
        g = 0.0
        for z in np.asarray(obs.z)[np.asarray(obs.valid)]:
            nu = np.asarray(sensor_residual(jnp.asarray(z), sensor_h(poses[i], jnp.asarray(m))))
            g += math.exp(-0.5 * nu @ np.linalg.solve(r, nu)) / (2 * math.pi * math.sqrt(np.linalg.det(r)))
        log_set = n_z * math.log(kappa) - rate + math.log(1 - pd + pd * g / kappa)
        ratio = math.log(density(predicted, m) / density(updated, m))
        np.testing.assert_allclose(corr.log_weight[i], log_set + ratio + corr.updated_mass[i] - corr.predicted_mass[i], rtol=1e-9)

        # cluster: -lambda - sum_j P_D,j w_j + sum_z log(c + sum_j P_D,j w_j N(z; h(mu_j), H_j P_j H_j^T + R)), the pairs
        # within the gate; the measurements no in-view component gates give the next scan's births
        w, mu, cov = (np.asarray(a) for a in predicted)
        expected, per_z, gated = 0.0, np.full(n_z, kappa), np.zeros(n_z, bool)
        for j in np.flatnonzero(w > 0):
            pd_j = 0.9 * bool(sensor_in_view(poses[i], jnp.asarray(mu[j])))
            expected += pd_j * w[j]
            h_m = np.asarray(landmark_jacobian(poses[i], jnp.asarray(mu[j])))
            s_j = h_m @ cov[j] @ h_m.T + r
            for k, z in enumerate(np.asarray(obs.z)[np.asarray(obs.valid)]):
                nu = np.asarray(sensor_residual(jnp.asarray(z), sensor_h(poses[i], jnp.asarray(mu[j]))))
                maha = nu @ np.linalg.solve(s_j, nu)
                if maha <= rb.GATE:
                    per_z[k] += pd_j * w[j] * math.exp(-0.5 * maha) / (2 * math.pi * math.sqrt(np.linalg.det(s_j)))
                    gated[k] |= pd_j > 0
        np.testing.assert_allclose(cluster.log_weight[i], -rate - expected + np.sum(np.log(per_z)), rtol=1e-9)
        births.append(np.asarray(corr.birth[i])[np.asarray(obs.valid)])
        np.testing.assert_array_equal(births[-1], ~gated)
        np.testing.assert_array_equal(np.asarray(corr.birth[i])[~np.asarray(obs.valid)], False)
    births = np.array(births)
    assert births.any() and not births.all()  # some measurements give a birth, some do not


def test_a_birth_comes_only_from_a_measurement_no_in_view_component_gates():
    """A map of one landmark and a scan of it and of a point far from it: only the far
    point gives a birth at the next scan, at the inverse sensor model of the pose where
    the scan was taken, weight `birth_weight` (births="all" against the NumPy reference:
    tests/test_bench_rbphd.py)."""
    pose = jnp.array([0.5, -0.2, 0.3])
    landmark = np.array([4.0, 1.0])
    phd = GaussianMixture(jnp.zeros(8).at[0].set(1.0), jnp.zeros((8, 2)).at[0].set(landmark), jnp.zeros((8, 2, 2)).at[0].set(0.01 * jnp.eye(2)))
    z = np.zeros((6, 2))
    z[0] = np.asarray(sensor_h(pose, jnp.asarray(landmark))) + [0.05, -0.01]
    z[1] = [6.0, -2.0]  # about 7 m from the landmark
    scan = Observations(jnp.asarray(z), jnp.arange(6) < 2, jnp.full(6, -1, jnp.int32))
    nothing = scan._replace(valid=jnp.zeros(6, bool))
    mapped, first = correct_one(SMALL_PARAMS, pose, pose, phd, jnp.zeros((6, 2)), jnp.zeros(6, bool), scan, config=SINGLE)
    np.testing.assert_array_equal(first.birth, [False, True, False, False, False, False])
    after, _ = correct_one(SMALL_PARAMS, pose, pose, mapped, scan.z, first.birth, nothing, config=SINGLE)
    w = np.asarray(after.weights)
    assert np.count_nonzero(w) == 2  # the landmark and the far point's birth, each missed once (1 - P_D)
    born = numpy_rbphd.birth(SMALL_SENSOR, np.asarray(pose), z[1:2], R, 0.02)
    k = int(np.flatnonzero(w > 0)[np.argmin(w[w > 0])])
    np.testing.assert_allclose(w[k], 0.1 * 0.02, rtol=1e-12)
    np.testing.assert_allclose(after.means[k], born.means[0], rtol=1e-12)
    np.testing.assert_allclose(after.covs[k], born.covs[0], rtol=1e-10)


def test_the_initial_scan_is_taken_at_the_prior_poses_and_gives_the_first_births():
    config = dataclasses.replace(SMALL, initial_scan=True, ess_threshold=0.0)
    control, scans = small_scans(2)
    start = rb.init(SMALL_PARAMS, SMALL_PRIOR, config, jax.random.PRNGKey(0))
    assert not bool(start.started)
    first, out = step_jit(SMALL_PARAMS, start, control, scans[0], jax.random.PRNGKey(1), config=config)
    np.testing.assert_array_equal(first.particles.pose, start.particles.pose)  # the control is not applied
    np.testing.assert_array_equal(first.particles.scan_pose, start.particles.pose)
    np.testing.assert_array_equal(first.particles.birth, np.broadcast_to(scans[0].valid, (4, 6)))  # an empty map gates nothing
    assert bool(first.started) and float(out.core.log_likelihood) != 0.0
    second, _ = step_jit(SMALL_PARAMS, first, control, scans[1], jax.random.PRNGKey(2), config=config)
    k_motion, _ = jax.random.split(jax.random.PRNGKey(2))
    moved = sample_motions(config.motion, start.particles.pose, control, SMALL_PARAMS.control_cov, config.dt, k_motion)
    np.testing.assert_allclose(second.particles.pose, moved, rtol=0, atol=1e-15)  # the second step moves
    assert np.all(np.asarray(gmphd.mixture_mass(second.particles.phd)) > 1.0)  # the landmarks of the t = 0 scan, seen again


def test_single_feature_weight_of_an_empty_map_is_the_empty_map_weight_and_no_scan_changes_nothing():
    state = rb.init(SMALL_PARAMS, SMALL_PRIOR, SINGLE, jax.random.PRNGKey(0))
    control, scans = small_scans(1)
    _, corr = correct_all(SMALL_PARAMS, state.particles.pose, state, scans[0], config=SINGLE)
    n_z = int(scans[0].valid.sum())
    np.testing.assert_allclose(corr.log_weight, n_z * math.log(float(clutter_intensity(SMALL_SENSOR, 1.0))) - 1.0, rtol=1e-12)

    filtered = filtered_state(SINGLE)
    no_scan = scans[0]._replace(valid=jnp.zeros(6, bool))
    after, out = step_jit(SMALL_PARAMS, filtered, control, no_scan, jax.random.PRNGKey(5), config=SINGLE)
    kept = lambda s: (s.particles.phd, s.particles.scan_pose, s.particles.birth, s.last_z)  # noqa: E731
    for got, want in zip(jax.tree.leaves(kept(after)), jax.tree.leaves(kept(filtered))):
        np.testing.assert_array_equal(got, want)
    # the weights are renormalised (log w - logsumexp log w, about 1e-16 from zero): equal to rounding
    np.testing.assert_allclose(after.log_weights, filtered.log_weights, rtol=0, atol=1e-14)
    assert abs(float(out.core.log_likelihood)) < 1e-12 and not bool(out.particles.resampled)


def test_map_and_eap_estimates():
    state = filtered_state(SMALL)
    estimate = rb.map_estimate(state)
    means, covs, weights, active = estimate.means, estimate.covs, estimate.weights, estimate.active
    i = int(state.map_index)
    assert float(state.log_weights[i]) == float(state.log_weights.max())
    np.testing.assert_array_equal(weights, state.particles.phd.weights[i])
    assert int(active.sum()) == round(float(weights.sum())) and 0 < int(active.sum()) < SMALL.capacity
    assert float(weights[active].min()) >= float(weights[~active].max())
    got = rb.build(SMALL).final_map(state)
    for a, b in zip((got.means, got.covs, got.active), (means, covs, active)):
        np.testing.assert_array_equal(a, b)
    assert got.joint_cov is None

    # identical particles: the expected map is every particle's map
    copies = jax.tree.map(lambda a: jnp.broadcast_to(a[i], a.shape), state.particles)
    same = state._replace(particles=copies, log_weights=jnp.log(jnp.array([0.1, 0.2, 0.3, 0.4])))
    no_pruning = dataclasses.replace(SMALL, prune_threshold=0.0)
    eap = jax.jit(rb.eap_estimate, static_argnums=1)(same, no_pruning)
    e_means, e_covs, e_weights, e_active = eap.means, eap.covs, eap.weights, eap.active
    direct = reduce_jit(jax.tree.map(lambda a: a[i], state.particles.phd), SMALL.capacity, 0.0, SMALL.merge_threshold).mixture
    np.testing.assert_allclose(e_weights, direct.weights, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(e_means, direct.means, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(e_covs, direct.covs, rtol=1e-10, atol=1e-15)
    np.testing.assert_array_equal(e_active, gmphd.extract(direct))


def test_gradients_of_the_log_likelihood_are_finite():
    control, scans = small_scans(4)
    obs = jax.tree.map(lambda *a: jnp.stack(a), *scans)
    controls = jnp.broadcast_to(control, (4, 3))

    @jax.jit
    def total(log_scale):
        params = SMALL_PARAMS._replace(
            meas_cov=SMALL_PARAMS.meas_cov * jnp.exp(log_scale[0]),
            detection_prob=0.9 * jnp.exp(log_scale[1]),
            clutter_rate=jnp.exp(log_scale[2]),
            birth_weight=0.02 * jnp.exp(log_scale[3]),
        )
        _, out = run(rb.build(dataclasses.replace(SMALL, stop_gradient=True)), params, SMALL_PRIOR, controls, obs, jax.random.PRNGKey(0))
        return jnp.sum(out.core.log_likelihood)

    grad = jax.grad(total)(jnp.zeros(4))
    assert np.all(np.isfinite(grad)) and np.all(grad != 0.0)


NOISY_ODOMETRY = rb.make_params(np.diag([0.3, 0.3, 0.05]) ** 2, R, 0.9, 1.0, 0.02, SMALL)


@functools.partial(jax.jit, static_argnames="config")
def position_errors(params, keys, controls, obs, truth, *, config):
    """(B, T) position error of the filter's pose estimate in runs with the keys (B,), and the log likelihoods (B, T)."""
    filt = rb.build(config)
    out = jax.vmap(lambda k: run(filt, params, SMALL_PRIOR, controls, obs, k)[1])(keys)
    return jnp.linalg.norm(out.core.pose_mean[..., :2] - truth[..., :2], axis=-1), out.core.log_likelihood


def test_the_measurement_proposal_tracks_the_pose_better_than_the_motion_proposal():
    """N = 3 particles, 6 steps from the scan at t = 0 at the prior, odometry noise 0.3 m and 0.05 rad per
    step; the fifth step has an empty scan (the pose from N(m-, P-), no weight correction). 8 runs each."""
    steps = 6
    control, scans = small_scans(steps, first=0)
    scans[4] = scans[4]._replace(valid=jnp.zeros_like(scans[4].valid))
    obs = jax.tree.map(lambda *a: jnp.stack(a), *scans)
    controls = jnp.broadcast_to(control, (steps, 3))
    truth = jnp.asarray(np.asarray(SMALL_PRIOR.mean) + np.arange(steps)[:, None] * np.asarray(control))
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    config = dataclasses.replace(SMALL, num_particles=3, initial_scan=True)
    motion, _ = position_errors(NOISY_ODOMETRY, keys, controls, obs, truth, config=config)
    measured = dataclasses.replace(config, proposal="measurement", hypotheses=8, proposal_components=6, linearisation_passes=3)
    errors, log_lik = (np.asarray(a) for a in position_errors(NOISY_ODOMETRY, keys, controls, obs, truth, config=measured))
    assert np.all(np.isfinite(errors)) and np.all(np.isfinite(log_lik))
    np.testing.assert_allclose(log_lik[:, 4], 0.0, atol=1e-12)  # no scan: no likelihood, no correction
    assert np.all(log_lik[:, [1, 2, 3, 5]] != 0.0)
    motion = np.asarray(motion)
    np.testing.assert_allclose(errors[:, 0], motion[:, 0], rtol=1e-12)  # the scan at t = 0 moves nothing
    assert errors[:, -1].mean() < 0.6 * motion[:, -1].mean()
    assert errors[:, 1:].mean() < 0.6 * motion[:, 1:].mean()


@functools.lru_cache(maxsize=None)
def cluttered_bench():
    return dataclasses.replace(get_scenario("bench", steps=40), detection_prob=0.9, clutter_rate=2.0)


def test_make_filter_runs_in_the_monte_carlo_runner_with_clutter():
    sc = cluttered_bench()
    filt, params = make_filter("rbphd", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, slots=sc.max_obs, particles=8, detection_prob=0.9, clutter_rate=2.0)
    assert filt.uses_key  # a particle filter
    assert filt.name == "rbphd" and filt.config.capacity == 40 and filt.config.num_particles == 8
    result = mc.run_monte_carlo(filt, params, mc.scenario_source(sc, jax.random.PRNGKey(3)), 2, initial_cov=sc.initial_cov, progress=False)
    assert result.pose_mean.shape == (2, 40, 3) and np.all(np.isfinite(result.pose_mean))
    assert np.all(np.isfinite(result.log_likelihood)) and result.nis is None and result.nis_dof is None
    assert "innovation" not in rb.RBPHDOutput._fields  # no NIS: the PHD update associates nothing
    err = np.linalg.norm(result.pose_mean[..., :2] - result.truth_pose[..., :2], axis=-1)
    assert err.max() < 0.5
    assert result.map_means.shape == (2, 40, 2) and np.all(result.overflow == 0)
    # the MAP map: each of its landmarks near a true one, at least half as many as were seen (4 in
    # each run; a landmark missed at the last scans weighs 1 - P_D of its mass)
    for r in range(2):
        est = result.map_means[r][result.map_active[r]]
        nearest = np.linalg.norm(est[:, None] - result.landmarks[r][None], axis=-1).min(1)
        assert 2 * len(est) >= result.landmarks_seen[r].sum() >= 3 and np.median(nearest) < 0.5
    summary = mc.summarize(result, filter_name="rbphd", scenario="bench", wall_s=0.0)
    assert np.isfinite(summary["pos_rmse_m"])


@pytest.mark.parametrize(
    "options,match",
    [
        ({"particles": 0}, "num_particles"),
        ({"mixture_capacity": 0}, "capacity"),
        ({"weighting": "both"}, "weighting"),
        ({"resampler": "bogus"}, "resampling scheme"),
        ({"ess_threshold": 1.5}, "threshold"),
        ({"prune_threshold": -1.0}, "prune_threshold"),
        ({"merge_threshold": math.inf}, "merge_threshold"),
        ({"detection_prob": 0.0}, "detection_prob"),
        ({"detection_prob": 1.5}, "detection_prob"),
        ({"clutter_rate": 0.0}, "clutter_rate"),
        ({"birth_weight": -0.1}, "birth_weight"),
        ({"births": "some"}, "births"),
        ({"gate": 0.0}, "gate"),
        ({"merge_metric": "tail"}, "merge_metric"),
        ({"proposal": "bootstrap"}, "proposal for rbphd must be one of"),
        ({"proposal": "measurement", "gate": math.inf}, "needs a finite gate"),
        ({"proposal": "measurement", "proposal_components": 100}, "exceed the predicted map's components"),
        ({"proposal": "measurement", "hypotheses": 0}, "hypotheses"),
        ({"proposal": "measurement", "linearisation_passes": -1}, "linearisation_passes"),
    ],
)
def test_bad_options_are_clear_errors(options, match):
    sc = cluttered_bench()
    with pytest.raises(ValueError, match=match):
        make_filter("rbphd", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, slots=sc.max_obs, **options)


def test_bad_models_and_inputs_are_clear_errors():
    sc = cluttered_bench()
    with pytest.raises(ValueError, match="finite max_range"):
        rb.make("rbphd", sc.motion, RangeBearing(), 20, sc.dt, sc.control_cov, sc.meas_cov, slots=sc.max_obs)
    with pytest.raises(ValueError, match="clutter model"):
        rb.make("rbphd", sc.motion, RelativePosition(), 20, sc.dt, sc.control_cov, sc.meas_cov, slots=sc.max_obs)
    with pytest.raises(ValueError, match=r"pose_noise must be a tuple of 3 finite numbers > 0"):
        dataclasses.replace(SMALL, proposal="measurement", pose_noise=(1e-9, 0.0, 1e-18))
    with pytest.raises(ValueError, match=r"pose_noise must be a tuple of 3"):
        dataclasses.replace(SMALL, proposal="measurement", pose_noise=(1e-9, 1e-9))
    with pytest.raises(ValueError, match="unknown RB-PHD variant"):
        rb.make("phd", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, slots=sc.max_obs)
    with pytest.raises(ValueError, match="meas_cov"):
        rb.make("rbphd", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, np.zeros((2, 2)), slots=sc.max_obs)
    control, scans = small_scans(2)
    obs = jax.tree.map(lambda *a: jnp.stack(a), *scans)
    with pytest.raises(ValueError, match=r"controls must have shape \(T, 3\)"):
        run(rb.build(SMALL), SMALL_PARAMS, SMALL_PRIOR, jnp.zeros((2, 2)), obs, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="clutter_rate"):
        run(rb.build(SMALL), SMALL_PARAMS._replace(clutter_rate=jnp.asarray(0.0)), SMALL_PRIOR, jnp.zeros((2, 3)), obs, jax.random.PRNGKey(0))


def test_command_line_weighting(tmp_path, capsys):
    from strict_json import strict_loads

    from jaxslam.cli import main

    common = ["consistency", "--scenario", "clutter_carpark", "--steps", "12", "--runs", "2", "--no-progress", "--no-figures"]
    summaries = {}
    for weighting in ("cluster", "empty_map"):
        out = tmp_path / weighting
        assert main([*common, "--filter", "rbphd", "--particles", "3", "--weighting", weighting, "--out", str(out)]) == 0
        summaries[weighting] = strict_loads((out / "summary.json").read_text())
        assert {"gospa_final", "landmark_count_final"} <= summaries[weighting].keys()
        assert "anis" not in summaries[weighting] and "frac_inside_nis" not in summaries[weighting]  # no NIS: left out, not NaN
    assert summaries["cluster"]["log_likelihood_per_run"] != summaries["empty_map"]["log_likelihood_per_run"]  # the two weights
    assert main([*common, "--filter", "fastslam1", "--weighting", "cluster", "--out", str(tmp_path / "bad")]) == 2
    assert "--weighting applies to --filter rbphd only, not fastslam1" in capsys.readouterr().err
    assert main([*common, "--filter", "ekf", "--proposal", "measurement", "--out", str(tmp_path / "bad")]) == 2
    assert "--proposal applies to --filter rbphd only, not ekf" in capsys.readouterr().err
