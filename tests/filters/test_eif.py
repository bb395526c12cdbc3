"""EIF-SLAM: equal to EKF-SLAM and to the NumPy reference, fill-in, CG recovery, NN/JCBB, jit = eager.

One small map (6 landmarks, a 4 m sensor, 12 steps, 2 runs): some landmark
pairs are seen together, others never, so the fill-in of Y comes from
marginalising the pose. Every filter program is compiled once per module.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.baselines import numpy_eif
from jaxslam.filters import eif, ekf
from jaxslam.filters.base import run
from jaxslam.filters.ekf_association import AssociationConfig
from jaxslam.linalg import conjugate_gradient
from jaxslam.models import RangeBearing
from jaxslam.sim import bench_scenario, simulate
from jaxslam.types import Gaussian, Observations

STEPS, L, K, RUNS = 12, 6, 4, 2
LANDMARKS = np.array([[-1.0, 2.0], [1.0, -2.0], [3.0, 2.2], [5.0, -1.5], [7.0, 2.5], [-3.0, -2.0]])
SCENARIO = dataclasses.replace(bench_scenario(STEPS, L), landmarks=LANDMARKS, sensor=RangeBearing(max_range=4.0), max_obs=K)
PARAMS = ekf.EKFParams(jnp.asarray(SCENARIO.control_cov), jnp.asarray(SCENARIO.meas_cov))
D = 3


def _config(**options) -> eif.EIFConfig:
    return eif.EIFConfig(SCENARIO.motion, SCENARIO.sensor, L, SCENARIO.dt, **options)


def _runs(filt, data, prior_cov):
    """The filter over every run: one compiled program, vmapped over runs."""
    obs = Observations(jnp.asarray(data.z), jnp.asarray(data.valid), jnp.asarray(data.label, jnp.int32))
    one = lambda pose, controls, obs: run(filt, PARAMS, Gaussian(pose, jnp.asarray(prior_cov)), controls, obs)  # noqa: E731
    return jax.jit(jax.vmap(one))(jnp.asarray(data.initial_pose), jnp.asarray(data.controls), obs)


@pytest.fixture(scope="module")
def data():
    return simulate(SCENARIO, RUNS, jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def eif_runs(data):
    return _runs(eif.build(_config()), data, SCENARIO.initial_cov)


def _active_rows(active) -> np.ndarray:
    return np.concatenate([np.arange(D), D + np.flatnonzero(np.repeat(np.asarray(active), 2))])


def test_equals_ekf_slam_on_the_same_data(data, eif_runs):
    """Means, covariances Y^-1, NIS and likelihood equal EKF-SLAM's (whose prior is the EIF's floored one) to 1e-8."""
    final, out = eif_runs
    floored = SCENARIO.initial_cov + _config().prior_floor * np.eye(D)
    ekf_final, ekf_out = _runs(ekf.build(ekf.EKFConfig(SCENARIO.motion, SCENARIO.sensor, L, SCENARIO.dt, landmark_outputs=False)), data, floored)
    np.testing.assert_allclose(out.core.pose_mean, ekf_out.core.pose_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.core.pose_cov, ekf_out.core.pose_cov, rtol=0, atol=1e-8 * np.abs(ekf_out.core.pose_cov).max())
    np.testing.assert_allclose(out.innovation.nis, ekf_out.innovation.nis, rtol=1e-8, atol=1e-8)
    np.testing.assert_array_equal(out.innovation.nis_dof, ekf_out.innovation.nis_dof)
    np.testing.assert_allclose(out.core.log_likelihood, ekf_out.core.log_likelihood, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(final.mean, ekf_final.mean, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(final.active, ekf_final.active)
    for r in range(RUNS):
        rows = _active_rows(final.active[r])
        cov = np.linalg.inv(np.asarray(final.info_matrix[r])[np.ix_(rows, rows)])
        want = np.asarray(ekf_final.cov[r])[np.ix_(rows, rows)]
        np.testing.assert_allclose(cov, want, rtol=0, atol=1e-8 * np.abs(want).max())
        estimate = eif.final_map(jax.tree.map(lambda a: a[r], final), _config())
        np.testing.assert_allclose(estimate.joint_cov, ekf_final.cov[r][D:, D:], rtol=0, atol=1e-8 * np.abs(want).max())
    assert not np.asarray(final.active).all()  # a never-seen landmark keeps zero rows
    unseen = np.flatnonzero(~np.repeat(np.asarray(final.active[0]), 2)) + D
    assert not np.asarray(final.info_matrix[0])[unseen].any() and not np.asarray(final.info_vector[0])[unseen].any()


def test_equals_the_numpy_reference(data, eif_runs):
    final, out = eif_runs
    refs = numpy_eif.filter_runs(
        data.controls, data.z, data.valid, data.label, data.initial_pose, SCENARIO.initial_cov, SCENARIO.control_cov, SCENARIO.meas_cov,
        motion=SCENARIO.motion, sensor=SCENARIO.sensor, num_landmarks=L, dt=SCENARIO.dt,
    )  # fmt: skip
    for r, ref in enumerate(refs):
        np.testing.assert_allclose(out.core.pose_mean[r], ref.pose_mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out.core.pose_cov[r], ref.pose_cov, rtol=0, atol=1e-9 * np.abs(ref.pose_cov).max())
        np.testing.assert_allclose(final.info_matrix[r], ref.info_matrix, rtol=0, atol=1e-9 * np.abs(ref.info_matrix).max())
        np.testing.assert_allclose(final.info_vector[r], ref.info_vector, rtol=0, atol=1e-9 * np.abs(ref.info_vector).max())
        np.testing.assert_array_equal(final.active[r], ref.active)


def test_marginalising_the_pose_fills_in_the_map_information(data, eif_runs):
    """Landmarks never seen in one scan are linked in Y (the pose marginalised between their
    sightings); the non-zero count is numpy's on the same Y, and the entries the active size squared."""
    final, out = eif_runs
    threshold = 1e-9
    for r in range(RUNS):
        y = np.asarray(final.info_matrix[r])
        rows = _active_rows(final.active[r])
        block = y[np.ix_(rows, rows)]
        assert out.sparsity.nonzeros[r, -1] == np.sum(np.abs(block) > threshold * np.diag(block).max())
        assert out.sparsity.entries[r, -1] == len(rows) ** 2
        labels = np.where(data.valid[r], data.label[r], -1)
        seen = sorted(set(labels[labels >= 0].tolist()))
        together = {(a, b) for scan in labels for a in scan for b in scan if a >= 0 and b >= 0}
        apart = [(a, b) for a in seen for b in seen if a < b and (a, b) not in together]
        assert apart, "the data must have landmark pairs never observed together"
        for a, b in apart:
            link = y[D + 2 * a : D + 2 * a + 2, D + 2 * b : D + 2 * b + 2]
            assert np.abs(link).max() > threshold * np.diag(block).max(), (a, b)
    assert np.all(np.diff(np.asarray(out.sparsity.entries), axis=1) >= 0)


