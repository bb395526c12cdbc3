"""MH-FastSLAM against a brute-force enumeration of hypotheses, on crafted scans with clutter and on `bench`."""

import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.special import logsumexp

from jaxslam.association.gating import chi2_gate
from jaxslam.filters import fastslam as fs
from jaxslam.filters import mh_fastslam as mh
from jaxslam.filters.registry import make_filter
from jaxslam.mc import data_source, run_monte_carlo
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations
from compiled import run_jit

T = 60
step_jit = jax.jit(mh.step, static_argnames="config")
hypotheses_jit = jax.jit(mh.hypotheses, static_argnames="config")

# A hand-made map; slots 1 and 4 are 0.1 m apart, so both gate an observation of either.
MAP = np.array([[4.0, 1.0], [2.0, -3.0], [-3.0, 2.5], [-1.0, -4.0], [2.1, -3.05], [5.0, -2.0]])
SENSOR = RangeBearing(max_range=8.0)
POSE = np.array([0.5, -0.2, 0.3])
R = np.diag([0.05, math.radians(1.0)]) ** 2
PARAMS = fs.FastSLAMParams(jnp.zeros((3, 3)), jnp.asarray(R))


def crafted_particles(n, active_slots, capacity=8, seen=5, pose_offsets=None):
    """n particles at POSE (+ offsets (n, 3)) with MAP[active_slots] in slots 0.. (cov 0.01 I)."""
    k = len(active_slots)
    means = np.zeros((capacity, 2))
    means[:k] = MAP[active_slots]
    covs = np.zeros((capacity, 2, 2))
    covs[:k] = 0.01 * np.eye(2)
    active = np.arange(capacity) < k
    poses = np.tile(POSE, (n, 1)) + (0.0 if pose_offsets is None else np.asarray(pose_offsets))
    tile = lambda a: jnp.asarray(np.broadcast_to(a, (n,) + a.shape))  # noqa: E731
    return fs.Particles(
        jnp.asarray(poses), jnp.zeros((n, 3, 3)), tile(means), tile(covs), tile(active), tile(np.where(active, seen, 0).astype(np.int32)), jnp.zeros((n, capacity), jnp.int32)
    )


def uniform(n):
    """Equal log-weights (n,) (not weakly typed, like a state's)."""
    return jnp.asarray(np.full(n, -math.log(n)))


def scan(z_points, slots=6):
    """Observations z (k, 2) padded to `slots` (labels unknown)."""
    z = np.zeros((slots, 2))
    z[: len(z_points)] = z_points
    return Observations(jnp.asarray(z), jnp.arange(slots) < len(z_points), jnp.full(slots, -1, jnp.int32))


def measure(landmarks, pose=POSE):
    """Noise-free range-bearing observations (k, 2) of landmarks (k, 2) (NumPy)."""
    d = np.asarray(landmarks) - pose[:2]
    bearing = (np.arctan2(d[:, 1], d[:, 0]) - pose[2] + np.pi) % (2 * np.pi) - np.pi
    return np.stack([np.hypot(d[:, 0], d[:, 1]), bearing], axis=1)


def crafted_config(n, m, **options):
    return mh.MHFastSLAMConfig(RandomWalk(), SENSOR, 8, 1.0, num_particles=n, max_hypotheses=m, **options)


BRANCHING = crafted_config(2, 400, detection_prob=0.9, clutter_rate=2.0)  # M above every hypothesis count below
CLUTTERED = crafted_config(8, 200, clutter_rate=1.0, new_landmark_weight=1e-3)  # clutter likelier than a new landmark
CLEAN = crafted_config(2, 8)  # no clutter: an observation no landmark explains is a new landmark


def pairing_reference(pose, m, p, z):
    """(nis, log N(nu; 0, S)) of z for landmark (m, p) at a known pose, S = Hm P Hm^T + R (NumPy)."""
    dx, dy = m - pose[:2]
    q = dx * dx + dy * dy
    h = np.array([[dx / math.sqrt(q), dy / math.sqrt(q)], [-dy / q, dx / q]])
    nu = z - np.array([math.sqrt(q), math.atan2(dy, dx) - pose[2]])
    nu[1] = (nu[1] + np.pi) % (2 * np.pi) - np.pi
    s = h @ p @ h.T + R
    e = nu @ np.linalg.solve(s, nu)
    return e, -0.5 * (e + np.log(np.linalg.det(2 * np.pi * s)))


