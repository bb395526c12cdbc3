"""`jaxslam bench rbphd|mhfastslam` and the NumPy RB-PHD-SLAM reference against RB-PHD-SLAM run by `jaxslam.filters.base.run`."""

import argparse
import dataclasses
import functools
import itertools
import json

import jax
import numpy as np
import pytest
from particle_draws import proposal_draws, run_draws

from jaxslam.baselines import numpy_rbphd, numpy_rbphd_proposal
from jaxslam.bench import BENCH_KEYS, add_bench_arguments, bench, format_table, run_bench_command
from jaxslam.cli import main
from jaxslam.filters import rbphd
from jaxslam.filters.registry import make_filter
from jaxslam.sim import cluttered_bench, simulate
from jaxslam.types import Gaussian, Observations
from compiled import run_jit

STEPS, PARTICLES, CAPACITY = 15, 4, 40
PD, RATE, BIRTH = 0.95, 2.0, 0.1


SCENARIO = cluttered_bench(STEPS)
CONFIG = rbphd.RBPHDConfig(SCENARIO.motion, SCENARIO.sensor, SCENARIO.dt, num_particles=PARTICLES, capacity=CAPACITY, slots=SCENARIO.max_obs)


@functools.lru_cache(maxsize=None)
def scene():
    """(scenario, SimData) of one run of the cluttered bench, STEPS steps."""
    return SCENARIO, simulate(SCENARIO, 1, jax.random.key(2))


def both_filters(control_cov, prior_cov, key, draws, meas_scale=1.0, **options):
    """(final state, outputs) of RB-PHD-SLAM (the generic `run`) and the `RBPHDResult` of the reference on the scene;
    options: `RBPHDConfig` fields the reference has (weighting, births, gate, merge_threshold, merge_metric, initial_scan,
    proposal, hypotheses, proposal_components, linearisation_passes, pose_noise); meas_scale: the filters' R over the simulation's."""
    scenario, data = scene()
    config = dataclasses.replace(CONFIG, **options)
    meas_cov = meas_scale * scenario.meas_cov
    params = rbphd.make_params(control_cov, meas_cov, PD, RATE, BIRTH, config)
    obs = Observations(*(a[0] for a in data.observations))
    final, out = run_jit(rbphd.build(config), params, Gaussian(data.initial_pose[0], prior_cov), data.controls[0], obs, key)
    ref = numpy_rbphd.rbphd(
        data.controls[0], data.z[0], data.valid[0], data.initial_pose[0], prior_cov, control_cov, meas_cov, PD, RATE, BIRTH, *draws,
        motion=scenario.motion, sensor=scenario.sensor, dt=scenario.dt, capacity=CAPACITY, weighting=config.weighting, births=config.births,
        gate=config.gate, merge_threshold=config.merge_threshold, merge_metric=config.merge_metric, initial_scan=config.initial_scan,
        proposal=config.proposal, hypotheses=config.hypotheses, proposal_components=config.proposal_components,
        linearisation_passes=config.linearisation_passes, pose_noise=config.pose_noise,
    )  # fmt: skip
    return final, out, ref


def assert_same_maps_and_weights(final, out, ref, pose_cov_atol=1e-12, rtol=0.0):
    """Maps to 1e-9 (covariances 1e-12); per-step likelihoods, weights and pose moments to 1e-9 (covariance
    `pose_cov_atol`) plus `rtol` of their values."""
    phd = final.particles.phd
    np.testing.assert_allclose(ref.weights.sum(1), np.sum(phd.weights, 1), rtol=0, atol=1e-9)  # PHD masses
    np.testing.assert_allclose(ref.weights, phd.weights, rtol=0, atol=1e-9)  # component weights, heaviest first
    np.testing.assert_allclose(ref.means, phd.means, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ref.covs, phd.covs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.log_likelihood, out.core.log_likelihood, rtol=rtol, atol=1e-9)  # the particle weights of every step
    np.testing.assert_allclose(ref.log_weights, final.log_weights, rtol=rtol, atol=1e-9)
    np.testing.assert_allclose(ref.pose_mean, out.core.pose_mean, rtol=rtol, atol=1e-9)
    np.testing.assert_allclose(ref.pose_cov, out.core.pose_cov, rtol=rtol, atol=pose_cov_atol)
    np.testing.assert_array_equal(ref.resampled, out.particles.resampled)


