import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.cli import main
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario, simulate
from jaxslam.tuning.fit import _update
from jaxslam.tuning import CholeskyLogDiag, Log, Logit, Softplus, fit, get_objective, make_batch, noise_parameterisation, objective_values


def test_parameterisations_round_trip_and_reject_invalid_values():
    for t, x in [(Log(), 0.3), (Softplus(), 0.3), (Logit(), 0.8)]:
        np.testing.assert_allclose(t.forward(t.inverse(x)), x, rtol=1e-12)
    cov = np.array([[2.0, 0.3], [0.3, 0.5]])
    t = CholeskyLogDiag(2)
    np.testing.assert_allclose(t.forward(t.inverse(cov)), cov, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(np.asarray(t.forward(jnp.array([-3.0, 2.0, 5.0])))) > 0)
    with pytest.raises(ValueError):
        Log().inverse(-1.0)
    with pytest.raises(ValueError):
        Logit().inverse(1.0)
    p = noise_parameterisation(("sigma_r",))
    free, frozen = p.unconstrain({"sigma_v": 0.1, "sigma_w": 0.2, "sigma_r": 0.3, "sigma_b": 0.4})
    assert set(free) == {"sigma_r"} and set(frozen) == {"sigma_v", "sigma_w", "sigma_b"}
    assert float(p.constrain(free, frozen)["sigma_r"]) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="not defined"):
        noise_parameterisation(("sigma_q",))


@pytest.fixture(scope="module")
def problem():
    s = get_scenario("bench", steps=40)
    data = simulate(s, 4, jax.random.PRNGKey(0))
    filt, params = make_filter("ekf", s.motion, s.sensor, 20, s.dt, s.control_cov, s.meas_cov)
    return s, data, (filt, params), make_batch(data, np.arange(4), jax.random.PRNGKey(1))


def test_objective_values_match_the_filter_outputs(problem):
    s, data, built, batch = problem
    natural = {k: jnp.asarray(v) for k, v in s.noise().items()}
    from jaxslam.tuning.objectives import filter_outputs

    # the filter outputs and every objective (from one pass), in one compiled program
    out, objectives = jax.jit(lambda natural: (
        filter_outputs(*built, natural, batch, s.initial_cov),
        objective_values(*built, natural, batch, s.initial_cov, ("nll", "nis", "nees", "rmse")),
    ))(natural)
    np.testing.assert_allclose(objectives["nll"], -np.mean(np.sum(np.asarray(out.core.log_likelihood), -1)), rtol=1e-12)
    np.testing.assert_allclose(objectives["nis"], np.log(np.sum(out.innovation.nis) / np.sum(out.innovation.nis_dof)) ** 2, rtol=1e-12)
    # the true noise is calibrated: NIS ratio near 1, NEES objective small, RMSE of decimetres
    assert float(objectives["nis"]) < 0.05 and float(objectives["nees"]) < 0.2
    assert 0.0 < float(objectives["rmse"]) < 0.5
    with pytest.raises(ValueError, match="unknown objective"):
        get_objective("mse")


def test_nll_gradient_equals_central_differences(problem):
    s, data, built, batch = problem
    p = noise_parameterisation()
    free, frozen = p.unconstrain(s.noise())
    f = jax.jit(lambda u: get_objective("nll")(*built, p.constrain(u, frozen), batch, s.initial_cov))
    grad = jax.grad(f)(free)
    for k in free:
        eps = 1e-5
        up = dict(free, **{k: free[k] + eps})
        dn = dict(free, **{k: free[k] - eps})
        fd = (f(up) - f(dn)) / (2 * eps)
        assert abs(float(grad[k]) - float(fd)) <= 1e-5 * max(1.0, abs(float(fd))), k


