import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from jaxslam.analysis.consistency import (
    average_over_runs,
    chi2_average_test,
    chi2_bounds,
    consistency_summary,
    departure_time,
    landmark_nees,
    map_nees,
    nees,
    pose_error,
    pose_nees,
    position_nees,
    wrap_angle,
)


def random_spd(rng, shape, d):
    a = rng.normal(size=shape + (d, d))
    return a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(d)


def test_wrap_angle_range_and_equivalence():
    a = np.linspace(-20.0, 20.0, 4001)
    w = np.asarray(wrap_angle(a))
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    k = (a - w) / (2 * np.pi)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    np.testing.assert_allclose(wrap_angle(jnp.array([np.pi, -np.pi, 3 * np.pi, 0.3])),
                               [np.pi, np.pi, np.pi, 0.3], atol=1e-12)
    assert float(jax.grad(lambda x: wrap_angle(x))(7.0)) == 1.0


def test_pose_error_wraps_heading_only():
    est = jnp.array([1.0, 2.0, np.pi - 0.05])
    truth = jnp.array([0.5, 2.5, -np.pi + 0.05])
    np.testing.assert_allclose(pose_error(est, truth), [0.5, -0.5, -0.1], atol=1e-12)


def test_nees_equals_closed_form_batched():
    rng = np.random.default_rng(0)
    cov = random_spd(rng, (4, 5), 3)
    err = rng.normal(size=(4, 5, 3))
    expected = np.einsum("...i,...i->...", err, np.linalg.solve(cov, err[..., None])[..., 0])
    np.testing.assert_allclose(nees(err, cov), expected, rtol=1e-10)
    # diagonal covariance: sum of e_i^2 / sigma_i^2
    np.testing.assert_allclose(nees(jnp.array([1.0, 2.0]), jnp.diag(jnp.array([4.0, 0.25]))),
                               1.0 / 4.0 + 4.0 / 0.25, rtol=1e-12)
    # one covariance broadcast against many errors, and under jit
    np.testing.assert_allclose(jax.jit(nees)(err, cov[0, 0]),
                               np.einsum("...i,ij,...j->...", err, np.linalg.inv(cov[0, 0]), err),
                               rtol=1e-10)


def test_nees_gradient_is_twice_whitened_error():
    rng = np.random.default_rng(1)
    cov = random_spd(rng, (), 3)
    err = rng.normal(size=3)
    grad = jax.grad(nees)(jnp.asarray(err), jnp.asarray(cov))
    np.testing.assert_allclose(grad, 2 * np.linalg.solve(cov, err), rtol=1e-10)


def test_nees_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="cov must have shape"):
        nees(jnp.zeros(3), jnp.eye(2))


def test_pose_and_position_nees():
    cov = jnp.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    truth = jnp.array([1.0, 1.0, np.pi - 0.1])
    mean = jnp.array([1.2, 0.7, -np.pi + 0.1])
    err = np.array([0.2, -0.3, 0.2])
    np.testing.assert_allclose(pose_nees(mean, cov, truth), err @ np.linalg.solve(cov, err), rtol=1e-10)
    np.testing.assert_allclose(position_nees(mean, cov, truth),
                               err[:2] @ np.linalg.solve(cov[:2, :2], err[:2]), rtol=1e-10)
    with pytest.raises(ValueError, match="truth must have shape"):
        pose_nees(mean, cov, truth[:2])


def test_landmark_nees_masks_inactive():
    rng = np.random.default_rng(2)
    covs = random_spd(rng, (6,), 2)
    covs[[1, 4]] = 0.0  # uninitialised slots: not positive definite
    truth = rng.normal(size=(6, 2))
    means = truth + rng.normal(size=(6, 2))
    active = np.array([True, False, True, True, False, True])
    value = landmark_nees(means, covs, truth, active)
    assert np.all(np.isnan(value[~active]))
    err = means - truth
    for i in np.flatnonzero(active):
        np.testing.assert_allclose(value[i], err[i] @ np.linalg.solve(covs[i], err[i]), rtol=1e-10)
    grad = jax.grad(lambda m: jnp.nansum(landmark_nees(m, covs, truth, active)))(jnp.asarray(means))
    assert np.all(np.isfinite(grad))
    np.testing.assert_array_equal(grad[~active], 0.0)


