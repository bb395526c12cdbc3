"""FastSLAM 1.0 and 2.0 against per-landmark Kalman filters, EKF-SLAM and finite differences."""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.scipy.special import logsumexp

from jaxslam.filters import ekf
from jaxslam.filters import fastslam as fs
from jaxslam.filters.base import run
from jaxslam.mc import data_source, run_monte_carlo
from jaxslam.models import RandomWalk, RangeBearing
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations
from compiled import run_jit

T, N = 60, 200  # the common run length and particle count (one compilation per configuration)
step_jit = jax.jit(fs.step, static_argnames="config")
particle_step_jit = jax.jit(fs.particle_step, static_argnames="config")


@functools.lru_cache(maxsize=None)
def bench_runs():
    """(scenario, SimData) of three noisy `bench` runs of T steps (20 landmarks)."""
    sc = get_scenario("bench", steps=T)
    return sc, simulate(sc, 3, jax.random.PRNGKey(1))


def bench_data(run=0):
    """(scenario, controls (T, 2), observations, truth (T, 3)) of one `bench` run."""
    sc, data = bench_runs()
    obs = Observations(*(jnp.asarray(a[run]) for a in data.observations))
    return sc, jnp.asarray(data.controls[run]), obs, data.truth_pose[run]


def bench_config(sc, **options):
    return fs.FastSLAMConfig(sc.motion, sc.sensor, num_landmarks=20, dt=sc.dt, **options)


def known_prior(sc):
    return Gaussian(jnp.asarray(sc.initial_pose), jnp.asarray(sc.initial_cov))


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def landmark_kalman_reference(poses, obs, r):
    """Independent range-bearing EKFs per landmark with the pose known at every step (NumPy).

    Returns means (L, 2), covs (L, 2, 2), active (L,), per-step log-likelihood
    and NIS of the updates (T,), and their degrees of freedom (T,).
    """
    z_all, valid_all, label_all = (np.asarray(a) for a in obs)
    means, covs, active = np.zeros((20, 2)), np.zeros((20, 2, 2)), np.zeros(20, bool)
    loglik, nis, dof = [], [], []
    for pose, zs, valid, labels in zip(poses, z_all, valid_all, label_all):
        ll = q = d = 0.0
        for z, ok, j in zip(zs, valid, labels):
            if not ok or j < 0:
                continue
            if not active[j]:
                a = pose[2] + z[1]
                means[j] = pose[:2] + z[0] * np.array([np.cos(a), np.sin(a)])
                gz = np.array([[np.cos(a), -z[0] * np.sin(a)], [np.sin(a), z[0] * np.cos(a)]])
                covs[j] = gz @ r @ gz.T
                active[j] = True
                continue
            dx, dy = means[j] - pose[:2]
            rng2 = dx * dx + dy * dy
            rng = math.sqrt(rng2)
            h = np.array([[dx / rng, dy / rng], [-dy / rng2, dx / rng2]])
            nu = z - np.array([rng, math.atan2(dy, dx) - pose[2]])
            nu[1] = wrap(nu[1])
            s = h @ covs[j] @ h.T + r
            gain = covs[j] @ h.T @ np.linalg.inv(s)
            means[j] = means[j] + gain @ nu
            covs[j] = (np.eye(2) - gain @ h) @ covs[j]
            e = nu @ np.linalg.solve(s, nu)
            ll += -0.5 * (e + np.log(np.linalg.det(2 * np.pi * s)))
            q += e
            d += 2
        loglik.append(ll), nis.append(q), dof.append(d)
    return means, covs, active, np.array(loglik), np.array(nis), np.array(dof)


