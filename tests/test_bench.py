import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from threadpoolctl import threadpool_info

from jaxslam.baselines import numpy_ekf
from jaxslam.batching import map_runs
from jaxslam.bench import BENCH_KEYS, bench, filter_runs, format_table, single_threaded_blas
from jaxslam.filters import ekf
from jaxslam.models import Bicycle, RangeBearing, Unicycle
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations


def prepare(scenario, runs, seed=0, dtype=np.float64):
    data = simulate(scenario, runs, jax.random.key(seed))
    config = ekf.EKFConfig(scenario.motion, scenario.sensor, num_landmarks=len(scenario.landmarks), dt=scenario.dt, landmark_outputs=False)
    params = ekf.EKFParams(scenario.control_cov.astype(dtype), scenario.meas_cov.astype(dtype))
    priors = Gaussian(data.initial_pose.astype(dtype), scenario.initial_cov.astype(dtype))
    obs = Observations(data.z.astype(dtype), data.valid, data.label)
    return data, config, params, priors, obs


def numpy_reference(scenario, data):
    return numpy_ekf.filter_runs(
        data.controls, data.z, data.valid, data.label, data.initial_pose, scenario.initial_cov, scenario.control_cov, scenario.meas_cov,
        motion=scenario.motion, sensor=scenario.sensor, num_landmarks=len(scenario.landmarks), dt=scenario.dt,
    )  # fmt: skip


def test_bench_returns_the_promised_keys_with_sane_values():
    result = bench("ekf", runs=3, steps=20, landmarks=6, numpy_runs=2, chunk=2)
    assert tuple(result) == BENCH_KEYS
    assert (result["runs"], result["steps"], result["landmarks"], result["dtype"]) == (3, 20, 6, "f64")
    assert result["devices"] == len(jax.local_devices())
    assert result["compile_s"] > result["wall_s"] > 0
    np.testing.assert_allclose(result["us_per_step_run"], result["wall_s"] / 60 * 1e6)
    np.testing.assert_allclose(result["speedup_vs_numpy"], result["numpy_us_per_step_run"] / result["us_per_step_run"])
    assert 0 < result["peak_rss_mb"] < 64 * 1024
    json.dumps(result)


@pytest.mark.parametrize("bad", [dict(runs=0), dict(steps=-1), dict(dtype="f16"), dict(numpy_runs=5), dict(landmarks=1), dict(chunk=0)])
def test_bench_rejects_bad_arguments(bad):
    args = dict(runs=2, steps=5) | bad
    with pytest.raises(ValueError):
        bench("ekf", **args)


BENCH = get_scenario("bench", steps=200, num_landmarks=20)


@pytest.fixture(scope="module")
def bench_f64():
    """Three runs of `bench` filtered in float64: (data, pose means, pose covs)."""
    data, config, params, priors, obs = prepare(BENCH, runs=3, seed=4)
    return data, *filter_runs(ekf.build(config), params, priors, data.controls, obs, chunk=2)


def test_numpy_reference_equals_the_jax_filter_on_bench(bench_f64):
    data, mean, cov = bench_f64
    want_mean, want_cov = numpy_reference(BENCH, data)
    assert data.valid.sum() > 1000
    np.testing.assert_allclose(mean, want_mean, atol=1e-6)
    np.testing.assert_allclose(cov, want_cov, atol=1e-6)


@pytest.mark.parametrize(
    "scenario",
    [
        dataclasses.replace(get_scenario("bench", steps=150, num_landmarks=12), sensor=RangeBearing(max_range=12.0, offset=(0.4, -0.2)), motion=Unicycle(exact=False)),
        get_scenario("webmap", steps=320),
    ],
    ids=["offset-euler", "webmap-bicycle"],
)
def test_numpy_reference_equals_the_jax_filter(scenario):
    data, config, params, priors, obs = prepare(scenario, runs=3, seed=4)
    mean, cov = filter_runs(ekf.build(config), params, priors, data.controls, obs, chunk=2)
    want_mean, want_cov = numpy_reference(scenario, data)
    assert data.valid.sum() > 50  # the runs do update and initialise landmarks
    np.testing.assert_allclose(mean, want_mean, atol=1e-6)
    np.testing.assert_allclose(cov, want_cov, atol=1e-6)


def test_numpy_reference_rejects_models_it_does_not_have():
    scenario = get_scenario("bench", steps=5, num_landmarks=4)
    data = simulate(scenario, 1, jax.random.key(0))
    with pytest.raises(ValueError, match="sensor"):
        numpy_ekf.ekf_slam(data.controls[0], data.z[0], data.valid[0], data.label[0], np.zeros(3), np.zeros((3, 3)), np.eye(2), np.eye(2), motion=Unicycle(), sensor=object(), num_landmarks=4, dt=0.1)
    with pytest.raises(ValueError, match="motion"):
        numpy_ekf.motion_step(object(), np.zeros(3), np.zeros(2), 0.1)