def enumerate_hypotheses(particles, log_weights, z_points, config):
    """{(parent, assignment): (log weight, nis)} of every hypothesis with mutual exclusion (NumPy)."""
    gate, log_pd = chi2_gate(config.gate_confidence), math.log(config.detection_prob)
    log_new = -0.5 * (25.0 + np.log(np.linalg.det(2 * np.pi * R)))  # p0: N(d; 0, R) at d^T R^-1 d = 25
    log_clutter = config.log_clutter_intensity
    pose_all, means, covs, active = (np.asarray(a) for a in (particles.pose, particles.means, particles.covs, particles.active))
    result = {}
    for i in range(len(log_weights)):
        pose = pose_all[i]
        options = []
        for z in z_points:
            per_obs = [(mh.NEW, log_new, 0.0), (mh.CLUTTER, log_clutter, 0.0)]
            for j in np.flatnonzero(active[i]):
                e, ll = pairing_reference(pose, means[i, j], covs[i, j], z)
                if e < gate:
                    per_obs.append((int(j), log_pd + ll, e))
            options.append(per_obs)
        for combo in itertools.product(*options):
            paired = [c[0] for c in combo if c[0] >= 0]
            if len(paired) == len(set(paired)) and all(np.isfinite(c[1]) for c in combo):
                result[(i, tuple(c[0] for c in combo))] = (float(log_weights[i]) + sum(c[1] for c in combo), sum(c[2] for c in combo))
    return result


def test_hypotheses_equal_brute_force_enumeration():
    config = BRANCHING
    particles = crafted_particles(2, [0, 1, 2, 3, 4, 5], pose_offsets=[[0.0, 0.0, 0.0], [0.03, -0.02, 0.01]])
    log_weights = jnp.log(jnp.array([0.3, 0.7]))
    z_points = np.concatenate([measure(MAP[[1, 4, 0]]) + [[0.02, 0.01], [-0.03, 0.0], [0.0, -0.01]], [[6.0, 2.5]]])
    want = enumerate_hypotheses(particles, log_weights, z_points, config)
    prefixes = {key[1][:2] for key in want}
    assert {(1, 4), (4, 1)} <= prefixes and (1, 1) not in prefixes  # both close landmarks gate both observations
    assert 30 < len(want) < config.max_hypotheses

    hyp = hypotheses_jit(PARAMS, particles, log_weights, scan(z_points), config=config)
    finite = np.isfinite(np.asarray(hyp.log_weight))
    assert finite.sum() == len(want)
    np.testing.assert_array_equal(np.asarray(hyp.assignment)[finite, 4:], mh.EMPTY)
    got = {(int(p), tuple(int(a) for a in row[:4])): (w, e) for p, row, w, e in zip(hyp.parent[finite], hyp.assignment[finite], hyp.log_weight[finite], hyp.nis[finite])}
    assert got.keys() == want.keys()
    for key, (w, e) in want.items():
        np.testing.assert_allclose(got[key], (w, e), rtol=1e-9, atol=1e-9)
    assert np.all(np.diff(np.asarray(hyp.log_weight)[finite]) <= 0)  # kept best first


def test_hypothesis_cap_keeps_the_heaviest_children():
    """With M below the number of hypotheses, the M kept are the heaviest of the last expansion."""
    config = BRANCHING
    small = crafted_config(2, 12, detection_prob=0.9, clutter_rate=2.0)
    particles = crafted_particles(2, [0, 1, 2, 3, 4, 5], pose_offsets=[[0.0, 0.0, 0.0], [0.03, -0.02, 0.01]])
    log_weights = jnp.log(jnp.array([0.5, 0.5]))
    obs = scan(measure(MAP[[1, 4]]))
    full = hypotheses_jit(PARAMS, particles, log_weights, obs, config=config)
    capped = hypotheses_jit(PARAMS, particles, log_weights, obs, config=small)
    # two observations: the first expansion has at most 2 x 4 children, so the cap acts on the last one only
    np.testing.assert_allclose(capped.log_weight, full.log_weight[:12], rtol=1e-12)
    np.testing.assert_array_equal(capped.assignment, full.assignment[:12])