@pytest.mark.parametrize("version", [1, 2])
def test_zero_control_noise_keeps_true_pose_and_kalman_landmarks(version):
    sc, _, obs, truth = bench_data()
    config = bench_config(sc, num_particles=N, version=version)
    params = fs.make_params(np.zeros((2, 2)), sc.meas_cov, config)
    controls = jnp.asarray(sc.controls)  # noise-free: the motion reproduces the truth
    final, out = run_jit(fs.build(config), params, known_prior(sc), controls, obs, jax.random.PRNGKey(0))
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(out))

    np.testing.assert_allclose(out.core.pose_mean, truth, atol=1e-9)
    np.testing.assert_allclose(out.core.pose_cov, 0.0, atol=1e-18)
    np.testing.assert_allclose(final.particles.pose, np.broadcast_to(truth[-1], (N, 3)), atol=1e-9)
    np.testing.assert_allclose(final.log_weights, -math.log(N), atol=1e-12)
    np.testing.assert_allclose(out.particles.ess, N, rtol=1e-12)

    means, covs, active, loglik, nis, dof = landmark_kalman_reference(truth, obs, sc.meas_cov)
    for i in range(N):
        np.testing.assert_array_equal(final.particles.active[i], active)
        np.testing.assert_allclose(final.particles.means[i], means, atol=1e-9)
        np.testing.assert_allclose(final.particles.covs[i], covs, atol=1e-12)
    np.testing.assert_allclose(out.core.log_likelihood, loglik, atol=1e-7)
    np.testing.assert_allclose(out.innovation.nis, nis, atol=1e-7)
    np.testing.assert_array_equal(out.innovation.nis_dof, dof)


@pytest.mark.parametrize("version", [1, 2])
def test_many_particles_track_ekf_slam(version):
    """200 particles, control noise 0.3 x bench's, 60 steps: weighted mean within
    2.5 cm and 0.3 deg of EKF-SLAM's (EKF position sd reaches about 3 cm)."""
    sc, controls, obs, _ = bench_data()
    q = 0.09 * sc.control_cov
    config = bench_config(sc, num_particles=N, version=version)
    _, out = run_jit(fs.build(config), fs.make_params(q, sc.meas_cov, config), known_prior(sc), controls, obs, jax.random.PRNGKey(3))
    ekf_config = ekf.EKFConfig(sc.motion, sc.sensor, 20, sc.dt)
    _, ref = run_jit(ekf.build(ekf_config), ekf.EKFParams(jnp.asarray(q), jnp.asarray(sc.meas_cov)), known_prior(sc), controls, obs)

    diff = np.asarray(out.core.pose_mean - ref.core.pose_mean)
    assert np.abs(diff[:, :2]).max() < 0.025
    assert np.abs(wrap(diff[:, 2])).max() < math.radians(0.3)
    ratio = np.asarray(out.core.pose_cov[10:, 0, 0] / ref.core.pose_cov[10:, 0, 0])
    assert 0.6 < np.median(ratio) < 1.4


@pytest.mark.parametrize("version", [1, 2])
def test_one_particle_equals_ekf_slam_in_small_noise_limit(version):
    sc, controls, obs, _ = bench_data()
    q = 1e-12 * sc.control_cov
    config = bench_config(sc, num_particles=1, version=version)
    final, out = run_jit(fs.build(config), fs.make_params(q, sc.meas_cov, config), known_prior(sc), controls, obs, jax.random.PRNGKey(0))
    ekf_config = ekf.EKFConfig(sc.motion, sc.sensor, 20, sc.dt)
    ekf_final, ref = run_jit(ekf.build(ekf_config), ekf.EKFParams(jnp.asarray(q), jnp.asarray(sc.meas_cov)), known_prior(sc), controls, obs)

    np.testing.assert_allclose(out.core.pose_mean, ref.core.pose_mean, atol=1e-6)
    means, covs, active, joint, _ = fs.final_map(final)
    ref_means, ref_covs, ref_active, *_ = ekf.final_map(ekf_final, ekf_config)
    assert joint is None
    np.testing.assert_array_equal(active, ref_active)
    np.testing.assert_allclose(means, ref_means, atol=1e-6)
    np.testing.assert_allclose(covs, ref_covs, atol=1e-9)
    np.testing.assert_allclose(out.core.log_likelihood, ref.core.log_likelihood, atol=1e-4)
    np.testing.assert_allclose(out.innovation.nis, ref.innovation.nis, atol=1e-4)
    np.testing.assert_array_equal(out.innovation.nis_dof, ref.innovation.nis_dof)


