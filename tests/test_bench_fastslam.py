import argparse
import json

import jax
import numpy as np
import pytest
from particle_draws import run_draws

from jaxslam.baselines import numpy_fastslam
from jaxslam.bench import BENCH_KEYS, add_bench_arguments, bench, format_table, run_bench_command
from jaxslam.filters import fastslam
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations
from compiled import run_jit

STEPS, PARTICLES, LANDMARKS = 40, 12, 8
PRIOR_COV = np.diag([0.02, 0.02, 0.002])


@pytest.mark.parametrize("version", [1, 2])
def test_reference_matches_the_jax_filter_given_the_same_draws(version):
    # same pre-drawn noise and resampling uniforms: poses, weights, landmark EKFs and resampling coincide
    scenario = get_scenario("bench", steps=STEPS, num_landmarks=LANDMARKS)
    data = simulate(scenario, 1, jax.random.key(3))
    config = fastslam.FastSLAMConfig(scenario.motion, scenario.sensor, LANDMARKS, scenario.dt, num_particles=PARTICLES, version=version)
    params = fastslam.make_params(scenario.control_cov, scenario.meas_cov, config)
    key = jax.random.key(7)
    obs = Observations(data.z[0], data.valid[0], data.label[0])
    _, out = run_jit(fastslam.build(config), params, Gaussian(data.initial_pose[0], PRIOR_COV), data.controls[0], obs, key)
    assert 0 < int(np.sum(out.particles.resampled)) < STEPS  # both branches of adaptive resampling are exercised
    mean, cov = numpy_fastslam.fastslam(
        data.controls[0], data.z[0], data.valid[0], data.label[0], data.initial_pose[0], PRIOR_COV, scenario.control_cov, scenario.meas_cov,
        *run_draws(key, STEPS, PARTICLES, 2 if version == 1 else 3), version=version, motion=scenario.motion, sensor=scenario.sensor, num_landmarks=LANDMARKS, dt=scenario.dt,
    )  # fmt: skip
    np.testing.assert_allclose(mean, out.core.pose_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cov, out.core.pose_cov, rtol=0, atol=1e-8)
    assert np.max(np.trace(cov[-10:], axis1=1, axis2=2)) > 1e-6  # the particles have really spread


def test_reference_version1_with_one_particle_and_no_noise_is_dead_reckoning_with_landmark_ekfs():
    # zero control noise and a known start: the pose is the noise-free integration of the controls
    scenario = get_scenario("bench", steps=20, num_landmarks=6)
    data = simulate(scenario, 1, jax.random.key(1))
    noise = (np.zeros((1, 3)), np.zeros((20, 1, 2)), np.zeros(20))
    mean, cov = numpy_fastslam.fastslam(
        data.controls[0], data.z[0], data.valid[0], data.label[0], np.zeros(3), np.zeros((3, 3)), np.zeros((2, 2)), scenario.meas_cov, *noise,
        version=1, motion=scenario.motion, sensor=scenario.sensor, num_landmarks=6, dt=scenario.dt,
    )  # fmt: skip
    pose = np.zeros(3)
    for t in range(20):
        pose, _, _ = numpy_fastslam.motion_step(scenario.motion, pose, data.controls[0, t], scenario.dt)
        np.testing.assert_allclose(mean[t], pose, atol=1e-6)
    np.testing.assert_allclose(cov, 0.0, atol=1e-12)


def test_reference_rejects_an_unsupported_sensor_and_version():
    scenario = get_scenario("bench", steps=3, num_landmarks=4)
    data = simulate(scenario, 1, jax.random.key(0))
    args = (data.controls[0], data.z[0], data.valid[0], data.label[0], np.zeros(3), np.zeros((3, 3)), scenario.control_cov, scenario.meas_cov)
    noise = numpy_fastslam.draw_noise(np.random.default_rng(0), 3, 2, 1)
    common = dict(motion=scenario.motion, num_landmarks=4, dt=scenario.dt)
    with pytest.raises(ValueError, match="version"):
        numpy_fastslam.fastslam(*args, *noise, version=3, sensor=scenario.sensor, **common)
    with pytest.raises(ValueError, match="sensor"):
        numpy_fastslam.fastslam(*args, *noise, version=1, sensor=object(), **common)


def test_bench_fastslam_returns_the_promised_keys_with_sane_values():
    result = bench("fastslam2", runs=3, steps=10, landmarks=6, particles=4, numpy_runs=1, chunk=2)
    assert tuple(result) == BENCH_KEYS + ("particles",)
    assert (result["filter"], result["particles"], result["runs"], result["steps"], result["landmarks"], result["dtype"]) == ("fastslam2", 4, 3, 10, 6, "f64")
    assert result["compile_s"] > result["wall_s"] > 0
    np.testing.assert_allclose(result["us_per_step_run"], result["wall_s"] / 30 * 1e6)
    np.testing.assert_allclose(result["speedup_vs_numpy"], result["numpy_us_per_step_run"] / result["us_per_step_run"])
    assert "fastslam2, 4 particles" in format_table(result)
    json.dumps(result)


@pytest.mark.parametrize("bad", [dict(name="fastslam3"), dict(particles=0), dict(runs=0), dict(steps=-1), dict(dtype="f16"), dict(numpy_runs=5), dict(landmarks=1), dict(chunk=0)])
def test_bench_fastslam_rejects_bad_arguments(bad):
    args = dict(name="fastslam1", particles=3, runs=2, steps=5) | bad
    with pytest.raises(ValueError):
        bench(**args)


def test_bench_command_dispatches_on_the_filter_name(capsys):
    parser = argparse.ArgumentParser()
    add_bench_arguments(parser)
    args = parser.parse_args(["fastslam1", "--particles", "3", "--runs", "2", "--steps", "4", "--landmarks", "4", "--numpy-runs", "1", "--json"])
    result = run_bench_command(args)
    printed = json.loads(capsys.readouterr().out)
    assert printed["filter"] == result["filter"] == "fastslam1"
    assert printed["particles"] == 3 and printed["runs"] == 2