def test_map_nees_over_active_landmarks():
    rng = np.random.default_rng(3)
    L = 5
    active = np.array([True, True, False, True, False])
    full = random_spd(rng, (), 2 * L)
    keep = np.repeat(active, 2)
    full[~keep, :] = 0.0  # inactive rows/cols hold garbage
    full[:, ~keep] = 0.0
    truth = rng.normal(size=(L, 2))
    means = truth + rng.normal(size=(L, 2))
    value, dof = map_nees(means, full, truth, active)
    err = (means - truth)[active].ravel()
    sub = full[np.ix_(keep, keep)]
    np.testing.assert_allclose(value, err @ np.linalg.solve(sub, err), rtol=1e-10)
    assert int(dof) == 6
    # a block-diagonal map covariance gives the sum of the per-landmark NEES
    covs = random_spd(rng, (L,), 2)
    block = np.zeros((2 * L, 2 * L))
    for i in range(L):
        block[2 * i:2 * i + 2, 2 * i:2 * i + 2] = covs[i]
    value, _ = map_nees(means, block, truth, active)
    np.testing.assert_allclose(value, np.nansum(landmark_nees(means, covs, truth, active)), rtol=1e-10)
    value, dof = map_nees(means, block, truth, np.zeros(L, bool))
    assert float(value) == 0.0 and int(dof) == 0


def test_chi2_bounds_match_scipy_and_contain_dof():
    lo, hi = chi2_bounds(50, 3, 0.95)
    assert lo == pytest.approx(chi2.ppf(0.025, 150) / 50, rel=1e-12)
    assert hi == pytest.approx(chi2.ppf(0.975, 150) / 50, rel=1e-12)
    assert lo < 3 < hi
    dof = np.array([2.0, 4.0, 0.0, 6.5])
    lo, hi = chi2_bounds(10, dof, 0.99)
    np.testing.assert_allclose(lo[[0, 1, 3]], chi2.ppf(0.005, 10 * dof[[0, 1, 3]]) / 10, rtol=1e-12)
    np.testing.assert_allclose(hi[[0, 1, 3]], chi2.ppf(0.995, 10 * dof[[0, 1, 3]]) / 10, rtol=1e-12)
    assert np.isnan(lo[2]) and np.isnan(hi[2])
    nlo, nhi = chi2_bounds(10, dof, 0.99, normalise=True)
    np.testing.assert_allclose(nlo[[0, 1, 3]], lo[[0, 1, 3]] / dof[[0, 1, 3]], rtol=1e-12)
    assert np.all(nlo[[0, 1, 3]] < 1) and np.all(nhi[[0, 1, 3]] > 1)
    with pytest.raises(ValueError, match="confidence"):
        chi2_bounds(10, 3, 1.5)
    with pytest.raises(ValueError, match="num_runs"):
        chi2_bounds(0, 3)


def test_chi2_bounds_hold_the_confidence_of_scipys_chi2_distribution():
    """Each tail of N ANEES ~ chi2(N dof) beyond the bounds has mass (1 - c) / 2 (scipy's cdf),
    and averages of N draws of scipy's chi2(dof) fall inside with frequency c."""
    rng = np.random.default_rng(4)
    for runs, dof, confidence in [(1, 2, 0.95), (50, 3, 0.95), (10, 6.5, 0.99), (200, 2, 0.9)]:
        lo, hi = chi2_bounds(runs, dof, confidence)
        tail = 0.5 * (1.0 - confidence)
        assert chi2.cdf(runs * lo, runs * dof) == pytest.approx(tail, rel=1e-9)
        assert chi2.sf(runs * hi, runs * dof) == pytest.approx(tail, rel=1e-9)
        averages = chi2.rvs(dof, size=(20000, runs), random_state=rng).mean(axis=1)
        inside = np.mean((averages >= lo) & (averages <= hi))
        assert abs(inside - confidence) < 4 * np.sqrt(confidence * (1 - confidence) / 20000)
    test = chi2_average_test(chi2.rvs([2, 4, 6], size=(20000, 3), random_state=rng).T, np.array([[2.0], [4.0], [6.0]]), 0.95)
    assert test.dof == pytest.approx(4.0) and abs(test.fraction_inside - 0.95) < 4 * np.sqrt(0.95 * 0.05 / 20000)


def test_average_over_runs_ignores_nan_and_mask():
    x = np.array([[1.0, np.nan, 5.0], [3.0, np.nan, 7.0], [100.0, 2.0, 9.0]])
    mask = np.array([[True, True, True], [True, True, True], [False, True, True]])
    np.testing.assert_allclose(average_over_runs(x, mask), [2.0, 2.0, 7.0])
    out = average_over_runs(np.full((2, 2), np.nan))
    assert np.all(np.isnan(out))