# A hand-made map for the association tests: slot 1 and slot 4 are 0.3 m apart.
MAP = np.array([[4.0, 1.0], [2.0, -3.0], [-3.0, 2.5], [-1.0, -4.0], [2.2, -3.2], [5.0, -2.0], [-4.0, -1.0], [3.0, 5.0]])
SENSOR = RangeBearing(max_range=8.0)


def crafted_particle(capacity, active_slots, pose_cov=np.zeros((3, 3)), seen=5):
    """One particle at pose (0.5, -0.2, 0.3) with MAP[active_slots] in slots 0.. (cov 0.01 I)."""
    means = np.zeros((capacity, 2))
    means[: len(active_slots)] = MAP[active_slots]
    covs = np.zeros((capacity, 2, 2))
    covs[: len(active_slots)] = 0.01 * np.eye(2)
    active = np.arange(capacity) < len(active_slots)
    return fs.Particles(
        jnp.array([0.5, -0.2, 0.3]),
        jnp.asarray(pose_cov, float),
        jnp.asarray(means),
        jnp.asarray(covs),
        jnp.asarray(active),
        jnp.where(jnp.asarray(active), seen, 0).astype(jnp.int32),
        jnp.zeros(capacity, jnp.int32),
    )


def clean_scan(landmarks, slots=8):
    """Noise-free range-bearing observations of `landmarks` (k, 2) from the crafted pose, padded."""
    pose = jnp.array([0.5, -0.2, 0.3])
    z = np.zeros((slots, 2))
    z[: len(landmarks)] = np.asarray(jax.vmap(SENSOR.h, (None, 0))(pose, jnp.asarray(landmarks)))
    return Observations(jnp.asarray(z), jnp.arange(slots) < len(landmarks), jnp.full(slots, -1, jnp.int32))


def ml_config(version, capacity, **options):
    return fs.FastSLAMConfig(RandomWalk(), SENSOR, capacity, 1.0, num_particles=1, version=version, association="ml", **options)


ML_PARAMS = fs.FastSLAMParams(jnp.zeros((3, 3)), jnp.diag(jnp.array([0.05, math.radians(1.0)]) ** 2))
POSE_COVS = {1: np.zeros((3, 3)), 2: np.diag([0.02, 0.02, 1e-4])}


@pytest.mark.parametrize("version", [1, 2])
def test_ml_association_picks_true_landmarks_on_clean_scan(version):
    config = ml_config(version, capacity=8)
    particle = crafted_particle(8, [0, 1, 2, 3, 4, 5], POSE_COVS[version])
    order = [4, 2, 1, 5, 0]  # slot 1 and slot 4 are 0.3 m apart
    obs = clean_scan(MAP[order])
    _, update = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), obs, jax.random.PRNGKey(0), config=config)
    np.testing.assert_array_equal(update.target[:5], order)
    np.testing.assert_array_equal(update.target[5:], 8)
    np.testing.assert_array_equal(update.is_update, np.arange(8) < 5)
    assert not np.any(update.is_new) and update.dropped == 0
    assert update.nis_dof == 10.0


@pytest.mark.parametrize("version", [1, 2])
def test_ml_association_is_mutually_exclusive(version):
    config = ml_config(version, capacity=8)
    particle = crafted_particle(8, [0, 1, 2, 3, 4], POSE_COVS[version])
    # landmark 1 observed twice: the repeat goes to its 0.3 m neighbour 4, the
    # third copy to a new landmark in the first free slot (5)
    obs = clean_scan(MAP[[1, 1, 1, 0]])
    after, update = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), obs, jax.random.PRNGKey(0), config=config)
    np.testing.assert_array_equal(update.target[:4], [1, 4, 5, 0])
    np.testing.assert_array_equal(update.is_new[:4], [False, False, True, False])
    assert len(set(np.asarray(update.target[:4]))) == 4
    assert bool(after.active[5]) and int(after.seen[5]) == 1
    # the new landmark contributes the factor p0 to the weight
    _, without_new = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), clean_scan(MAP[[1, 1, 0]]), jax.random.PRNGKey(0), config=config)
    np.testing.assert_array_equal(without_new.target[:3], [1, 4, 0])
    log_p0 = fs.new_landmark_log_likelihood(ML_PARAMS.meas_cov, config.new_landmark_gate)
    np.testing.assert_allclose(update.log_weight - without_new.log_weight, log_p0, rtol=1e-12)