def test_conjugate_gradients_converge_to_the_cholesky_mean(eif_runs):
    """From a perturbed warm start the error falls with the steps and vanishes after n (the active size)."""
    final, _ = eif_runs
    state = jax.tree.map(lambda a: a[0], final)
    padded = eif._padded(state.info_matrix, state.active, D)
    rows = jnp.concatenate([jnp.ones(D, bool), jnp.repeat(state.active, 2)])
    start = state.mean + 0.05 * jnp.sin(1.3 * jnp.arange(state.mean.shape[0])) * rows
    n = len(_active_rows(state.active))

    def energy_error(steps):  # what CG minimises over its Krylov space: (x - x*)^T Y (x - x*)
        e = conjugate_gradient(padded, state.info_vector, start, steps) - state.mean
        return float(e @ padded @ e)

    errors = [energy_error(steps) for steps in (0, 2, 5, n)]
    assert errors[0] > 1.0 and errors[0] > errors[1] > errors[2] and errors[3] < 1e-12 * errors[0]


def test_cg_filter_with_enough_steps_equals_cholesky(data, eif_runs):
    """mean_recovery="cg", warm-started from the prediction, with n steps per update: the Cholesky filter."""
    _, out = eif_runs
    steps = D + 2 * L
    cg_final, cg_out = _runs(eif.build(_config(mean_recovery="cg", cg_iterations=steps)), data, SCENARIO.initial_cov)
    np.testing.assert_allclose(cg_out.core.pose_mean, out.core.pose_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cg_out.core.pose_cov, out.core.pose_cov, rtol=0, atol=1e-10)