def test_clutter_point_is_declared_clutter_and_the_true_pairings_survive():
    """A scan of landmarks 0, 1, 2 (noise-free), a clutter point inside the gate of
    landmark 1 and one far from every landmark; clutter is more likely than a new landmark."""
    config = CLUTTERED
    kappa = math.exp(config.log_clutter_intensity)
    assert kappa == pytest.approx(1.0 / (8.0 * 2.0 * math.pi)) and kappa > config.new_landmark_weight
    particles = crafted_particles(8, [0, 1, 2, 3])
    true_z = measure(MAP[[0, 1, 2]])
    z_points = np.concatenate([true_z, true_z[1:2] + [[0.15, 0.03]], [[7.0, -2.5]]])
    obs = scan(z_points)
    log_weights = uniform(8)

    hyp = hypotheses_jit(PARAMS, particles, log_weights, obs, config=config)
    best = np.asarray(hyp.assignment[jnp.argmax(hyp.log_weight)])
    np.testing.assert_array_equal(best, [0, 1, 2, mh.CLUTTER, mh.CLUTTER, mh.EMPTY])
    swapped = np.isfinite(np.asarray(hyp.log_weight)) & (np.asarray(hyp.assignment[:, 3]) == 1)
    assert swapped.any() and np.all(np.asarray(hyp.assignment[swapped, 1]) != 1)  # the clutter point was a candidate

    state = fs.FastSLAMState(particles, log_weights, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
    after, out = step_jit(PARAMS, state, jnp.zeros(3), obs, jax.random.PRNGKey(0), config=config)
    means, covs, active, *_ = mh.final_map(after)
    i = int(after.map_index)
    np.testing.assert_array_equal(active, np.arange(8) < 4)  # no landmark from the clutter
    np.testing.assert_array_equal(after.particles.seen[i], [6, 6, 6, 5, 0, 0, 0, 0])
    np.testing.assert_allclose(means, particles.means[0], atol=1e-12)  # zero innovations
    assert np.all(np.linalg.det(np.asarray(covs[:3])) < 0.5 * np.linalg.det(np.asarray(particles.covs[0, :3])))
    np.testing.assert_array_equal(covs[3], particles.covs[0, 3])
    assert float(out.innovation.nis) == pytest.approx(0.0, abs=1e-20) and float(out.innovation.nis_dof) == 6.0 and bool(out.particles.resampled)
    np.testing.assert_allclose(out.core.pose_mean, POSE, atol=1e-12)
    np.testing.assert_allclose(out.core.log_likelihood, logsumexp(hyp.log_weight), rtol=1e-12)

    # when a new landmark is the likelier explanation, both unexplained points start one
    likely_new = crafted_config(8, 200, clutter_rate=1.0, new_landmark_weight=10 * kappa)
    hyp = hypotheses_jit(PARAMS, particles, log_weights, obs, config=likely_new)
    np.testing.assert_array_equal(hyp.assignment[jnp.argmax(hyp.log_weight)], [0, 1, 2, mh.NEW, mh.NEW, mh.EMPTY])


def test_new_landmarks_fill_free_slots_and_overflow_is_counted():
    config = CLEAN
    particles = crafted_particles(2, [0, 1, 2, 3, 4, 5])
    state = fs.FastSLAMState(particles, uniform(2), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
    far = [[1.0, 3.0], [-2.0, -1.0], [-4.5, -3.0]]  # far from every landmark, inside the range
    after, out = step_jit(PARAMS, state, jnp.zeros(3), scan(np.concatenate([measure(MAP[[0]]), measure(np.array(far))])), jax.random.PRNGKey(0), config=config)
    np.testing.assert_array_equal(after.particles.active, True)  # both particles (identical)
    np.testing.assert_allclose(after.particles.means[:, 6:], np.broadcast_to(far[:2], (2, 2, 2)), atol=1e-12)
    assert int(after.overflow) == 1 and float(out.innovation.nis_dof) == 2.0
    np.testing.assert_array_equal(after.particles.seen, np.broadcast_to([6, 5, 5, 5, 5, 5, 1, 1], (2, 8)))


def test_tentative_landmarks_are_deleted_after_repeated_misses():
    config = CLEAN
    particles = crafted_particles(2, [0, 1, 2])
    particles = particles._replace(seen=particles.seen.at[:, 1].set(1))  # slot 1 is tentative
    state = fs.FastSLAMState(particles, uniform(2), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
    only_0 = scan(measure(MAP[[0]]))
    for t, expected in enumerate([1, 2]):
        state, _ = step_jit(PARAMS, state, jnp.zeros(3), only_0, jax.random.PRNGKey(t), config=config)
        np.testing.assert_array_equal(state.particles.missed[:, 1], expected)
        assert state.particles.active[:, 1].all()
    state, _ = step_jit(PARAMS, state, jnp.zeros(3), only_0, jax.random.PRNGKey(2), config=config)
    np.testing.assert_array_equal(state.particles.active, np.broadcast_to(np.isin(np.arange(8), [0, 2]), (2, 8)))
    np.testing.assert_array_equal(state.particles.means[:, 1], 0.0)
    np.testing.assert_array_equal(state.particles.missed[:, 2], 3)  # a confirmed landmark stays


@functools.lru_cache(maxsize=None)
def bench_runs():
    """(scenario, SimData) of three clean `bench` runs of T steps (20 landmarks)."""
    sc = get_scenario("bench", steps=T)
    return sc, simulate(sc, 3, jax.random.PRNGKey(1))


@functools.lru_cache(maxsize=None)
def bench_study():
    """(scenario, data, (filter, params), StudyResult): MH-FastSLAM with N = 10, M = 50 on the
    three runs, built by the registry and run by the Monte-Carlo runner. The
    99.99 % gate: the default 99 % gate turns 1 % of the true pairings into new
    landmarks when there is no clutter hypothesis."""
    sc, data = bench_runs()
    built = make_filter("mhfastslam", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, particles=10, max_hypotheses=50, gate_confidence=0.9999)
    return sc, data, built, run_monte_carlo(*built, data_source(data), 3, initial_cov=sc.initial_cov, progress=False)


def test_registry_filter_runs_in_the_monte_carlo_runner():
    _, _, (filt, _), result = bench_study()
    assert filt.uses_key  # a particle filter
    assert filt.name == "mhfastslam" and filt.config.num_particles == 10 and filt.config.max_hypotheses == 50
    assert result.pose_mean.shape == (3, T, 3) and np.all(np.isfinite(result.pose_mean))
    assert np.all(np.isfinite(result.log_likelihood)) and np.all(result.overflow == 0)
    assert np.all(np.isnan(result.nees_map_final))  # no joint map covariance


def test_clean_bench_maps_each_observed_landmark_once():
    _, data, _, result = bench_study()
    for r in range(3):
        seen = np.unique(data.label[r][data.valid[r]])
        active = result.map_active[r]
        assert int(active.sum()) == len(seen)
        dist = np.linalg.norm(result.map_means[r][active][:, None] - data.landmarks[r][seen][None], axis=-1)
        np.testing.assert_array_equal(np.sort(dist.argmin(0)), np.arange(len(seen)))  # one estimate per landmark
        assert dist.min(0).max() < 0.3
        err = np.linalg.norm(result.pose_mean[r, :, :2] - data.truth_pose[r][:, :2], axis=1)
        assert err.max() < 0.3


def test_vmap_over_runs_equals_single_runs():
    """The runner's vmapped runs against one run at a time (the runner's keys: fold_in(PRNGKey(0), r))."""
    sc, data, (filt, params), result = bench_study()
    for r in range(3):
        obs = Observations(*(jnp.asarray(a[r]) for a in data.observations))
        prior = Gaussian(jnp.asarray(data.initial_pose[r]), jnp.asarray(sc.initial_cov))
        final, out = run_jit(filt, params, prior, jnp.asarray(data.controls[r]), obs, jax.random.fold_in(jax.random.PRNGKey(0), r))
        means, covs, active, *_ = mh.final_map(final)
        for got, want in [
            (result.pose_mean[r], out.core.pose_mean), (result.pose_cov[r], out.core.pose_cov), (result.nis[r], out.innovation.nis),
            (result.log_likelihood[r], out.core.log_likelihood), (result.map_means[r], means), (result.map_covs[r], covs),
        ]:  # fmt: skip
            np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-9)
        np.testing.assert_array_equal(result.nis_dof[r], out.innovation.nis_dof)
        np.testing.assert_array_equal(result.map_active[r], active)
        ess = np.asarray(out.particles.ess)
        assert np.all((ess >= 1.0 - 1e-9) & (ess <= 50 + 1e-9)) and np.all(np.asarray(out.particles.resampled))
        np.testing.assert_allclose(final.log_weights, -math.log(10), rtol=1e-12)


@pytest.mark.slow
def test_jit_equals_eager():
    config = CLEAN
    params = PARAMS._replace(control_cov=jnp.diag(jnp.array([0.03, 0.03, 0.01])) ** 2)
    prior = Gaussian(jnp.asarray(POSE), jnp.diag(jnp.array([0.01, 0.01, 1e-4])))
    jit_state = eager_state = mh.init(params, prior, config, jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    control = jnp.array([0.2, 0.1, 0.05])
    pose = POSE.copy()
    for t, seen in enumerate([[0, 1, 4], [4, 1, 2, 3]]):
        pose = pose + np.asarray(control)
        z = measure(MAP[seen], pose) + rng.normal(0.0, [0.05, 0.02], (len(seen), 2))
        obs = scan(np.concatenate([z, [[6.0, 1.0 + t]]]))  # and a point far from every landmark
        key = jax.random.fold_in(jax.random.PRNGKey(1), t)
        jit_state, jit_out = step_jit(params, jit_state, control, obs, key, config=config)
        with jax.disable_jit():
            eager_state, eager_out = mh.step(params, eager_state, control, obs, key, config=config)
        for got, want in zip(jax.tree.leaves((jit_state, jit_out)), jax.tree.leaves((eager_state, eager_out))):
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert int(jit_state.particles.active.sum()) > 0


def test_scan_log_likelihood_gradient_matches_finite_differences():
    """d/d log-scale of R of log sum_h W_h w_h (one scan, fixed hypotheses) against central differences."""
    config = BRANCHING  # its default new-landmark weight follows R
    particles = crafted_particles(2, [0, 1, 2, 3, 4, 5], pose_offsets=[[0.0, 0.0, 0.0], [0.03, -0.02, 0.01]])
    obs = scan(measure(MAP[[1, 4, 0]]) + [[0.02, 0.01], [-0.03, 0.0], [0.0, -0.01]])
    log_weights = jnp.log(jnp.array([0.3, 0.7]))

    def log_lik(log_scale):
        params = PARAMS._replace(meas_cov=PARAMS.meas_cov * jnp.exp(log_scale))
        return logsumexp(mh.hypotheses(params, particles, log_weights, obs, config=config).log_weight)

    value_and_grad = jax.jit(jax.value_and_grad(log_lik))
    _, grad = value_and_grad(0.0)
    h = 1e-4
    fd = (value_and_grad(h)[0] - value_and_grad(-h)[0]) / (2 * h)
    assert np.isfinite(grad) and abs(float(grad)) > 0.1
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


@pytest.mark.parametrize(
    "name,options,match",
    [
        ("mhfastslam2", {}, "unknown MH-FastSLAM variant"),
        ("mhfastslam", {"particles": 0}, "num_particles"),
        ("mhfastslam", {"particles": 30, "max_hypotheses": 20}, "max_hypotheses"),
        ("mhfastslam", {"gate_confidence": 1.0}, "gate_confidence"),
        ("mhfastslam", {"detection_prob": 0.0}, "detection_prob"),
        ("mhfastslam", {"clutter_rate": -1.0}, "clutter_rate"),
        ("mhfastslam", {"new_landmark_weight": 0.0}, "new_landmark_weight"),
        ("mhfastslam", {"resampler": "bogus"}, "resampling scheme"),
        ("mhfastslam", {"min_seen": -1}, "min_seen"),
    ],
)
def test_make_rejects_bad_options(name, options, match):
    sc, _ = bench_runs()
    with pytest.raises(ValueError, match=match):
        mh.make(name, sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, **options)


@pytest.mark.parametrize("sensor,match", [(RangeBearing(), "finite max_range"), (RelativePosition(max_range=5.0), "measurement space volume")])
def test_clutter_needs_a_bounded_measurement_space(sensor, match):
    with pytest.raises(ValueError, match=match):
        mh.MHFastSLAMConfig(RandomWalk(), sensor, 8, 1.0, num_particles=2, max_hypotheses=4, clutter_rate=1.0)
    mh.MHFastSLAMConfig(RandomWalk(), sensor, 8, 1.0, num_particles=2, max_hypotheses=4)  # no clutter: fine


def test_make_rejects_bad_covariances():
    sc, _ = bench_runs()
    with pytest.raises(ValueError, match="meas_cov"):
        mh.make("mhfastslam", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, np.zeros((2, 2)))
