"""The NumPy MH-FastSLAM reference against MH-FastSLAM run by `jaxslam.filters.base.run`, and `jaxslam bench mhfastslam` with it."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from particle_draws import run_draws

from jaxslam.baselines import numpy_mhfastslam
from jaxslam.bench import BENCH_KEYS, bench, format_table
from jaxslam.filters import mh_fastslam as mh
from jaxslam.models.sensors import clutter_intensity
from jaxslam.sim import cluttered_bench
from jaxslam.types import Gaussian, Observations
from compiled import run_jit

STEPS, PARTICLES, HYPOTHESES, CAPACITY = 14, 4, 16, 8
EMPTY_SCAN = 5  # a scan with every detection missed
PRIOR_COV = np.diag([0.05, 0.05, 0.005])

SCENARIO = cluttered_bench(STEPS)
# new-landmark factor = clutter intensity: hypotheses that differ only in which observations are new and which clutter
# weigh the same bit for bit in both filters (see the reference's docstring), so the two agree over the whole run
CONFIG = mh.MHFastSLAMConfig(
    SCENARIO.motion, SCENARIO.sensor, CAPACITY, SCENARIO.dt, num_particles=PARTICLES, max_hypotheses=HYPOTHESES,
    detection_prob=SCENARIO.detection_prob, clutter_rate=SCENARIO.clutter_rate, new_landmark_weight=clutter_intensity(SCENARIO.sensor, SCENARIO.clutter_rate),
)  # fmt: skip
CONTROL_COV = 4.0 * SCENARIO.control_cov
OPTIONS = dict(
    motion=SCENARIO.motion, sensor=SCENARIO.sensor, num_landmarks=CAPACITY, dt=SCENARIO.dt, max_hypotheses=HYPOTHESES,
    detection_prob=SCENARIO.detection_prob, clutter_rate=SCENARIO.clutter_rate, new_landmark_weight=CONFIG.new_landmark_weight,
)  # fmt: skip


@functools.lru_cache(maxsize=None)
def scene():
    """(controls (T, 2), Observations) along the bench's true path, drawn with NumPy.

    Range-bearing detections of the landmarks within range with probability
    P_D and measurement noise, the K = 8 nearest kept, then Poisson clutter
    uniform over the field of view in the free slots (label -1); scan
    EMPTY_SCAN has every detection missed and no clutter.
    """
    rng = np.random.default_rng(4)
    slots, max_range = SCENARIO.max_obs, SCENARIO.sensor.max_range
    z, valid, label = np.zeros((STEPS, slots, 2)), np.zeros((STEPS, slots), bool), np.full((STEPS, slots), -1)
    for t, pose in enumerate(SCENARIO.truth_pose):
        if t == EMPTY_SCAN:
            continue
        d = SCENARIO.landmarks - pose[:2]
        ranges = np.hypot(d[:, 0], d[:, 1])
        detected = np.flatnonzero((ranges <= max_range) & (rng.random(len(ranges)) < SCENARIO.detection_prob))
        detected = detected[np.argsort(ranges[detected])][:slots]
        bearings = np.arctan2(d[detected, 1], d[detected, 0]) - pose[2]
        noisy = np.stack([ranges[detected], bearings], 1) + rng.standard_normal((len(detected), 2)) * [SCENARIO.sigma_r, SCENARIO.sigma_b]
        clutter = min(rng.poisson(SCENARIO.clutter_rate), slots - len(detected))
        points = np.concatenate([noisy, np.stack([rng.uniform(0.0, max_range, clutter), rng.uniform(-np.pi, np.pi, clutter)], 1)])
        points[:, 1] = np.angle(np.exp(1j * points[:, 1]))  # bearings in (-pi, pi]
        z[t, : len(points)], valid[t, : len(points)], label[t, : len(detected)] = points, True, detected
    return SCENARIO.controls, Observations(z, valid, label.astype(np.int32))


@functools.lru_cache(maxsize=None)
def both_filters():
    """(final state, outputs) of MH-FastSLAM (the generic `run`) and the `MHFastSLAMResult` of the reference on the scene, same draws."""
    controls, obs = scene()
    key = jax.random.key(11)
    params = mh.make_params(CONTROL_COV, SCENARIO.meas_cov, CONFIG)
    final, out = run_jit(mh.build(CONFIG), params, Gaussian(np.zeros(3), PRIOR_COV), controls, obs, key)
    ref = numpy_mhfastslam.mh_fastslam(controls, obs.z, obs.valid, np.zeros(3), PRIOR_COV, CONTROL_COV, SCENARIO.meas_cov, *run_draws(key, STEPS, PARTICLES), **OPTIONS)
    return final, out, ref


def test_the_scene_has_clutter_missed_detections_and_an_empty_scan():
    _, obs = scene()
    assert (obs.valid & (obs.label < 0)).sum() >= 10  # clutter
    assert not obs.valid[EMPTY_SCAN].any() and obs.valid.sum(1).min() == 0 and obs.valid.sum(1).max() >= 5


def test_reference_matches_the_jax_filter_given_the_same_draws():
    final, out, ref = both_filters()
    np.testing.assert_allclose(ref.pose_mean, out.core.pose_mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.pose_cov, out.core.pose_cov, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.log_likelihood, out.core.log_likelihood, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.ess, out.particles.ess, rtol=1e-9)
    np.testing.assert_allclose(ref.nis, out.innovation.nis, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ref.nis_dof, out.innovation.nis_dof)
    p = final.particles
    np.testing.assert_allclose(ref.poses, p.pose, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ref.active, p.active)
    np.testing.assert_allclose(ref.means, p.means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.covs, p.covs, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ref.seen, p.seen)
    np.testing.assert_array_equal(ref.missed, p.missed)
    assert (ref.map_index, ref.overflow) == (int(final.map_index), int(final.overflow))


def test_the_compared_run_exercises_every_branch():
    _, _, ref = both_filters()
    assert np.all(ref.nis_dof[EMPTY_SCAN + 1 :] > 0)  # the heaviest hypothesis pairs observations with landmarks
    assert ref.active.sum(1).min() >= 3 and (ref.missed > 0).any()  # landmarks mapped, misses counted
    assert ref.overflow > 0  # new landmarks dropped for lack of a free slot
    assert np.all((ref.ess >= 1.0) & (ref.ess <= HYPOTHESES + 1e-9)) and np.ptp(ref.ess) > 1.0
    assert np.max(np.trace(ref.pose_cov, axis1=1, axis2=2)) > 1e-4  # the hypotheses' poses really spread


def test_heaviest_is_the_order_of_top_k():
    rng = np.random.default_rng(0)
    values = rng.integers(0, 6, 300).astype(float)  # many ties
    values[rng.random(300) < 0.2] = -3.5
    for m in (1, 17, 150, 300, 400):
        _, expected = jax.lax.top_k(jnp.asarray(values), min(m, len(values)))
        np.testing.assert_array_equal(numpy_mhfastslam.heaviest(values, m), np.asarray(expected))


def test_reference_rejects_bad_options():
    controls, obs = scene()
    args = (controls, obs.z, obs.valid, np.zeros(3), PRIOR_COV, CONTROL_COV, SCENARIO.meas_cov, *numpy_mhfastslam.draw_noise(np.random.default_rng(0), STEPS, PARTICLES))
    with pytest.raises(ValueError, match="sensor"):
        numpy_mhfastslam.mh_fastslam(*args, **(OPTIONS | dict(sensor=object())))
    with pytest.raises(ValueError, match="max_hypotheses"):
        numpy_mhfastslam.mh_fastslam(*args, **(OPTIONS | dict(max_hypotheses=PARTICLES - 1)))
    with pytest.raises(ValueError, match="detection_prob"):
        numpy_mhfastslam.mh_fastslam(*args, **(OPTIONS | dict(detection_prob=0.0)))


def test_bench_mhfastslam_rejects_more_numpy_runs_than_runs():
    with pytest.raises(ValueError, match="numpy_runs"):
        bench("mhfastslam", runs=2, steps=5, particles=3, numpy_runs=3)


@pytest.mark.slow  # compiles MH-FastSLAM under vmap (about 15 s)
def test_bench_mhfastslam_times_the_reference():
    result = bench("mhfastslam", runs=2, steps=6, landmarks=4, particles=2, numpy_runs=1)
    assert tuple(result) == BENCH_KEYS + ("particles",)
    assert (result["filter"], result["particles"], result["runs"], result["steps"], result["landmarks"]) == ("mhfastslam", 2, 2, 6, 4)
    assert result["us_per_step_run"] > 0 and result["numpy_us_per_step_run"] > 0 and result["speedup_vs_numpy"] > 0
    np.testing.assert_allclose(result["speedup_vs_numpy"], result["numpy_us_per_step_run"] / result["us_per_step_run"])
    assert "none" not in format_table(result)