def test_fit_recovers_the_measurement_noise_and_is_deterministic(problem):
    s, data, built, _ = problem
    obj = functools.partial(get_objective("nll"), *built, initial_cov=s.initial_cov)
    init = dict(s.noise(), sigma_r=0.4, sigma_b=0.2)
    kw = dict(key=jax.random.PRNGKey(3), steps=60, learning_rate=0.1, progress=False)
    parameterisation = noise_parameterisation(("sigma_r", "sigma_b"))
    res = fit(obj, parameterisation, init, data, **kw)
    assert res.params["sigma_r"] == pytest.approx(0.1, rel=0.15)
    assert res.params["sigma_b"] == pytest.approx(np.deg2rad(1.0), rel=0.15)
    assert res.history[-1] < res.history[0]
    # the same numbers again: a shorter fit twice, and its losses are the first of the long one's
    # (fits of the same objective and parameterisation share one compiled update)
    traces = _update._cache_size()
    short = [fit(obj, parameterisation, init, data, **dict(kw, steps=5)) for _ in range(2)]
    assert short[0].params == short[1].params and list(short[0].history) == list(res.history[:5])
    assert _update._cache_size() == traces


def test_tune_command_writes_tuned_json(tmp_path):
    out = tmp_path / "t"
    assert main(["tune", "--scenario", "bench", "--runs", "3", "--data-steps", "30", "--params", "sigma_r", "--init", "sigma_r=0.3", "--steps", "5", "--out", str(out), "--no-progress"]) == 0
    tuned = json.loads((out / "tuned.json").read_text())
    assert tuned["initial"]["sigma_r"] == 0.3 and set(tuned["tuned"]) >= {"sigma_r"} and len(tuned["loss_history"]) == 5
    assert tuned["tuned"]["sigma_r"] < 0.3 and (out / "tuning.png").stat().st_size > 1000


@pytest.mark.slow
def test_particle_score_with_stop_gradient_resampling_approaches_the_kalman_score():
    """Linear-Gaussian SLAM (random walk, world-frame relative positions): EKF-SLAM is
    the Kalman filter, so its log-likelihood gradient is the exact score; FastSLAM's
    log likelihood estimate with stop-gradient resampling gives an estimate of it."""
    from jaxslam.filters import ekf
    from jaxslam.models import RandomWalk, RelativePosition
    from jaxslam.types import Gaussian, Observations

    rng = np.random.default_rng(5)
    steps, lms = 6, rng.uniform(-3, 3, (3, 2))
    q, r = np.diag([0.2, 0.2, 0.05]) ** 2, np.diag([0.3, 0.3]) ** 2
    pose, controls, zs = np.zeros(3), [], []
    for _ in range(steps):
        u = np.array([0.3, -0.2, 0.0])
        pose = pose + u + rng.normal(0, [0.2, 0.2, 0.05])
        controls.append(u)
        zs.append(lms - pose[:2] + rng.normal(0, 0.3, (3, 2)))
    obs = Observations(jnp.array(np.stack(zs)), jnp.ones((steps, 3), bool), jnp.tile(jnp.arange(3, dtype=jnp.int32), (steps, 1)))
    controls, prior = jnp.array(np.stack(controls)), Gaussian(jnp.zeros(3), jnp.zeros((3, 3)))
    motion, sensor = RandomWalk(), RelativePosition(frame="world")

    def kalman_nll(log_scales):
        config = ekf.EKFConfig(motion, sensor, 3, 1.0)
        params = ekf.EKFParams(jnp.exp(2 * log_scales[0]) * q, jnp.exp(2 * log_scales[1]) * r)
        return -run(ekf.build(config), params, prior, controls, obs)[1].core.log_likelihood.sum()

    filt, fastslam_params = make_filter("fastslam1", motion, sensor, 3, 1.0, q, r, particles=400, stop_gradient=True, ess_threshold=1.0)

    def particle_nll(log_scales, key):
        params = fastslam_params._replace(control_cov=jnp.exp(2 * log_scales[0]) * q, meas_cov=jnp.exp(2 * log_scales[1]) * r)
        return -run(filt, params, prior, controls, obs, key)[1].core.log_likelihood.sum()

    at = jnp.array([0.2, -0.1])
    want = jax.grad(kalman_nll)(at)
    grads = np.asarray(jax.jit(jax.vmap(jax.grad(particle_nll), (None, 0)))(at, jax.random.split(jax.random.PRNGKey(0), 64)))
    mean, se = grads.mean(0), grads.std(0, ddof=1) / np.sqrt(len(grads))
    assert np.all(se < 0.1 * np.linalg.norm(want)), (mean, se, want)  # precise enough to tell a wrong score apart
    assert np.all(np.abs(mean - np.asarray(want)) < 3.5 * se), (mean, se, want)