def test_chi2_average_test_uses_the_runs_present():
    values = np.array([[1.0, 2.0], [np.nan, 4.0], [3.0, 0.5]])
    test = chi2_average_test(values, 2.0, 0.9)
    np.testing.assert_array_equal(test.runs, [2, 3])
    np.testing.assert_allclose(test.average, [2.0, 6.5 / 3])
    np.testing.assert_allclose(test.lower, [chi2.ppf(0.05, 4) / 2, chi2.ppf(0.05, 6) / 3])
    np.testing.assert_allclose(test.upper, [chi2.ppf(0.95, 4) / 2, chi2.ppf(0.95, 6) / 3])


def simulated_study(rng, R, T, scale):
    """Pose errors drawn from scale * P while the filter reports P; NIS likewise."""
    cov = random_spd(rng, (R, T), 3)
    err = np.sqrt(scale) * (np.linalg.cholesky(cov) @ rng.normal(size=(R, T, 3, 1)))[..., 0]
    nees_pose = np.asarray(nees(err, cov))
    nis_dof = 2 * rng.integers(0, 4, size=(R, T))
    nis_dof[:, :5] = 0  # no observation at all in the first steps
    nis = np.where(nis_dof > 0, scale * rng.chisquare(np.maximum(nis_dof, 1)), np.nan)
    return nees_pose, nis, nis_dof


def test_consistent_gaussian_errors_pass_and_overconfident_fail():
    rng = np.random.default_rng(4)
    R, T = 100, 200
    summary = consistency_summary(*simulated_study(rng, R, T, 1.0))
    assert summary["frac_inside_pose"] > 0.85
    assert summary["frac_inside_nis"] > 0.85
    assert summary["anees_pose"] == pytest.approx(3.0, abs=0.05)
    assert summary["anis"] == pytest.approx(1.0, abs=0.03)
    np.testing.assert_allclose(summary["anees_pose_bounds"], chi2_bounds(R, 3))
    assert not summary["nis_test"].valid[:5].any() and summary["nis_test"].valid[5:].all()
    inflated = consistency_summary(*simulated_study(rng, R, T, 2.0))
    assert inflated["frac_inside_pose"] < 0.05
    assert inflated["frac_inside_nis"] < 0.05
    assert inflated["anees_pose"] == pytest.approx(6.0, abs=0.1)


def test_consistency_summary_rejects_shapes():
    with pytest.raises(ValueError, match="nis_dof"):
        consistency_summary(np.ones((3, 4)), np.ones((3, 4)), np.ones((3, 5)))


def test_departure_time_of_hand_made_sequences():
    hi, dt = 4.0, 0.1
    inside = np.full(20, 3.0)
    assert departure_time(inside, hi, dt, 3) is None  # never leaves
    brief = inside.copy()
    brief[5:7] = 9.0  # 2 steps above, then back inside: not counted with 3 steps to persist
    assert departure_time(brief, hi, dt, 3) is None
    assert departure_time(brief, hi, dt, 2) == pytest.approx(0.6)
    stays = brief.copy()
    stays[12:] = 9.0  # leaves at step 12 (0-based) and stays out
    assert departure_time(stays, hi, dt, 3) == pytest.approx(1.3)
    assert departure_time(stays, np.full(20, hi), dt, 8) == pytest.approx(1.3)  # 8 steps remain: to the end counts
    late = inside.copy()
    late[-2:] = 9.0  # fewer steps left than persist_steps, above to the last one
    assert departure_time(late, hi, dt, 5) == pytest.approx(2.0 - 0.1)
    upper = np.full(20, hi)
    upper[12:14] = 10.0  # a per-step bound that holds the excursion in for two steps
    assert departure_time(stays, upper, dt, 3) == pytest.approx(1.5)
    gap = stays.copy()
    gap[14] = np.nan  # NaN counts as inside: steps 12 and 13 alone are too short
    assert departure_time(gap, hi, dt, 3) == pytest.approx(1.6)


def test_departure_time_equals_its_definition_on_random_sequences():
    rng = np.random.default_rng(5)
    for _ in range(50):
        above = rng.random(30) < 0.7
        average, p = np.where(above, 5.0, 1.0), int(rng.integers(1, 6))
        starts = [t for t in range(30) if above[t : t + min(p, 30 - t)].all()]
        want = None if not starts else (starts[0] + 1) * 0.5
        assert departure_time(average, 2.0, 0.5, p) == want


def test_departure_time_rejects_bad_inputs():
    with pytest.raises(ValueError, match="average"):
        departure_time(np.ones((2, 3)), 1.0, 0.1, 1)
    with pytest.raises(ValueError, match="upper"):
        departure_time(np.ones(3), np.ones(4), 0.1, 1)
    with pytest.raises(ValueError, match="dt"):
        departure_time(np.ones(3), 1.0, 0.0, 1)
    with pytest.raises(ValueError, match="persist_steps"):
        departure_time(np.ones(3), 1.0, 0.1, 0)