@pytest.mark.parametrize("method, candidates", [("nn", 16), ("jcbb", K)])
def test_unknown_association_equals_known_on_a_well_separated_map(data, eif_runs, method, candidates):
    """NN over all landmarks and JCBB over the K candidates nearest the scan label every observation
    consistently (one slot per true landmark) and filter as the known labels do."""
    _, known = eif_runs
    filt = eif.build(_config(association=AssociationConfig(method), candidates=candidates))
    assert not filt.labelled_map
    _, out = _runs(filt, data, SCENARIO.initial_cov)
    np.testing.assert_allclose(out.core.pose_mean, known.core.pose_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.core.pose_cov, known.core.pose_cov, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.innovation.nis, known.innovation.nis, rtol=1e-8, atol=1e-8)
    labels, valid = np.asarray(out.association.labels), np.asarray(data.valid)
    assert (labels[valid] >= 0).all() and not np.asarray(out.association.truncated).any()
    pairs = set(zip(data.label[valid].tolist(), labels[valid].tolist()))
    assert len({a for a, _ in pairs}) == len(pairs) == len({b for _, b in pairs})  # a bijection
    assert np.asarray(out.association.created).sum() == sum(len(set(data.label[r][data.valid[r]])) for r in range(RUNS))


def test_jit_and_vmap_equal_eager_on_two_steps(data, eif_runs):
    """The first two steps of run 0 filtered alone, without jit, equal the jitted vmap over runs."""
    _, out = eif_runs
    first = lambda a: jnp.asarray(a[0, :2])  # noqa: E731
    obs = Observations(first(data.z), first(data.valid), first(data.label).astype(jnp.int32))
    _, eager = run(eif.build(_config()), PARAMS, Gaussian(jnp.asarray(data.initial_pose[0]), jnp.asarray(SCENARIO.initial_cov)), first(data.controls), obs)
    for got, want in zip(jax.tree.leaves(eager), jax.tree.leaves(jax.tree.map(lambda a: a[0, :2], out))):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_bad_inputs_are_one_line_errors(data):
    filt = eif.build(_config())
    prior = Gaussian(jnp.zeros(3), jnp.zeros((3, 3)))
    obs = Observations(jnp.asarray(data.z[0]), jnp.asarray(data.valid[0]), jnp.asarray(data.label[0], jnp.int32))
    singular = PARAMS._replace(control_cov=jnp.diag(jnp.array([0.01, 0.0])))
    for call, match in [
        (lambda: run(filt, singular, prior, jnp.asarray(data.controls[0]), obs), "control_cov .*positive definite"),
        (lambda: run(eif.build(_config(prior_floor=0.0)), PARAMS, prior, jnp.asarray(data.controls[0]), obs), "prior cov .*positive definite"),
        (lambda: run(filt, PARAMS, prior, jnp.asarray(data.controls[0, :, :1]), obs), "controls must have shape"),
        (lambda: _config(mean_recovery="lu"), "mean_recovery must be one of"),
        (lambda: _config(association=AssociationConfig("nn", max_misses=3)), "no landmark management"),
    ]:
        with pytest.raises(ValueError, match=match) as err:
            call()
        assert "\n" not in str(err.value)