def test_version_2_samples_the_pose_only_at_scans_that_observe_something():
    config = ml_config(2, capacity=8)
    q = jnp.diag(jnp.array([0.03, 0.02, 0.01])) ** 2
    params = ML_PARAMS._replace(control_cov=q)
    particle = crafted_particle(8, [0, 1, 2], POSE_COVS[2])
    control = jnp.array([0.1, 0.0, 0.0])
    no_scan = clean_scan(MAP[[0]])._replace(valid=jnp.zeros(8, bool))
    after, _ = particle_step_jit(params, particle, control, no_scan, jax.random.PRNGKey(0), config=config)
    np.testing.assert_allclose(after.pose, particle.pose + control, atol=1e-15)  # random walk: F = G = I
    np.testing.assert_allclose(after.pose_cov, particle.pose_cov + q, atol=1e-15)
    after, update = particle_step_jit(params, after, jnp.zeros(3), clean_scan(MAP[[0, 2]]), jax.random.PRNGKey(1), config=config)
    assert update.is_update[:2].all()
    np.testing.assert_array_equal(after.pose_cov, 0.0)
    assert np.abs(np.asarray(after.pose - particle.pose - control)).max() < 0.5


def test_ml_deletes_tentative_landmarks_and_reuses_their_slots():
    config = ml_config(1, capacity=8)
    assert (config.max_misses, config.min_seen) == (3, 3)
    particle = crafted_particle(8, [0, 1, 2], seen=5)
    particle = particle._replace(seen=particle.seen.at[1].set(1))  # slot 1 is tentative
    only_0 = clean_scan(MAP[[0]])
    empty = only_0._replace(valid=jnp.zeros(8, bool))
    key = jax.random.PRNGKey(0)
    particle, _ = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), empty, key, config=config)
    assert int(particle.missed[1]) == 0  # no scan, no miss
    for expected_missed in (1, 2):
        particle, _ = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), only_0, key, config=config)
        assert int(particle.missed[1]) == expected_missed and bool(particle.active[1])
    particle, _ = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), only_0, key, config=config)
    np.testing.assert_array_equal(particle.active, np.isin(np.arange(8), [0, 2]))
    np.testing.assert_array_equal(particle.means[1], 0.0)
    assert int(particle.missed[2]) == 3  # confirmed landmarks stay
    particle, update = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), clean_scan(MAP[[0, 5]]), key, config=config)
    np.testing.assert_array_equal(update.target[:2], [0, 1])  # the new landmark reuses slot 1
    assert bool(update.is_new[1])

    keep = ml_config(1, capacity=8, min_seen=0)
    particle = crafted_particle(8, [0, 1, 2], seen=1)
    for _ in range(5):
        particle, _ = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), only_0, key, config=keep)
    np.testing.assert_array_equal(particle.active, np.arange(8) < 3)


def test_ml_overflow_when_the_map_is_full():
    config = ml_config(1, capacity=8)
    particle = crafted_particle(8, list(range(8)))
    obs = clean_scan(np.array([[1.0, 3.0], MAP[2]]))  # (1, 3) is far from every landmark
    after, update = particle_step_jit(ML_PARAMS, particle, jnp.zeros(3), obs, jax.random.PRNGKey(0), config=config)
    np.testing.assert_array_equal(update.target[:2], [8, 2])
    assert int(update.dropped) == 1 and not update.is_new.any()
    untouched = np.array([0, 1, 3, 4, 5, 6, 7])
    np.testing.assert_array_equal(after.means[untouched], particle.means[untouched])


