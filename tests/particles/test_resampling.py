"""Particle machinery: resampling schemes, ESS, adaptive and stop-gradient resampling; Gaussian
sampling, weighted pose estimates and landmark EKFs."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from jaxslam.linalg import inverse_2x2
from jaxslam.models import RandomWalk, RelativePosition
from jaxslam.particles import (
    RESAMPLERS,
    adaptive,
    effective_sample_size,
    get_resampler,
    innovation,
    landmark_init,
    landmark_posterior,
    log_mean_weight,
    log_normal_2d,
    multinomial,
    new_landmark_log_likelihood,
    normalize_log_weights,
    resample,
    residual,
    sample_motion,
    sample_motions,
    sample_normal,
    sampling_factor,
    stop_gradient_resample,
    stratified,
    systematic,
    uniform_log_weights,
    weighted_estimate,
    weighted_pose,
)

SCHEMES = sorted(RESAMPLERS)
NUM_DRAWS = 4000
N = 10


def _random_log_weights(seed, size=N, dtype=np.float64):
    return np.random.default_rng(seed).normal(scale=1.5, size=size).astype(dtype)


def _normalised(log_w):
    w = np.exp(np.asarray(log_w, np.float64) - np.max(log_w))
    return w / w.sum()


def _offspring_counts(scheme, log_w, n, seed=0):
    """(NUM_DRAWS, N) offspring counts of each parent over independent keys."""
    keys = jax.random.split(jax.random.key(seed), NUM_DRAWS)
    ancestors = jax.vmap(lambda k: scheme(k, jnp.asarray(log_w), n))(keys)
    counts = jax.vmap(lambda a: jnp.bincount(a, length=len(log_w)))(ancestors)
    return np.asarray(ancestors), np.asarray(counts, np.float64)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [N, 25])
@pytest.mark.parametrize("name", SCHEMES)
def test_schemes_are_unbiased(name, n, dtype):
    log_w = _random_log_weights(1, dtype=dtype)
    ancestors, counts = _offspring_counts(RESAMPLERS[name], log_w, n)
    assert ancestors.dtype == np.int32
    assert ancestors.shape == (NUM_DRAWS, n)
    assert ancestors.min() >= 0 and ancestors.max() < N
    expected = n * _normalised(log_w)
    standard_error = counts.std(axis=0, ddof=1) / np.sqrt(NUM_DRAWS)
    np.testing.assert_array_less(np.abs(counts.mean(axis=0) - expected), 5 * standard_error + 1e-9)


def test_low_variance_schemes_beat_multinomial():
    log_w = _random_log_weights(2)
    w = _normalised(log_w)
    _, multi_counts = _offspring_counts(multinomial, log_w, N)
    multi_var = multi_counts.var(axis=0, ddof=1)
    # multinomial counts have variance n w (1 - w)
    np.testing.assert_allclose(multi_var.sum(), N * (1 - np.sum(w**2)), rtol=0.1)
    for scheme in (stratified, systematic, residual):
        _, counts = _offspring_counts(scheme, log_w, N, seed=1)
        assert counts.var(axis=0, ddof=1).sum() < 0.75 * multi_var.sum(), scheme.__name__


def test_systematic_gives_floor_or_ceil_copies():
    log_w = _random_log_weights(3)
    expected = N * _normalised(log_w)
    _, counts = _offspring_counts(systematic, log_w, N)
    assert np.all((counts == np.floor(expected)) | (counts == np.ceil(expected)))


def kitagawa_stratified(weights, uniforms):
    """Kitagawa's stratified resampling written as a running sum (as PHD-SLAM 3.0's resample.m
    does): parent i covers [c_{i-1}, c_i) of the n strata, c = n cumsum(w); stratum k takes the
    parent whose cover holds k + U_k."""
    n = len(uniforms)
    ancestors, k, covered = [], 0, 0.0
    for i, wi in enumerate(weights):
        covered += n * wi
        while k < n and k + uniforms[k] < covered:
            ancestors.append(i)
            k += 1
    return np.array(ancestors + [len(weights) - 1] * (n - k))


@pytest.mark.parametrize("n", [N, 25])
def test_stratified_matches_kitagawa_on_a_fixed_key(n):
    log_w = _random_log_weights(7)
    key = jax.random.key(11)
    got = np.asarray(stratified(key, jnp.asarray(log_w), n))
    uniforms = np.asarray(jax.random.uniform(key, (n,), dtype=jnp.float64))  # the U_k stratified draws from the key
    np.testing.assert_array_equal(got, kitagawa_stratified(_normalised(log_w), uniforms))
    assert len(set(got)) > 1


def test_residual_keeps_the_deterministic_copies():
    log_w = _random_log_weights(4)
    expected = N * _normalised(log_w)
    _, counts = _offspring_counts(residual, log_w, N)
    assert np.all(counts >= np.floor(expected))
    assert np.any(np.floor(expected) > 0)


@pytest.mark.parametrize("n", [1, 7, N])
@pytest.mark.parametrize("name", SCHEMES)
def test_degenerate_weights_select_the_only_particle(name, n):
    log_w = np.full(N, -np.inf)
    log_w[6] = 2.3
    keys = jax.random.split(jax.random.key(5), 50)
    ancestors = jax.vmap(lambda k: RESAMPLERS[name](k, jnp.asarray(log_w), n))(keys)
    np.testing.assert_array_equal(ancestors, 6)


@pytest.mark.parametrize("name", SCHEMES)
def test_zero_weight_particles_are_never_chosen(name):
    log_w = _random_log_weights(6)
    zero = [0, 3, 4, N - 1]
    log_w[zero] = -np.inf
    ancestors, counts = _offspring_counts(RESAMPLERS[name], log_w, N)
    assert not np.isin(ancestors, zero).any()
    assert np.all(counts[:, np.setdiff1d(np.arange(N), zero)].sum(axis=0) > 0)


def test_extreme_weight_ratios_do_not_overflow():
    log_w = jnp.array([0.0, -900.0, 800.0, -np.inf])
    for name in SCHEMES:
        ancestors = RESAMPLERS[name](jax.random.key(0), log_w, 8)
        np.testing.assert_array_equal(ancestors, 2)
    assert float(effective_sample_size(log_w)) == pytest.approx(1.0)


def test_effective_sample_size():
    assert float(effective_sample_size(jnp.full(N, 3.7))) == pytest.approx(N)
    degenerate = jnp.array([-np.inf, 0.4, -np.inf, -np.inf])
    assert float(effective_sample_size(degenerate)) == pytest.approx(1.0)
    log_w = jnp.log(jnp.array([0.5, 0.25, 0.25]))
    assert float(effective_sample_size(log_w)) == pytest.approx(1 / 0.375)
    assert float(effective_sample_size(log_w - 12.0)) == pytest.approx(1 / 0.375)


def test_normalize_and_log_mean_weight():
    log_w = _random_log_weights(7)
    log_w[2] = -np.inf
    normalised = normalize_log_weights(jnp.asarray(log_w))
    assert float(jnp.exp(normalised).sum()) == pytest.approx(1.0)
    np.testing.assert_allclose(np.exp(normalised), _normalised(log_w), rtol=1e-12)
    reference = np.log(np.mean(np.exp(log_w)))
    assert float(log_mean_weight(jnp.asarray(log_w))) == pytest.approx(reference, rel=1e-12)


@pytest.mark.parametrize("name", SCHEMES)
def test_adaptive_resamples_only_below_the_threshold(name):
    scheme = RESAMPLERS[name]
    log_w = jnp.log(jnp.array([0.5, 0.25, 0.25]))  # ESS = 8/3 of N = 3
    key = jax.random.key(8)
    ancestors, new_log_w, did = adaptive(scheme, 0.75)(key, log_w, 3)  # 2.25 < 8/3: keep
    assert not bool(did)
    np.testing.assert_array_equal(ancestors, np.arange(3))
    assert ancestors.dtype == jnp.int32
    np.testing.assert_array_equal(new_log_w, log_w)
    ancestors, new_log_w, did = adaptive(scheme, 0.95)(key, log_w, 3)  # 2.85 > 8/3: resample
    assert bool(did)
    np.testing.assert_array_equal(ancestors, scheme(key, log_w, 3))
    np.testing.assert_allclose(new_log_w, np.log(1 / 3), rtol=1e-15)


def test_adaptive_under_vmap_decides_per_particle_set():
    num, batch = 100, 64
    rng = np.random.default_rng(9)
    scales = np.linspace(0.0, 1.5, batch)[:, None]
    log_w = jnp.asarray(scales * rng.normal(size=(batch, num)))
    keys = jax.random.split(jax.random.key(10), batch)
    step = jax.jit(jax.vmap(lambda k, lw: adaptive(systematic, 0.75)(k, lw, num)))
    ancestors, new_log_w, did = step(keys, log_w)
    ess = jax.vmap(effective_sample_size)(log_w)
    np.testing.assert_array_equal(did, ess < 75.0)
    assert 0 < int(did.sum()) < batch
    drawn = jax.vmap(systematic, in_axes=(0, 0, None))(keys, log_w, num)
    did = np.asarray(did)
    np.testing.assert_array_equal(ancestors[did], drawn[did])
    np.testing.assert_allclose(new_log_w[did], np.log(1 / num), rtol=1e-15)
    kept = np.broadcast_to(np.arange(num), (int((~did).sum()), num))
    np.testing.assert_array_equal(ancestors[~did], kept)
    np.testing.assert_array_equal(new_log_w[~did], log_w[~did])


def test_adaptive_rejects_bad_arguments():
    with pytest.raises(ValueError, match="threshold"):
        adaptive(systematic, 1.5)
    with pytest.raises(ValueError, match="threshold"):
        adaptive(systematic, -0.1)
    with pytest.raises(ValueError, match="n must equal N"):
        adaptive(systematic, 0.5)(jax.random.key(0), jnp.zeros(5), 4)


def _log_weights_of(theta, y, b):
    """l_i(θ) = b_i - (y_i - θ)^2 / 2, so dl_i/dθ = y_i - θ."""
    return b - 0.5 * (y - theta) ** 2


def _score_problem(num=6):
    rng = np.random.default_rng(11)
    return jnp.asarray(rng.normal(size=num)), jnp.asarray(rng.normal(size=num)), 0.3


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("name", SCHEMES)
def test_stop_gradient_forward_pass_is_unchanged(name, dtype):
    scheme = RESAMPLERS[name]
    log_w = jnp.asarray(_random_log_weights(12), dtype)
    key = jax.random.key(13)
    for n in (N, 4):
        ancestors, new_log_w = stop_gradient_resample(scheme)(key, log_w, n)
        np.testing.assert_array_equal(ancestors, scheme(key, log_w, n))
        assert new_log_w.dtype == dtype and new_log_w.shape == (n,)
        np.testing.assert_array_equal(new_log_w, jnp.full(n, -np.log(n), dtype))


@pytest.mark.parametrize("name", SCHEMES)
def test_stop_gradient_score_for_one_draw(name):
    y, b, theta = _score_problem()
    sg_resample = stop_gradient_resample(RESAMPLERS[name])
    key = jax.random.key(14)

    def objective(t):
        _, new_log_w = sg_resample(key, _log_weights_of(t, y, b), 9)
        return jax.scipy.special.logsumexp(new_log_w)

    ancestors, _ = sg_resample(key, _log_weights_of(theta, y, b), 9)
    grad = jax.grad(objective)(theta)
    assert float(grad) == pytest.approx(float(jnp.mean(y[ancestors] - theta)), rel=1e-12)


@pytest.mark.parametrize("name", SCHEMES)
def test_stop_gradient_score_is_unbiased_for_the_log_mean_weight(name):
    y, b, theta = _score_problem()
    sg_resample = stop_gradient_resample(RESAMPLERS[name])

    def objective(t, key):
        _, new_log_w = sg_resample(key, _log_weights_of(t, y, b), len(y))
        return jax.scipy.special.logsumexp(new_log_w)

    keys = jax.random.split(jax.random.key(15), NUM_DRAWS)
    grads = np.asarray(jax.vmap(jax.grad(objective), in_axes=(None, 0))(theta, keys))
    w = _normalised(_log_weights_of(theta, y, b))
    analytic = float(np.sum(w * (np.asarray(y) - theta)))  # d/dθ log mean_i exp(l_i(θ))
    exact = jax.grad(lambda t: log_mean_weight(_log_weights_of(t, y, b)))(theta)
    assert float(exact) == pytest.approx(analytic, rel=1e-12)
    standard_error = grads.std(ddof=1) / np.sqrt(NUM_DRAWS)
    assert abs(grads.mean() - analytic) < 5 * standard_error


def test_stop_gradient_with_zero_weights_has_finite_gradients():
    y, b, theta = _score_problem()
    b = b.at[jnp.array([0, 4])].set(-jnp.inf)
    sg_resample = stop_gradient_resample(systematic)
    key = jax.random.key(16)

    def objective(t):
        _, new_log_w = sg_resample(key, _log_weights_of(t, y, b), 6)
        return jax.scipy.special.logsumexp(new_log_w)

    ancestors, _ = sg_resample(key, _log_weights_of(theta, y, b), 6)
    assert not np.isin(ancestors, [0, 4]).any()
    grad = jax.grad(objective)(theta)
    assert np.isfinite(float(grad))
    assert float(grad) == pytest.approx(float(jnp.mean(y[ancestors] - theta)), rel=1e-12)


def test_adaptive_stop_gradient_gradients_in_both_branches():
    y, b, theta = _score_problem()
    key = jax.random.key(17)

    def objective(t, threshold):
        _, new_log_w, _ = adaptive(stratified, threshold, stop_gradient=True)(
            key, _log_weights_of(t, y, b), len(y)
        )
        return jax.scipy.special.logsumexp(new_log_w)

    kept = jax.grad(objective)(theta, 0.0)
    w = _normalised(_log_weights_of(theta, y, b))
    assert float(kept) == pytest.approx(float(np.sum(w * (np.asarray(y) - theta))), rel=1e-12)
    ancestors = stratified(key, _log_weights_of(theta, y, b), len(y))
    resampled = jax.grad(objective)(theta, 1.0)
    assert float(resampled) == pytest.approx(float(jnp.mean(y[ancestors] - theta)), rel=1e-12)


@pytest.mark.parametrize("name", SCHEMES)
def test_jit_and_vmap_match_eager(name):
    scheme = RESAMPLERS[name]
    log_w = jnp.asarray(_random_log_weights(18))
    key = jax.random.key(19)
    jitted = jax.jit(scheme, static_argnums=2)
    np.testing.assert_array_equal(jitted(key, log_w, 7), scheme(key, log_w, 7))
    raw_key = jax.random.PRNGKey(20)
    np.testing.assert_array_equal(jitted(raw_key, log_w, 7), scheme(raw_key, log_w, 7))
    keys = jax.random.split(key, 5)
    batch = jnp.stack([jnp.asarray(_random_log_weights(s)) for s in range(5)])
    batched = jax.jit(jax.vmap(scheme, in_axes=(0, 0, None)), static_argnums=2)(keys, batch, N)
    for i in range(5):
        np.testing.assert_array_equal(batched[i], scheme(keys[i], batch[i], N))
    adaptive_step = adaptive(scheme, 0.9, stop_gradient=True)
    eager = adaptive_step(key, log_w, N)
    compiled = jax.jit(adaptive_step, static_argnums=2)(key, log_w, N)
    for a, c in zip(eager, compiled):
        np.testing.assert_array_equal(a, c)


def test_float32_stays_float32():
    log_w = jnp.asarray(_random_log_weights(21), jnp.float32)
    assert effective_sample_size(log_w).dtype == jnp.float32
    assert normalize_log_weights(log_w).dtype == jnp.float32
    assert log_mean_weight(log_w).dtype == jnp.float32
    for threshold in (0.0, 1.0):
        ancestors, new_log_w, _ = adaptive(residual, threshold)(jax.random.key(0), log_w, N)
        assert ancestors.dtype == jnp.int32 and new_log_w.dtype == jnp.float32


class _Particles(NamedTuple):
    pose: jax.Array
    cov: jax.Array
    label: jax.Array


def test_resample_gathers_every_leaf():
    num = 5
    particles = _Particles(
        pose=jnp.arange(num * 3.0).reshape(num, 3),
        cov=jnp.arange(num * 4.0).reshape(num, 2, 2),
        label=jnp.arange(num) * 10,
    )
    ancestors = jnp.array([4, 4, 0, 2, 1, 1, 3], dtype=jnp.int32)
    out = jax.jit(resample)(particles, ancestors)
    assert isinstance(out, _Particles)
    for leaf, original in zip(out, particles):
        assert leaf.shape == (7,) + original.shape[1:]
        np.testing.assert_array_equal(leaf, np.asarray(original)[np.asarray(ancestors)])


def test_resample_rejects_bad_trees_and_ancestors():
    ancestors = jnp.array([0, 1], dtype=jnp.int32)
    with pytest.raises(ValueError, match="disagree"):
        resample({"a": jnp.zeros(3), "b": jnp.zeros((4, 2))}, ancestors)
    with pytest.raises(ValueError, match="scalar leaf"):
        resample({"a": jnp.zeros(3), "b": jnp.zeros(())}, ancestors)
    with pytest.raises(ValueError, match="integer"):
        resample({"a": jnp.zeros(3)}, jnp.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="1-D"):
        resample({"a": jnp.zeros(3)}, jnp.zeros((2, 2), jnp.int32))


def test_registry():
    assert set(RESAMPLERS) == {"multinomial", "stratified", "systematic", "residual"}
    assert get_resampler("systematic") is systematic
    assert get_resampler("residual") is residual
    with pytest.raises(ValueError) as info:
        get_resampler("sytematic")
    for name in RESAMPLERS:
        assert name in str(info.value)


@pytest.mark.parametrize("name", SCHEMES)
def test_schemes_reject_bad_inputs(name):
    scheme = RESAMPLERS[name]
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="1-D"):
        scheme(key, jnp.zeros((2, 3)), 3)
    with pytest.raises(ValueError, match="1-D"):
        scheme(key, jnp.zeros(0), 3)
    with pytest.raises(ValueError, match="floating"):
        scheme(key, jnp.zeros(3, jnp.int32), 3)
    with pytest.raises(ValueError, match=">= 1"):
        scheme(key, jnp.zeros(3), 0)
    with pytest.raises(ValueError, match="static"):
        scheme(key, jnp.zeros(3), 2.5)
    with pytest.raises(ValueError, match="static"):
        jax.jit(scheme)(key, jnp.zeros(3), 3)


def test_uniform_log_weights():
    log_w = uniform_log_weights(4, jnp.float32)
    assert log_w.shape == (4,) and log_w.dtype == jnp.float32
    np.testing.assert_allclose(np.exp(np.asarray(log_w, np.float64)), 0.25, rtol=1e-6)


# --- Gaussian sampling -------------------------------------------------------

def _rank_deficient_cov():
    a = np.array([[1.0, 0.5], [0.2, -1.0], [1.2, -0.5]])
    return a @ a.T, np.linalg.svd(a.T)[2][-1]  # rank 2, and its null vector


@pytest.mark.parametrize("scale", [1.0, 0.0])
def test_sampling_factor_of_a_singular_covariance_reproduces_it(scale):
    cov, _ = _rank_deficient_cov()
    cov = scale * cov
    factor = np.asarray(sampling_factor(jnp.asarray(cov)))
    assert np.all(np.isfinite(factor)) and np.allclose(np.triu(factor, 1), 0.0)
    np.testing.assert_allclose(factor @ factor.T, cov, atol=1e-12)


def test_sample_normal_has_the_moments_and_stays_in_the_range_of_the_covariance():
    cov, null = _rank_deficient_cov()
    mean = np.array([1.0, -2.0, 0.3])
    x = np.asarray(sample_normal(jax.random.PRNGKey(0), jnp.asarray(mean), jnp.asarray(cov), 20000))
    assert x.shape == (20000, 3)
    np.testing.assert_allclose(x.mean(0), mean, atol=0.05)
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.08)
    assert np.max(np.abs((x - mean) @ null)) < 1e-6  # no spread along the null direction
    assert sample_normal(jax.random.PRNGKey(0), jnp.zeros(3, jnp.float32), jnp.eye(3, dtype=jnp.float32), 2).dtype == jnp.float32


def test_sample_motion_perturbs_the_control_and_sample_motions_splits_the_key():
    motion, q = RandomWalk(), jnp.diag(jnp.array([0.1, 0.2, 0.05])) ** 2
    pose, control = jnp.array([1.0, 2.0, 0.5]), jnp.array([0.3, -0.1, 0.02])
    np.testing.assert_allclose(sample_motion(motion, pose, control, jnp.zeros((3, 3)), 1.0, jax.random.PRNGKey(1)), pose + control, atol=1e-14)
    draws = jax.jit(jax.vmap(lambda k: sample_motion(motion, pose, control, q, 1.0, k)))(jax.random.split(jax.random.PRNGKey(2), 20000))
    scale = np.sqrt(np.diag(q))
    np.testing.assert_allclose(np.cov(np.asarray(draws).T) / np.outer(scale, scale), np.eye(3), atol=0.05)  # 5 / sqrt(draws)
    poses = jnp.stack([pose, pose + 1.0])
    batch = sample_motions(motion, poses, control, q, 1.0, jax.random.PRNGKey(3))
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    for i in range(2):
        np.testing.assert_array_equal(batch[i], sample_motion(motion, poses[i], control, q, 1.0, keys[i]))


# --- weighted estimates ------------------------------------------------------


def test_weighted_pose_averages_the_heading_on_the_circle():
    poses = np.array([[0.0, 1.0, np.pi - 0.1], [2.0, 0.0, -np.pi + 0.2], [1.0, 3.0, np.pi - 0.05]])
    covs = np.stack([np.diag([0.1, 0.2, 0.01]) * (i + 1) for i in range(3)])
    w = np.array([0.5, 0.3, 0.2])
    mean, cov = weighted_pose(jnp.asarray(poses), jnp.asarray(covs), jnp.log(jnp.asarray(w)), 0)
    # reference: complex mean of the headings about particle 0, deviations wrapped
    th = poses[0, 2] + np.angle(np.sum(w * np.exp(1j * (poses[:, 2] - poses[0, 2]))))
    want_mean = np.append(w @ poses[:, :2], th)
    dev = poses - want_mean
    dev[:, 2] = np.angle(np.exp(1j * dev[:, 2]))
    want_cov = np.einsum("n,ni,nj->ij", w, dev, dev) + np.einsum("n,nij->ij", w, covs)
    np.testing.assert_allclose(mean, want_mean, rtol=1e-12)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-12, atol=1e-15)
    assert abs(float(mean[2]) - np.pi) < 0.1  # not the naive average near 0
    _, point_cov = weighted_pose(jnp.asarray(poses), None, jnp.log(jnp.asarray(w)), 0)
    np.testing.assert_allclose(point_cov, want_cov - np.einsum("n,nij->ij", w, covs), rtol=1e-12, atol=1e-15)


def test_weighted_estimate_normalises_and_picks_the_heaviest_particle():
    rng = np.random.default_rng(4)
    poses, log_w = rng.normal(size=(6, 3)), rng.normal(size=6) - 3.0
    est = weighted_estimate(jnp.asarray(log_w), jnp.asarray(poses))
    np.testing.assert_allclose(est.log_likelihood, logsumexp(log_w), rtol=1e-12)
    np.testing.assert_allclose(est.log_weights, log_w - logsumexp(log_w), rtol=1e-12)
    assert int(est.best) == int(np.argmax(log_w))
    mean, cov = weighted_pose(jnp.asarray(poses), jnp.zeros((6, 3, 3)), est.log_weights, est.best)
    np.testing.assert_allclose(est.pose_mean, mean, rtol=1e-12)
    np.testing.assert_allclose(est.pose_cov, cov, rtol=1e-12)


# --- landmark EKF ------------------------------------------------------------

WORLD = RelativePosition(frame="world")  # z = m - p: linear, so the EKF is the Kalman filter
R_2 = np.array([[0.04, 0.01], [0.01, 0.09]])


def test_inverse_2x2_and_log_normal_2d():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(4, 2, 2))
    s = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(2)
    inv, det = inverse_2x2(jnp.asarray(s))
    np.testing.assert_allclose(inv, np.linalg.inv(s), rtol=1e-10)
    np.testing.assert_allclose(det, np.linalg.det(s), rtol=1e-12)
    x = rng.normal(size=2)
    maha = x @ np.linalg.inv(s[0]) @ x
    np.testing.assert_allclose(log_normal_2d(maha, np.log(np.linalg.det(s[0]))), multivariate_normal(np.zeros(2), s[0]).logpdf(x), rtol=1e-12)
    v = np.array([0.2, 0.3])
    d = v * np.sqrt(5.0 / (v @ np.linalg.solve(R_2, v)))  # at squared Mahalanobis distance 5
    np.testing.assert_allclose(new_landmark_log_likelihood(jnp.asarray(R_2), 5.0), multivariate_normal(np.zeros(2), R_2).logpdf(d), rtol=1e-12)


@pytest.mark.parametrize("pose_known", [True, False])
def test_landmark_ekf_is_the_kalman_filter_for_a_linear_sensor(pose_known):
    pose, m, p, z = np.array([1.0, -1.0, 0.4]), np.array([3.0, 2.0]), np.array([[0.3, 0.05], [0.05, 0.2]]), np.array([2.2, 2.9])
    sigma = np.diag([0.02, 0.03, 0.01])
    inn = innovation(WORLD, jnp.asarray(pose), None if pose_known else jnp.asarray(sigma), jnp.asarray(m), jnp.asarray(p), jnp.asarray(R_2), jnp.asarray(z))
    nu = z - (m - pose[:2])
    s = p + R_2 + (0.0 if pose_known else sigma[:2, :2])  # Hx = [-I 0], Hm = I
    np.testing.assert_allclose(inn.nu, nu, rtol=1e-12)
    np.testing.assert_allclose(inn.nis, nu @ np.linalg.solve(s, nu), rtol=1e-10)
    np.testing.assert_allclose(inn.log_lik, multivariate_normal(np.zeros(2), s).logpdf(nu), rtol=1e-10)
    if pose_known:
        m_post, p_post = landmark_posterior(inn, jnp.asarray(m), jnp.asarray(p), jnp.asarray(R_2))
        gain = p @ np.linalg.inv(p + R_2)
        np.testing.assert_allclose(m_post, m + gain @ nu, rtol=1e-10)
        np.testing.assert_allclose(p_post, np.linalg.inv(np.linalg.inv(p) + np.linalg.inv(R_2)), rtol=1e-10)
    m_new, p_new = landmark_init(WORLD, jnp.asarray(pose), jnp.asarray(R_2), jnp.asarray(z))
    np.testing.assert_allclose(m_new, pose[:2] + z, rtol=1e-12)
    np.testing.assert_allclose(p_new, R_2, rtol=1e-12)
