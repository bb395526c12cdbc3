"""The relative-map EKF and the dual-map filter: equal to their NumPy references, to each other's
relative map, to EKF-SLAM on the bounds paper's Fig. 1 set-up up to linearisation, jit = eager.

One data set of shape (2 runs, 30 steps, K = 4, L = 4) from `dualmap_square` serves every test (each
filter compiles one program): as simulated (every landmark in every scan; drawn here in NumPy), and
edited so that the scans hold one landmark at steps 0-1, two at step 2 and the others first at steps
5 and 8, with an uncertain prior pose (the dual map's dead reckoning, its start and its late landmarks).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.baselines import numpy_dualmap, numpy_relmap
from jaxslam.baselines.numpy_ekf import motion_step
from jaxslam.filters import dualmap, ekf, relmap
from jaxslam.filters.base import run
from jaxslam.filters.relative_map import scan_points
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition
from jaxslam.sim import get_scenario
from jaxslam.types import Gaussian, Observations, SimData

STEPS, RUNS, L = 30, 2, 4
SCENARIO = get_scenario("dualmap_square", steps=STEPS)
PARAMS = ekf.EKFParams(jnp.asarray(SCENARIO.control_cov), jnp.asarray(SCENARIO.meas_cov))
PRIOR_COV = np.diag([1e-4, 4e-4, 1e-4])
FIRST_SEEN = {0: 0, 1: 2, 2: 5, 3: 8}
"""Landmark -> the first step whose scan holds it, in the edited data."""
MODELS = dict(motion=SCENARIO.motion, sensor=SCENARIO.sensor, num_landmarks=L, dt=SCENARIO.dt)


def _runs(filt, data, prior_cov, params=PARAMS):
    obs = Observations(jnp.asarray(data.z), jnp.asarray(data.valid), jnp.asarray(data.label, jnp.int32))
    covs = jnp.broadcast_to(jnp.asarray(prior_cov), (data.runs, 3, 3))
    return _filter_runs(filt, params, jnp.asarray(data.initial_pose), covs, jnp.asarray(data.controls), obs)


@functools.partial(jax.jit, static_argnums=0)
def _filter_runs(filt, params, poses, covs, controls, obs):
    """The filter over every run: one compiled program per filter (the noise and the prior are inputs)."""
    return jax.vmap(lambda pose, cov, controls, obs: run(filt, params, Gaussian(pose, cov), controls, obs))(poses, covs, controls, obs)


FILTERS = {
    "relmap": relmap.build(relmap.RelMapConfig(SCENARIO.motion, SCENARIO.sensor, L, SCENARIO.dt)),
    "dualmap": dualmap.build(dualmap.DualMapConfig(SCENARIO.motion, SCENARIO.sensor, L, SCENARIO.dt)),
}


def _simulated(scale=1.0):
    """RUNS runs of SCENARIO with its noise times `scale`: the controls with noise, every landmark in every
    scan, z = C(th)^T (m - p) + noise (the same draws for every scale)."""
    rng = np.random.default_rng(3)
    truth = np.broadcast_to(SCENARIO.truth_pose, (RUNS, STEPS, 3))
    controls = SCENARIO.controls + scale * rng.normal(size=(RUNS, STEPS, 2)) * [SCENARIO.sigma_v, SCENARIO.sigma_w]
    c, s = np.cos(truth[..., 2]), np.sin(truth[..., 2])
    d = SCENARIO.landmarks[None, None] - truth[:, :, None, :2]
    z = np.stack([c[..., None] * d[..., 0] + s[..., None] * d[..., 1], -s[..., None] * d[..., 0] + c[..., None] * d[..., 1]], axis=-1)
    z = z + scale * rng.normal(size=z.shape) * [SCENARIO.sigma_r, SCENARIO.sigma_b]
    label = np.broadcast_to(np.arange(L, dtype=np.int32), (RUNS, STEPS, L))
    poses = np.broadcast_to(SCENARIO.initial_pose, (RUNS, 3))
    return SimData(controls, z, np.ones((RUNS, STEPS, L), bool), label, poses, truth, np.broadcast_to(SCENARIO.landmarks, (RUNS, L, 2)), SCENARIO.dt)


@pytest.fixture(scope="module")
def simulated():
    return _simulated()


@pytest.fixture(scope="module")
def edited(simulated):
    """Landmark l first in the scan of step FIRST_SEEN[l], and in every scan after it."""
    steps = np.arange(STEPS)[:, None]
    first = np.array([FIRST_SEEN[int(l)] for l in range(L)])
    valid = simulated.valid & (steps >= first[np.clip(simulated.label, 0, L - 1)])
    return simulated._replace(valid=valid, label=np.where(valid, simulated.label, -1))


@pytest.fixture(scope="module")
def outputs(simulated, edited):
    """(final state, outputs) of both filters on both data sets: {(filter, data): ...}."""
    cases = {("relmap", "simulated"): (simulated, SCENARIO.initial_cov), ("relmap", "edited"): (edited, PRIOR_COV)}
    cases |= {("dualmap", d): v for (_, d), v in cases.items()}
    return {(name, d): _runs(FILTERS[name], data, cov) for (name, d), (data, cov) in cases.items()}


def _reference(module, data, r):
    return getattr(module, "relmap_slam" if module is numpy_relmap else "dualmap_slam")(
        data.controls[r], data.z[r], data.valid[r], data.label[r], data.initial_pose[r], PRIOR_COV, SCENARIO.control_cov, SCENARIO.meas_cov, **MODELS
    )


@pytest.mark.parametrize("name, module", [("relmap", numpy_relmap), ("dualmap", numpy_dualmap)])
def test_equals_the_numpy_reference(edited, outputs, name, module):
    """Poses and covariances at every step, the final state (the relative map's layout permuted), to 1e-10."""
    final, out = outputs[(name, "edited")]
    for r in range(RUNS):
        ref = _reference(module, edited, r)
        np.testing.assert_allclose(out.core.pose_mean[r], ref.pose_mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(out.core.pose_cov[r], ref.pose_cov, rtol=0, atol=1e-10 * np.abs(ref.pose_cov).max())
        order = np.r_[0, 1, np.arange(3, 3 + 2 * L), 2] if name == "relmap" else np.arange(4 * L)  # o_p, landmarks, o_th
        np.testing.assert_allclose(final.mean[r], ref.mean[order], rtol=0, atol=1e-10)
        np.testing.assert_allclose(final.cov[r], ref.cov[np.ix_(order, order)], rtol=0, atol=1e-10 * np.abs(ref.cov).max())
        np.testing.assert_array_equal(final.active[r], ref.active)


def test_the_dual_map_starts_with_two_landmarks_and_dead_reckons_before(edited, outputs):
    """Until the scan of step 2 (two landmarks) the pose is dead-reckoned and nothing is updated; then
    every landmark seen is mapped, and the absolute copy of one that joins later sits where the fitted
    pose puts its scan point."""
    final, out = outputs[("dualmap", "edited")]
    x, p = np.array(edited.initial_pose[0]), PRIOR_COV.copy()
    for t in range(2):
        x, f, g = motion_step(SCENARIO.motion, x, edited.controls[0, t], SCENARIO.dt)
        p = f @ p @ f.T + g @ SCENARIO.control_cov @ g.T
        np.testing.assert_allclose(out.core.pose_mean[0, t], x, atol=1e-12)
        np.testing.assert_allclose(out.core.pose_cov[0, t], p, atol=1e-15)
    np.testing.assert_array_equal(out.innovation.nis_dof[0, :3], 0)
    np.testing.assert_array_equal(out.innovation.nis_dof[0, 2:], [2 * sum(max(2, FIRST_SEEN[l]) < t for l in range(L)) for t in range(2, STEPS)])
    assert np.asarray(final.active).all() and np.asarray(final.anchored).all()


def test_the_relative_map_is_the_dual_maps_relative_copy(outputs):
    """The world frame the relative-map EKF carries changes nothing of its map: the same means and
    covariances as the dual map's relative copy (Eqs. 1-10 in both) when every scan holds every landmark."""
    (rel_final, rel), (dual_final, dual) = outputs[("relmap", "simulated")], outputs[("dualmap", "simulated")]
    np.testing.assert_allclose(rel_final.mean[:, 2 : 2 + 2 * L], dual_final.mean[:, : 2 * L], rtol=0, atol=1e-12)
    cov = np.asarray(dual_final.cov[:, : 2 * L, : 2 * L])
    np.testing.assert_allclose(rel_final.cov[:, 2 : 2 + 2 * L, 2 : 2 + 2 * L], cov, rtol=0, atol=1e-12 * np.abs(cov).max())
    np.testing.assert_allclose(rel.innovation.nis, dual.innovation.nis, rtol=1e-10)


def _differences(scale):
    """(landmark, pose) covariance differences of the dual map and EKF-SLAM, as fractions of the largest
    entry: the final landmark covariances (the dual map's absolute copy) and the pose covariance at every step."""
    data, params = _simulated(scale), PARAMS._replace(control_cov=PARAMS.control_cov * scale**2, meas_cov=PARAMS.meas_cov * scale**2)
    dual_final, dual = _runs(FILTERS["dualmap"], data, SCENARIO.initial_cov, params)
    std_final, std = _runs(ekf.build(ekf.EKFConfig(SCENARIO.motion, SCENARIO.sensor, L, SCENARIO.dt, landmark_outputs=False)), data, SCENARIO.initial_cov, params)
    lm, lm_ekf = np.asarray(dual_final.cov[:, 2 * L :, 2 * L :]), np.asarray(std_final.cov[:, 3:, 3:])
    pose, pose_ekf = np.asarray(dual.core.pose_cov), np.asarray(std.core.pose_cov)
    means = np.abs(np.asarray(dual_final.mean[:, 2 * L :]) - np.asarray(std_final.mean[:, 3:])).max()
    return np.abs(lm - lm_ekf).max() / np.abs(lm_ekf).max(), np.max(np.abs(pose - pose_ekf).max(axis=(-1, -2)) / np.abs(pose_ekf).max(axis=(-1, -2))), means


def test_agrees_with_ekf_slam_on_the_fig1_setup():
    """Fig. 1: with relative-position observations, EKF-SLAM and the dual map agree up to linearisation
    over these 3 s: the final landmark covariances (the dual map's absolute copy) to 0.2 % of the largest
    entry, the pose covariance at every step (Eq. 32 for the dual map) to 2 % of its largest entry, the
    means to 0.1 mm (against a landmark std of about 28 mm); measured: 0.09 %, 1.3 % (at the first
    steps) and 0.02 mm, and with one tenth of every noise std 0.010 % and 0.14 %. Both linearise at
    estimates (EKF-SLAM its observations at the estimated pose; the dual map G at the estimated relative
    points and its fit at the updated map, while the odometry noise entered at the predicted one), so
    the differences are of first order in the estimation errors: with every noise std ten times smaller
    they are ten times smaller (below a fifth here)."""
    landmarks, pose, means = _differences(1.0)
    assert landmarks < 2e-3 and pose < 2e-2 and means < 1e-4
    small = _differences(0.1)
    assert small[0] < 0.2 * landmarks and small[1] < 0.2 * pose


def test_jit_equals_eager(edited, outputs):
    """The second run of the edited data filtered by the dual map without jit or vmap (`run` as a plain
    call: its scan compiles the step alone) equals the jitted, vmapped run's."""
    name = "dualmap"
    final, out = outputs[(name, "edited")]
    obs = Observations(jnp.asarray(edited.z[1]), jnp.asarray(edited.valid[1]), jnp.asarray(edited.label[1], jnp.int32))
    plain_final, plain = run(FILTERS[name], PARAMS, Gaussian(jnp.asarray(edited.initial_pose[1]), jnp.asarray(PRIOR_COV)), jnp.asarray(edited.controls[1]), obs)
    np.testing.assert_allclose(plain.core.pose_mean, out.core.pose_mean[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(plain.core.pose_cov, out.core.pose_cov[1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(plain_final.cov, final.cov[1], rtol=0, atol=1e-15)


def test_refuses_models_without_a_robot_frame():
    for config in (relmap.RelMapConfig, dualmap.DualMapConfig):
        with pytest.raises(ValueError, match="robot-frame RelativePosition or a RangeBearing sensor"):
            config(SCENARIO.motion, RelativePosition(frame="world"), L, SCENARIO.dt)
        with pytest.raises(ValueError, match="pose-only vehicle whose motion turns with its heading"):
            config(RandomWalk(), SCENARIO.sensor, L, SCENARIO.dt)
        with pytest.raises(ValueError, match="num_landmarks must be a positive int"):
            dataclasses.replace(config(SCENARIO.motion, SCENARIO.sensor, L, SCENARIO.dt), num_landmarks=0)


def test_a_range_bearing_scan_becomes_robot_frame_points():
    """Range and bearing from an offset sensor turn into robot-frame points with covariance Gz R Gz^T,
    as the NumPy reference computes them (a robot-frame relative position passes through)."""
    sensor, meas_cov = RangeBearing(offset=(0.3, -0.1)), np.diag([0.01, 0.0004])
    z = np.array([[2.0, 0.3], [4.5, -2.0], [1.0, 3.1]])
    points, covs = jax.jit(scan_points, static_argnums=0)(sensor, jnp.asarray(z), jnp.asarray(meas_cov))
    for k in range(len(z)):
        point, cov = numpy_relmap.scan_points(sensor, z[k], meas_cov)
        np.testing.assert_allclose(points[k], point, rtol=1e-12)
        np.testing.assert_allclose(covs[k], cov, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(points[0], [0.3 + 2.0 * np.cos(0.3), -0.1 + 2.0 * np.sin(0.3)], rtol=1e-12)
    point, cov = numpy_relmap.scan_points(SCENARIO.sensor, z[0], meas_cov)
    np.testing.assert_array_equal(point, z[0])
    np.testing.assert_array_equal(cov, meas_cov)