def test_known_association_counts_labels_beyond_capacity():
    sc, controls, obs, _ = bench_data()
    config = bench_config(sc, num_particles=N)
    label = int(np.asarray(obs.label)[np.asarray(obs.valid)].max())  # an observed landmark, renamed to 25 >= L
    relabelled = obs._replace(label=jnp.where(obs.label == label, 25, obs.label))
    params = fs.make_params(sc.control_cov, sc.meas_cov, config)
    final, _ = run_jit(fs.build(config), params, known_prior(sc), controls, relabelled, jax.random.PRNGKey(0))
    expected = int(np.sum(np.asarray(obs.valid) & (np.asarray(obs.label) == label)))
    assert expected > 0 and int(final.overflow) == expected
    assert not final.particles.active[:, label].any()


def run_batch(config, params, controls, obs, keys, prior):
    return jax.vmap(lambda u, o, k: run(fs.build(config), params, prior, u, o, k))(controls, obs, keys)


def test_vmap_over_runs_equals_single_runs():
    """Same decisions (integer and boolean leaves equal); floats equal up to
    the rounding of differently fused batched arithmetic, which sampling from
    the rank-deficient version-2 proposal amplifies to about 1e-9 over 60 steps.
    The per-step MAP index is left out: at the second step every particle has
    the same weight (from a known start the scan is invariant to the first
    pose sample), so the argmax is decided by rounding."""
    sc, data = bench_runs()
    obs = Observations(*(jnp.asarray(a) for a in data.observations))
    config = bench_config(sc, num_particles=N, version=2)
    params = fs.make_params(sc.control_cov, sc.meas_cov, config)
    keys = jax.random.split(jax.random.PRNGKey(2), 3)
    batched = jax.jit(run_batch, static_argnums=0)(config, params, jnp.asarray(data.controls), obs, keys, known_prior(sc))
    for i in range(3):
        single = run_jit(fs.build(config), params, known_prior(sc), jnp.asarray(data.controls[i]), jax.tree.map(lambda a: a[i], obs), keys[i])
        got_state, got_out = jax.tree.map(lambda a: a[i], batched)
        no_index = lambda out: out._replace(particles=out.particles._replace(map_index=None))  # noqa: E731
        got_out, want_out = no_index(got_out), no_index(single[1])
        for got, want in zip(jax.tree.leaves((got_state, got_out)), jax.tree.leaves((single[0], want_out))):
            if jnp.issubdtype(want.dtype, jnp.floating):
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)
            else:
                np.testing.assert_array_equal(got, want)