def test_reference_matches_the_jax_filter_without_control_noise():
    # no control noise and a known start: every particle follows the controls, so the draws do not matter
    _, data = scene()
    clutter = data.valid[0] & (data.label[0] < 0)
    assert clutter.sum() > 5 and np.all(data.valid[0].sum(1) > 0)  # a cluttered scan at every step
    zero = np.zeros((3, 3))
    final, out, ref = both_filters(np.zeros((2, 2)), zero, jax.random.key(0), (np.zeros((PARTICLES, 3)), np.zeros((STEPS, PARTICLES, 2)), np.zeros(STEPS)))
    assert_same_maps_and_weights(final, out, ref)
    masses = ref.weights.sum(1)
    assert np.all(masses > 1.5) and np.all((ref.weights > 0).sum(1) > masses)  # landmarks mapped, light components kept
    assert not ref.resampled.any()


@pytest.mark.parametrize(
    "options",
    [
        {"weighting": "cluster"},
        {"weighting": "empty_map"},
        {"births": "all", "gate": 9.0, "merge_threshold": 50.0, "merge_metric": "head", "initial_scan": True},
    ],
)
def test_reference_matches_the_jax_filter_given_the_same_draws(options):
    # large control noise: the particles' maps and weights differ, and adaptive resampling takes both branches
    scenario, _ = scene()
    key = jax.random.key(5)
    final, out, ref = both_filters(400.0 * scenario.control_cov, np.diag([0.1, 0.1, 0.01]), key, run_draws(key, STEPS, PARTICLES), **options)
    assert 0 < int(ref.resampled.sum()) < STEPS
    masses = ref.weights.sum(1)
    assert np.ptp(masses) > 0.05  # the particles hold different maps
    assert_same_maps_and_weights(final, out, ref)
    np.testing.assert_allclose(ref.poses, final.particles.pose, rtol=0, atol=1e-9)


def test_reference_matches_the_jax_filter_with_the_measurement_proposal():
    # each particle's pose from the mixture of its scan's ranked hypotheses: the same Murty ranking, linearisations,
    # component choices (the Gumbel draws of jax.random.categorical) and Gaussian draws give the same run;
    # the filters' R 30 times the simulation's: most scans have 2 to 4 hypotheses within 1e3 of the best
    scenario, _ = scene()
    key = jax.random.key(5)
    options = {"proposal": "measurement", "hypotheses": 4, "proposal_components": 4, "linearisation_passes": 2}
    draws = proposal_draws(key, STEPS, PARTICLES, options["hypotheses"])
    final, out, ref = both_filters(400.0 * scenario.control_cov, np.diag([0.1, 0.1, 0.01]), key, draws, meas_scale=30.0, **options)
    assert 0 < int(ref.resampled.sum()) < STEPS
    # the poses equal to 1e-12; the log densities of narrow hypotheses carry their rounding into the weights at 1e-10 relative
    assert_same_maps_and_weights(final, out, ref, pose_cov_atol=1e-9, rtol=1e-9)
    np.testing.assert_allclose(ref.poses, final.particles.pose, rtol=0, atol=1e-9)


def test_reference_murty_ranks_like_brute_force_enumeration():
    rng = np.random.default_rng(0)
    for _ in range(5):
        costs = np.where(rng.random((3, 6)) < 0.3, np.inf, rng.normal(size=(3, 6)))
        totals = sorted(t for cols in itertools.permutations(range(6), 3) if np.isfinite(t := costs[range(3), cols].sum()))
        ranked = numpy_rbphd_proposal.murty(costs, 12, 2.5)
        expected = [t for t in totals[:12] if t <= totals[0] + 2.5]
        np.testing.assert_allclose([cost for cost, _ in ranked], expected, rtol=0, atol=1e-12)
        for cost, cols in ranked:
            assert len(set(cols)) == 3 and costs[range(3), cols].sum() == cost
    assert numpy_rbphd_proposal.murty(np.full((2, 3), np.inf), 4, 1.0) == []


def test_reference_rejects_an_unsupported_sensor_no_clutter_and_a_bad_proposal():
    scenario, data = scene()
    args = (data.controls[0], data.z[0], data.valid[0], np.zeros(3), np.zeros((3, 3)), scenario.control_cov, scenario.meas_cov, PD)
    noise = numpy_rbphd.draw_noise(np.random.default_rng(0), STEPS, 2)
    common = dict(motion=scenario.motion, dt=scenario.dt, capacity=8)
    with pytest.raises(ValueError, match="sensor"):
        numpy_rbphd.rbphd(*args, RATE, BIRTH, *noise, sensor=object(), **common)
    with pytest.raises(ValueError, match="clutter_rate"):
        numpy_rbphd.rbphd(*args, 0.0, BIRTH, *noise, sensor=scenario.sensor, **common)
    with pytest.raises(ValueError, match="proposals"):
        numpy_rbphd.rbphd(*args, RATE, BIRTH, *noise, sensor=scenario.sensor, proposal="gibbs", **common)
    with pytest.raises(ValueError, match="ProposalNoise"):
        numpy_rbphd.rbphd(*args, RATE, BIRTH, *noise, sensor=scenario.sensor, proposal="measurement", **common)