def test_numpy_motion_jacobians_match_autodiff():
    x, u = np.array([1.0, -2.0, 0.7]), np.array([2.0, 0.3])
    for model in (Unicycle(exact=True), Unicycle(exact=False), Bicycle(wheelbase=3.0)):
        for w in (0.3, 1e-5, 0.0):
            u[1] = w
            x1, f, g = numpy_ekf.motion_step(model, x, u, 0.1)
            want_f, want_g = jax.jacfwd(model, argnums=(0, 1))(jnp.array(x), jnp.array(u), 0.1)
            np.testing.assert_allclose(x1, model(jnp.array(x), jnp.array(u), 0.1), atol=1e-12)
            np.testing.assert_allclose(f, want_f, atol=1e-10)
            np.testing.assert_allclose(g, want_g, atol=1e-10)


def test_map_runs_equals_vmap_for_any_chunk():
    fn = lambda a, b: (jnp.sin(a) * b.sum(), {"c": jnp.cumsum(b)})  # noqa: E731
    a, b = np.linspace(0, 1, 7), np.arange(21.0).reshape(7, 3)
    want = jax.vmap(fn)(a, b)
    for chunk in (1, 3, 7, 50):
        got = map_runs(fn, a, b, chunk=chunk)
        np.testing.assert_allclose(got[0], want[0], rtol=1e-12)
        np.testing.assert_allclose(got[1]["c"], want[1]["c"], rtol=1e-12)
    with pytest.raises(ValueError, match="leading"):
        map_runs(fn, a, b[:3], chunk=2)


def test_float32_filter_stays_close_to_float64(bench_f64):
    data, mean64, _ = bench_f64
    _, config, params32, priors32, obs32 = prepare(BENCH, runs=3, seed=4, dtype=np.float32)
    mean32, cov32 = filter_runs(ekf.build(config), params32, priors32, data.controls.astype(np.float32), obs32, chunk=2)
    assert mean32.dtype == cov32.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(mean32[..., :2], float) - np.asarray(mean64[..., :2]))) < 1e-3


def test_single_threaded_blas_sets_one_thread_and_restores_the_setting():
    def blas_threads():
        return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]

    before = blas_threads()
    assert before, "threadpoolctl finds no BLAS library in this process (NumPy's wheels ship OpenBLAS)"
    a = np.random.default_rng(0).normal(size=(64, 64))
    with single_threaded_blas():
        assert blas_threads() == [1] * len(before)
        inside = a @ a
    assert blas_threads() == before
    np.testing.assert_allclose(inside, a @ a)


SHARDED = textwrap.dedent(
    """
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    from jaxslam.bench import filter_runs
    from jaxslam.filters import ekf
    from jaxslam.sim import get_scenario, simulate
    from jaxslam.types import Gaussian, Observations
    assert len(jax.local_devices()) == 2
    sc = get_scenario("bench", steps=40, num_landmarks=8)
    d = simulate(sc, 5, jax.random.key(3))
    config = ekf.EKFConfig(sc.motion, sc.sensor, num_landmarks=8, dt=sc.dt, landmark_outputs=False)
    args = (ekf.build(config), ekf.EKFParams(sc.control_cov, sc.meas_cov), Gaussian(d.initial_pose, sc.initial_cov), d.controls, Observations(d.z, d.valid, d.label))
    mean, cov = filter_runs(*args, chunk=2)  # 5 runs over 2 devices: padded to 2 x 2 x 2
    np.savez(OUT, mean=np.asarray(mean), cov=np.asarray(cov))
    """
)


def test_sharded_runs_equal_the_single_device_run(tmp_path):
    out = tmp_path / "sharded.npz"
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip(), JAX_PLATFORMS="cpu")
    code = SHARDED.replace("OUT", repr(str(out)))
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=os.path.dirname(os.path.dirname(__file__)), timeout=300)
    scenario = get_scenario("bench", steps=40, num_landmarks=8)
    data, config, params, priors, obs = prepare(scenario, runs=5, seed=3)
    mean, cov = filter_runs(ekf.build(config), params, priors, data.controls, obs, chunk=2)
    with np.load(out) as f:
        np.testing.assert_allclose(f["mean"], mean, atol=1e-12)
        np.testing.assert_allclose(f["cov"], cov, atol=1e-12)


def test_cli_bench_prints_one_json_object(capsys):
    from jaxslam.cli import main

    args = ["--runs", "3", "--steps", "20", "--landmarks", "6", "--numpy-runs", "2", "--chunk", "2"]  # as above: compiled once
    assert main(["bench", "ekf", *args, "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert tuple(printed) == BENCH_KEYS and printed["landmarks"] == 6
    table = format_table(printed)
    assert "speedup vs NumPy" in table and f"{printed['speedup_vs_numpy']:.1f}x" in table
    assert main(["bench", "ekf", "--runs", "0", "--steps", "10"]) == 2


def test_bench_simulates_in_chunks_the_same_runs():
    from jaxslam.bench import _simulate_in_chunks

    scenario = get_scenario("bench", steps=30, num_landmarks=6)
    whole, chunked = simulate(scenario, 4, jax.random.key(1)), _simulate_in_chunks(scenario, 4, jax.random.key(1), chunk=2)
    for a, b in zip(whole[:-1], chunked[:-1]):
        np.testing.assert_array_equal(a, b)