def test_jit_equals_eager():
    config = fs.FastSLAMConfig(RandomWalk(), SENSOR, 6, 1.0, num_particles=3, version=1, association="ml")
    params = ML_PARAMS._replace(control_cov=jnp.diag(jnp.array([0.05, 0.05, 0.01])) ** 2)
    prior = Gaussian(jnp.array([0.5, -0.2, 0.3]), jnp.diag(jnp.array([0.01, 0.01, 1e-4])))
    jit_state = eager_state = fs.init(params, prior, config, jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    control = jnp.array([0.2, 0.1, 0.05])
    pose = np.array([0.5, -0.2, 0.3])
    for t, seen in enumerate([[0, 1, 4], [4, 1, 2, 3], [5, 0]]):
        pose = pose + np.asarray(control)
        z = np.asarray(jax.vmap(SENSOR.h, (None, 0))(jnp.asarray(pose), jnp.asarray(MAP[seen])))
        z = z + rng.normal(0.0, [0.05, 0.02], z.shape)
        obs = Observations(jnp.zeros((4, 2)).at[: len(seen)].set(z), jnp.arange(4) < len(seen), jnp.full(4, -1, jnp.int32))
        key = jax.random.fold_in(jax.random.PRNGKey(1), t)
        jit_state, jit_out = step_jit(params, jit_state, control, obs, key, config=config)
        with jax.disable_jit():
            eager_state, eager_out = fs.step(params, eager_state, control, obs, key, config=config)
        for got, want in zip(jax.tree.leaves((jit_state, jit_out)), jax.tree.leaves((eager_state, eager_out))):
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert np.all(jit_state.particles.active.sum(1) == 6)
    assert len(set(np.exp(np.asarray(jit_state.log_weights)).round(12))) == 3  # distinct weights: no ties


@pytest.mark.parametrize("version", [1, 2])
def test_weights_normalised_ess_bounded_and_map_particle(version):
    sc, controls, obs, truth = bench_data()
    config = bench_config(sc, num_particles=N, version=version)
    final, out = run_jit(fs.build(config), fs.make_params(sc.control_cov, sc.meas_cov, config), known_prior(sc), controls, obs, jax.random.PRNGKey(4))
    assert abs(float(logsumexp(final.log_weights))) < 1e-12
    ess = np.asarray(out.particles.ess)
    assert np.all((ess >= 1.0 - 1e-9) & (ess <= N + 1e-9))
    assert np.all(np.asarray(out.particles.resampled) == (ess < 0.75 * N)) and out.particles.resampled.any()
    means, covs, active, weights = fs.particle_maps(final)
    i = int(final.map_index)
    assert weights[i] == weights.max()
    for got, want in zip(fs.final_map(final)[:3], (means[i], covs[i], active[i])):
        np.testing.assert_array_equal(got, want)
    err = np.linalg.norm(np.asarray(out.core.pose_mean[:, :2]) - truth[:, :2], axis=1)
    assert err.max() < 0.5


@pytest.mark.parametrize("version", [pytest.param(1, marks=pytest.mark.slow), 2])
def test_gradients_match_finite_differences_and_stop_gradient_keeps_values(version):
    """Gradients w.r.t. log-scales of Q and R, with stop-gradient resampling.

    Up to the first resampling the log-likelihood increments are smooth in the
    parameters (fixed key), so their gradient must equal central differences;
    the forward values must equal those of plain resampling, and the gradient
    of the whole run must be finite.
    """
    sc, controls, obs, _ = bench_data()
    plain = bench_config(sc, num_particles=N, version=version)
    sg = dataclasses.replace(plain, stop_gradient=True)
    params = fs.make_params(sc.control_cov, sc.meas_cov, plain)

    def increments(log_scale, config):
        scaled = fs.FastSLAMParams(params.control_cov * jnp.exp(log_scale[0]), params.meas_cov * jnp.exp(log_scale[1]))
        return run_jit(fs.build(config), scaled, known_prior(sc), controls, obs, jax.random.PRNGKey(0))[1]

    @jax.jit
    def value_and_vjp(log_scale, cotangent):
        values, pullback = jax.vjp(lambda x: increments(x, sg).core.log_likelihood, log_scale)
        return values, pullback(cotangent)[0]

    x = jnp.zeros(2)
    out = increments(x, plain)
    first = int(np.argmax(np.asarray(out.particles.resampled)))
    assert first >= 2 and out.particles.resampled.any()
    before = (jnp.arange(T) <= first).astype(float)
    values, grad_before = value_and_vjp(x, before)
    # the same values (XLA rounds a differently compiled program alike only to the last bit)
    np.testing.assert_allclose(values, out.core.log_likelihood, rtol=1e-14, atol=0)
    h = 1e-3
    partial_sum = lambda x: float(before @ increments(x, plain).core.log_likelihood)  # noqa: E731
    fd = [(partial_sum(x.at[i].set(h)) - partial_sum(x.at[i].set(-h))) / (2 * h) for i in range(2)]
    np.testing.assert_allclose(grad_before, fd, rtol=1e-4)
    _, grad = value_and_vjp(x, jnp.ones(T))
    assert np.all(np.isfinite(grad)) and np.all(grad != grad_before)


def test_float32_run_stays_finite_and_as_accurate_as_float64():
    sc, controls, obs, truth = bench_data()
    config = bench_config(sc, num_particles=N, version=2)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    params32 = fs.FastSLAMParams(f32(sc.control_cov), f32(sc.meas_cov))
    prior32 = Gaussian(f32(sc.initial_pose), f32(sc.initial_cov))
    obs32 = obs._replace(z=f32(obs.z))
    _, out32 = run_jit(fs.build(config), params32, prior32, f32(controls), obs32, jax.random.PRNGKey(0))
    _, out64 = run_jit(fs.build(config), fs.make_params(sc.control_cov, sc.meas_cov, config), known_prior(sc), controls, obs, jax.random.PRNGKey(0))
    assert out32.core.pose_mean.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(out32.core.pose_mean))) and np.all(np.isfinite(np.asarray(out32.core.log_likelihood)))
    err32 = np.linalg.norm(np.asarray(out32.core.pose_mean[:, :2], float) - truth[:, :2], axis=1)
    err64 = np.linalg.norm(np.asarray(out64.core.pose_mean[:, :2]) - truth[:, :2], axis=1)
    assert err32.max() < max(2.0 * err64.max(), 0.1)