def test_bench_rbphd_has_the_keys_of_the_fastslam_bench():
    result = bench("rbphd", runs=2, steps=20, particles=4, numpy_runs=1)
    assert tuple(result) == BENCH_KEYS + ("particles",)
    assert (result["filter"], result["particles"], result["runs"], result["steps"], result["landmarks"], result["dtype"]) == ("rbphd", 4, 2, 20, 20, "f64")
    assert result["compile_s"] > 0 and result["wall_s"] > 0 and result["numpy_us_per_step_run"] > 0
    np.testing.assert_allclose(result["us_per_step_run"], result["wall_s"] / 40 * 1e6)
    np.testing.assert_allclose(result["speedup_vs_numpy"], result["numpy_us_per_step_run"] / result["us_per_step_run"])
    assert "rbphd, 4 particles" in format_table(result)


def test_cli_bench_rbphd_prints_json(capsys):
    assert main(["bench", "rbphd", "--particles", "4", "--runs", "2", "--steps", "20", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert tuple(printed) == BENCH_KEYS + ("particles",)
    assert (printed["filter"], printed["particles"], printed["runs"], printed["steps"]) == ("rbphd", 4, 2, 20)
    assert printed["us_per_step_run"] > 0 and printed["speedup_vs_numpy"] > 0


@pytest.mark.slow  # compiles RB-PHD-SLAM with the measurement proposal for the batched runner (about 30 s)
def test_bench_rbphd_times_the_measurement_proposal_against_its_reference(capsys):
    result = run_bench_command(bench_parser().parse_args(["rbphd", "--proposal", "measurement", "--particles", "2", "--runs", "2", "--steps", "6", "--numpy-runs", "1", "--json"]))
    printed = json.loads(capsys.readouterr().out)
    assert tuple(result) == tuple(printed) == BENCH_KEYS + ("particles",)
    assert (printed["filter"], printed["particles"], printed["runs"], printed["steps"]) == ("rbphd", 2, 2, 6)
    assert printed["numpy_us_per_step_run"] > 0 and printed["speedup_vs_numpy"] > 0 and printed["us_per_step_run"] > 0


def test_cli_bench_refuses_a_proposal_for_a_filter_without_one(capsys):
    assert main(["bench", "ekf", "--proposal", "measurement", "--runs", "1", "--steps", "2"]) == 2
    assert "option 'proposal' does not apply to ekf" in capsys.readouterr().err


def bench_parser():
    parser = argparse.ArgumentParser()
    add_bench_arguments(parser)
    return parser


@pytest.mark.slow  # compiles MH-FastSLAM (about 15 s)
def test_bench_mhfastslam_times_its_numpy_reference(capsys):
    result = run_bench_command(bench_parser().parse_args(["mhfastslam", "--particles", "2", "--runs", "2", "--steps", "6", "--landmarks", "4", "--numpy-runs", "1", "--json"]))
    printed = json.loads(capsys.readouterr().out)
    assert tuple(result) == tuple(printed) == BENCH_KEYS + ("particles",)
    assert (printed["filter"], printed["particles"], printed["runs"], printed["steps"], printed["landmarks"]) == ("mhfastslam", 2, 2, 6, 4)
    assert printed["numpy_us_per_step_run"] > 0 and printed["speedup_vs_numpy"] > 0 and printed["us_per_step_run"] > 0


@pytest.mark.parametrize("bad", [dict(particles=0), dict(runs=0), dict(steps=-1), dict(dtype="f16"), dict(numpy_runs=5), dict(landmarks=1), dict(chunk=0)])
def test_bench_rbphd_rejects_bad_arguments(bad):
    with pytest.raises(ValueError):
        bench("rbphd", **(dict(particles=3, runs=2, steps=5) | bad))


@pytest.mark.parametrize("bad", [dict(particles=0), dict(runs=0), dict(dtype="f16")])
def test_bench_mhfastslam_rejects_bad_arguments(bad):
    with pytest.raises(ValueError):
        bench("mhfastslam", **(dict(particles=3, runs=2, steps=5) | bad))


@pytest.mark.parametrize("bad", [dict(max_hypotheses=0), dict(particles=4, max_hypotheses=3)])
def test_mhfastslam_rejects_bad_hypothesis_counts(bad):
    # bench keeps M = HYPOTHESES_PER_PARTICLE N; a hypothesis count given to the filter is checked where it is given
    sc = cluttered_bench(5)
    with pytest.raises(ValueError, match="max_hypotheses"):
        make_filter("mhfastslam", sc.motion, sc.sensor, 40, sc.dt, sc.control_cov, sc.meas_cov, **(dict(particles=3) | bad))
