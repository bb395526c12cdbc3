"""The long-run stability study's core: segmented filtering, NaN/Inf flags and the eigenvalue statistics."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian
from compiled import run_jit

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[2] / "experiments"


@pytest.fixture(scope="module")
def study():
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(EXPERIMENTS))
        spec = importlib.util.spec_from_file_location("long_run_stability", EXPERIMENTS / "long_run_stability.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


def test_eigenvalue_statistics_see_negative_and_asymmetric_matrices(study):
    covs = jnp.array([[[2.0, 0.0], [0.0, 1.0]], [[1.0, 2.0], [2.0, 1.0]], [[1.0, 0.5], [0.0, 1.0]], [[-9.0, 0.0], [0.0, 1.0]]])
    low, ratio, asym = study.two_by_two_stats(covs, jnp.array([True, True, True, False]))
    assert float(low) == pytest.approx(-1.0) and float(ratio) == pytest.approx(-1.0 / 3.0) and float(asym) == pytest.approx(0.5)
    mats = np.zeros((2, 3, 3))
    mats[0, :2, :2] = [[1.0, 2.0], [2.0, 1.0]]
    mats[1] = np.diag([4.0, 1.0, 2.0])
    mats[1, 0, 2] = 1.0
    low, ratio, asym = study.dense_stats(mats, np.array([[True, True, False], [True, True, True]]))
    np.testing.assert_allclose(low, [-1.0, np.linalg.eigvalsh(0.5 * (mats[1] + mats[1].T))[0]])
    np.testing.assert_allclose(ratio[0], -1.0 / 3.0)
    np.testing.assert_allclose(asym, [0.0, 0.25])
    low = np.array([-1.0, 1.0, -2.0, -1.0, np.nan, 2.0])
    summary = study.summarise_covariance(low, low / 4.0, np.zeros(6), windows=3)
    assert (summary["min_eigenvalue"], summary["min_eigenvalue_step"], summary["negative_steps"]) == (-2.0, 2, 3)
    assert summary["negative_stretch_starts"] == [0, 2] and summary["min_eigenvalue_series"] == [-1.0, -2.0, 2.0]


@pytest.mark.parametrize("name", ["ekf", "fastslam2"])
def test_a_short_run_is_finite_and_psd(study, name):
    scenario = get_scenario("bench", steps=200)
    data = simulate(scenario, 1, jax.random.PRNGKey(0))
    config, _ = study.build(name, scenario, {"fastslam2": 4, "rbphd": 3})
    obs = jax.tree.map(lambda a: a[0], data.observations)
    key = jax.random.PRNGKey(1)
    result = study.long_run(config, data.controls[0], obs, data.initial_pose[0], scenario.initial_cov, data.truth_pose[0], key, segment=100, windows=10)
    assert result["steps"] == 200 and not result["any_nonfinite"] and result["first_nonfinite_step"] is None
    assert result["min_eigenvalue_ratio"] > -1e-12  # the exactly known start is singular: PSD to rounding
    assert result["min_eigenvalue_second_half"] > 0 and result["max_relative_asymmetry"] < 1e-12
    assert len(next(iter(result["covariances"].values()))["min_eigenvalue_series"]) == 10
    if name == "ekf":  # the segments carry the state as the filter's own run does
        prior = Gaussian(jnp.asarray(data.initial_pose[0]), jnp.asarray(scenario.initial_cov))
        _, out = run_jit(config.filter, config.params, prior, data.controls[0], obs, key)
        error = np.linalg.norm(np.asarray(out.core.pose_mean[-1, :2]) - data.truth_pose[0, -1, :2])
        assert result["final_position_error_m"] == pytest.approx(error, rel=1e-9)