def test_ml_association_reproduces_known_association_on_bench():
    sc, controls, obs, _ = bench_data()
    known = bench_config(sc, num_particles=N)
    ml = dataclasses.replace(known, association="ml")
    params = fs.make_params(sc.control_cov, sc.meas_cov, known)
    final_k, out_k = run_jit(fs.build(known), params, known_prior(sc), controls, obs, jax.random.PRNGKey(5))
    final_m, out_m = run_jit(fs.build(ml), params, known_prior(sc), controls, obs, jax.random.PRNGKey(5))
    np.testing.assert_allclose(out_m.core.pose_mean, out_k.core.pose_mean, atol=1e-9)
    np.testing.assert_array_equal(final_m.particles.active.sum(1), final_k.particles.active.sum(1))
    means_k, _, active_k, *_ = fs.final_map(final_k)
    means_m, _, active_m, *_ = fs.final_map(final_m)
    np.testing.assert_allclose(np.sort(means_m[active_m], axis=0), np.sort(means_k[active_k], axis=0), atol=1e-9)


def test_make_runs_in_the_monte_carlo_runner():
    sc, data = bench_runs()
    filt, params = fs.make("fastslam1", sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, particles=10)
    assert filt.name == "fastslam1" and filt.config.version == 1 and filt.config.num_particles == 10
    result = run_monte_carlo(filt, params, data_source(data), 3, initial_cov=sc.initial_cov, progress=False)
    assert result.pose_mean.shape == (3, T, 3) and np.all(np.isfinite(result.pose_mean))
    assert np.all(result.overflow == 0) and np.all(result.map_active.sum(-1) > 0)
    assert np.all(np.isnan(result.nees_map_final))


@pytest.mark.parametrize(
    "name,options,match",
    [
        ("fastslam3", {}, "unknown FastSLAM variant"),
        ("fastslam1", {"particles": 0}, "num_particles"),
        ("fastslam1", {"association": "nn"}, "association"),
        ("fastslam1", {"resampler": "bogus"}, "resampling scheme"),
        ("fastslam1", {"ess_threshold": 1.5}, "threshold"),
        ("fastslam1", {"min_seen": -1}, "min_seen"),
        ("fastslam1", {"new_landmark_gate": 0.0}, "new_landmark_gate"),
    ],
)
def test_make_rejects_bad_options(name, options, match):
    sc, _ = bench_runs()
    with pytest.raises(ValueError, match=match):
        fs.make(name, sc.motion, sc.sensor, 20, sc.dt, sc.control_cov, sc.meas_cov, **options)


@pytest.mark.parametrize(
    "control_cov,meas_cov,match",
    [(np.eye(3), np.eye(2), "control_cov"), (np.eye(2), np.zeros((2, 2)), "meas_cov"), (-np.eye(2), np.eye(2), "control_cov")],
)
def test_make_rejects_bad_covariances(control_cov, meas_cov, match):
    sc, _ = bench_runs()
    with pytest.raises(ValueError, match=match):
        fs.make("fastslam1", sc.motion, sc.sensor, 20, sc.dt, control_cov, meas_cov)
