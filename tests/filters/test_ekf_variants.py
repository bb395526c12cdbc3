import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_ekf import kalman_reference, linear_problem, nonlinear_problem

from jaxslam import cli, mc
from jaxslam.filters import ekf
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition, Unicycle
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian, Observations, Truth
from compiled import run_jit

J = np.array([[0.0, -1.0], [1.0, 0.0]])


def _nonlinear_truth(seed=1, steps=40):
    """True poses and landmarks of tests/test_ekf.nonlinear_problem (same construction)."""
    rng = np.random.default_rng(seed)
    landmarks = rng.uniform(-8, 8, (6, 2))
    pose, poses = jnp.zeros(3), []
    for _ in range(steps):
        pose = Unicycle()(pose, jnp.array([1.0, 0.2]), 0.5)
        poses.append(pose)
    return jnp.stack(poses), jnp.asarray(landmarks)


@pytest.mark.parametrize("variant", [dict(jacobians="fej"), dict(jacobians="ideal"), dict(iterations=4)])
def test_variants_equal_the_kalman_filter_on_a_linear_model(variant):
    controls, obs, q, r = linear_problem()
    p0 = np.diag([0.1, 0.2, 0.05])
    config = ekf.EKFConfig(RandomWalk(), RelativePosition(frame="world"), num_landmarks=4, dt=1.0, **variant)
    params = ekf.EKFParams(jnp.array(q), jnp.array(r))
    # truth does not matter for a linear model: any poses and landmarks
    truth = Truth(jnp.ones((30, 3)), jnp.ones((4, 2))) if variant.get("jacobians") == "ideal" else None
    final, out = run_jit(ekf.build(config), params, Gaussian(jnp.zeros(3), jnp.array(p0)), jnp.array(controls), obs, truth=truth)
    want_means, want_cov = kalman_reference(controls, obs, q, r, 4, p0)
    np.testing.assert_allclose(out.core.pose_mean, want_means[:, :3], atol=1e-9)
    np.testing.assert_allclose(final.mean, want_means[-1], atol=1e-9)
    np.testing.assert_allclose(final.cov, want_cov, atol=1e-9)


def test_one_iteration_is_the_standard_update():
    config, params, controls, obs = nonlinear_problem()
    prior = Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4)
    _, a = run_jit(ekf.build(config), params, prior, controls, obs)
    _, b = run_jit(ekf.build(dataclasses.replace(config, iterations=1, jacobians="ekf")), params, prior, controls, obs)
    np.testing.assert_array_equal(a.core.pose_mean, b.core.pose_mean)


def test_iterated_update_reaches_the_map_estimate_of_one_update():
    """After enough Gauss-Newton passes the mean minimises the update's MAP cost
    (x - x^-)^T P^-1 (x - x^-) + |z - h(x)|^2_R over the whole state."""
    sensor = RangeBearing()
    config = ekf.EKFConfig(Unicycle(), sensor, num_landmarks=2, dt=1.0, iterations=40)
    params = ekf.EKFParams(jnp.diag(jnp.array([0.1, 0.05]) ** 2), jnp.diag(jnp.array([0.1, 0.05]) ** 2))
    lms = jnp.array([[4.0, 2.0], [1.0, -4.0]])
    prior = Gaussian(jnp.zeros(3), jnp.diag(jnp.array([0.2, 0.2, 0.05])))
    state = ekf.init(params, prior, config)
    first = Observations(jax.vmap(sensor.h, (None, 0))(jnp.zeros(3), lms), jnp.ones(2, bool), jnp.arange(2, dtype=jnp.int32))
    state = ekf.augment(params, state, first, config)
    z = jax.vmap(sensor.h, (None, 0))(jnp.array([0.05, -0.03, 0.04]), lms) + jnp.array([[0.03, -0.01], [-0.02, 0.015]])
    obs = Observations(z, jnp.ones(2, bool), jnp.arange(2, dtype=jnp.int32))

    def cost(x):
        dx = x - state.mean
        nu = jax.vmap(sensor.residual)(z, jax.vmap(sensor.h, (None, 0))(x[:3], x[3:].reshape(2, 2)))
        return dx @ jnp.linalg.solve(state.cov, dx) + jnp.sum(jnp.linalg.solve(params.meas_cov, nu.T).T * nu)

    update = jax.jit(ekf.update, static_argnums=3)
    means = [update(params, state, obs, dataclasses.replace(config, iterations=i))[0].mean for i in (1, 2, 40)]
    grads = [float(jnp.abs(g).max()) for g in jax.jit(jax.vmap(jax.grad(cost)))(jnp.stack(means))]
    costs = jax.jit(jax.vmap(cost))(jnp.stack(means))
    assert grads[2] < 1e-6 < 1e-2 < grads[0]
    assert costs[2] < costs[1] < costs[0]


def test_fej_keeps_first_estimates_and_uses_them():
    config, params, controls, obs = nonlinear_problem()
    config = dataclasses.replace(config, jacobians="fej")
    prior = Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4)
    state = ekf.init(params, prior, config)
    firsts = {}
    jit_step = jax.jit(ekf.step, static_argnames="config")
    for t in range(12):
        before = state
        state, out = jit_step(params, state, controls[t], jax.tree.map(lambda a: a[t], obs), config=config)
        new = np.asarray(state.active & ~before.active)
        for i in np.flatnonzero(new):
            firsts[i] = np.asarray(state.mean[3 + 2 * i : 5 + 2 * i])
        for i, m in firsts.items():
            np.testing.assert_array_equal(state.lin_landmarks[i], m)
    # the motion Jacobian of Huang et al.: [[I, J (p_{k+1|k} - p_{k|k-1})], [0, 1]]
    f, _ = ekf.motion_jacobians(state, controls[12], config)
    pred = ekf.predict(params, state, controls[12], config)
    want = np.eye(3)
    want[:2, 2] = J @ (np.asarray(pred.mean[:2]) - np.asarray(state.lin_pose[:2]))
    np.testing.assert_allclose(f, want, atol=1e-12)
    np.testing.assert_array_equal(pred.lin_pose, pred.mean[:3])
    # the measurement Jacobians at the predicted pose and the first landmark estimates
    o = jax.tree.map(lambda a: a[12], obs)
    hx, hm = ekf.measurement_jacobians(pred, o, config)
    k = int(np.flatnonzero(np.asarray(o.valid & state.active[o.label]))[0])
    want_hx, want_hm = config.sensor.jacobians(pred.mean[:3], state.lin_landmarks[o.label[k]])
    np.testing.assert_allclose(hx[k], want_hx, atol=1e-12)
    np.testing.assert_allclose(hm[k], want_hm, atol=1e-12)


def test_ideal_uses_the_truth_and_needs_it():
    config, params, controls, obs = nonlinear_problem()
    config = dataclasses.replace(config, jacobians="ideal")
    poses, lms = _nonlinear_truth()
    prior = Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4)
    filt = ekf.build(config, "ideal")
    final, out = run_jit(filt, params, prior, controls, obs, truth=Truth(poses, lms))
    assert np.all(np.isfinite(out.core.pose_mean)) and np.linalg.eigvalsh(np.asarray(final.cov)).min() > -1e-12
    state = ekf.init(params, prior, config)
    f, _ = ekf.motion_jacobians(state, controls[0], config, truth_pose=poses[0])
    want = np.eye(3)
    want[:2, 2] = J @ np.asarray(poses[0, :2])
    np.testing.assert_allclose(f, want, atol=1e-12)
    # the ideal filter is closer to the truth than estimated Jacobians would suggest: finite and bounded
    err = np.linalg.norm(np.asarray(out.core.pose_mean[:, :2] - poses[:, :2]), axis=1)
    assert err.max() < 1.0
    with pytest.raises(ValueError, match="needs the true poses"):
        run(filt, params, prior, controls, obs)
    with pytest.raises(ValueError, match="needs the true poses"):
        run(filt, params, prior, controls, obs, truth=Truth(poses, None))
    with pytest.raises(ValueError, match=r"truth\.pose must have shape \(40, 3\)"):
        run(filt, params, prior, controls, obs, truth=Truth(poses[:5], lms))
    with pytest.raises(ValueError, match=r"truth\.landmarks must have shape \(6, 2\)"):
        run(filt, params, prior, controls, obs, truth=Truth(poses, lms[:3]))
    with pytest.raises(ValueError, match="needs the true poses"):
        ekf.step(params, ekf.init(params, prior, config), controls[0], jax.tree.map(lambda a: a[0], obs), config=config)


def test_bad_variant_configs():
    with pytest.raises(ValueError, match="jacobians"):
        ekf.EKFConfig(Unicycle(), RangeBearing(), 3, 0.1, jacobians="first")
    with pytest.raises(ValueError, match="iterations"):
        ekf.EKFConfig(Unicycle(), RangeBearing(), 3, 0.1, iterations=0)
    with pytest.raises(ValueError, match="iterated"):
        ekf.EKFConfig(Unicycle(), RangeBearing(), 3, 0.1, jacobians="fej", iterations=3)


@pytest.mark.parametrize("variant", [dict(jacobians="fej"), dict(jacobians="ideal"), dict(iterations=3)])
def test_variants_jit_and_vmap(variant):
    config, params, controls, obs = nonlinear_problem()
    config = dataclasses.replace(config, **variant)
    poses, lms = _nonlinear_truth()
    steps = 4
    truth = Truth(poses[:steps], lms) if variant.get("jacobians") == "ideal" else None
    filt = ekf.build(config)
    prior = Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4)
    cut = jax.tree.map(lambda a: a[:steps], obs)
    eager_final, eager_out = run(filt, params, prior, controls[:steps], cut, truth=truth)
    final, out = run_jit(filt, params, prior, controls[:steps], cut, truth=truth)
    np.testing.assert_allclose(final.cov, eager_final.cov, atol=1e-12)
    np.testing.assert_allclose(out.core.pose_mean, eager_out.core.pose_mean, atol=1e-12)
    batch_u = jnp.stack([controls[:steps] * (1 + 0.01 * i) for i in range(3)])
    vm_final, vm_out = jax.vmap(lambda u: run_jit(filt, params, prior, u, cut, truth=truth))(batch_u)
    for i in range(3):
        f, o = run_jit(filt, params, prior, batch_u[i], cut, truth=truth)
        np.testing.assert_allclose(vm_out.core.pose_mean[i], o.core.pose_mean, atol=1e-12)
        np.testing.assert_allclose(vm_final.cov[i], f.cov, atol=1e-12)


def test_variant_gradients_are_finite():
    config, params, controls, obs = nonlinear_problem()
    for variant in (dict(jacobians="fej"), dict(iterations=2)):
        cfg = dataclasses.replace(config, **variant)

        def loglik(log_q):
            p = params._replace(control_cov=jnp.diag(jnp.exp(log_q)))
            _, out = run(ekf.build(cfg), p, Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4), controls[:5], jax.tree.map(lambda a: a[:5], obs))
            return jnp.sum(out.core.log_likelihood)

        g = jax.jit(jax.grad(loglik))(jnp.log(jnp.diag(params.control_cov)))
        assert np.all(np.isfinite(g)) and np.any(g != 0)


def test_registry_and_runner_pass_truth_to_ideal():
    s = get_scenario("bench", steps=30)  # the command-line test's runs: the same compiled programs
    built = {name: make_filter(name, s.motion, s.sensor, len(s.landmarks), s.dt, s.control_cov, s.meas_cov) for name in ("fej", "ideal", "iekf")}
    assert built["ideal"].filter.needs_truth and not built["fej"].filter.needs_truth
    assert built["iekf"].filter.config.iterations > 1
    assert make_filter("iekf", s.motion, s.sensor, 20, s.dt, s.control_cov, s.meas_cov, iterations=5).filter.config.iterations == 5
    source = mc.scenario_source(s, jax.random.PRNGKey(3))
    res = {name: mc.run_monte_carlo(filt, params, source, 2, initial_cov=s.initial_cov, progress=False) for name, (filt, params) in built.items()}
    for name, r in res.items():
        assert np.all(np.isfinite(r.pose_mean)), name
        assert np.isfinite(np.nanmean(r.nees_pose)), name
    assert not np.allclose(res["ideal"].pose_cov, res["fej"].pose_cov)
    data = simulate(s, 2, jax.random.PRNGKey(0))
    blind = mc.data_source(data._replace(truth_pose=None, landmarks=None))
    with pytest.raises(ValueError, match="ideal.*truth"):
        mc.run_monte_carlo(*built["ideal"], blind, 2, initial_cov=s.initial_cov, progress=False)


def test_command_line_runs_the_variants(tmp_path, capsys):
    common = ["--no-progress", "--no-figures"]
    assert cli.main(["consistency", "--scenario", "bench", "--steps", "30", "--runs", "2", "--out", str(tmp_path / "c"), "--filter", "fej", *common]) == 0
    data = tmp_path / "data.npz"
    assert cli.main(["simulate", "--scenario", "bench", "--steps", "30", "--runs", "2", "--out", str(data)]) == 0
    assert cli.main(["run", "--data", str(data), "--out", str(tmp_path / "i"), "--filter", "ideal", *common]) == 0
    assert cli.main(["run", "--data", str(data), "--out", str(tmp_path / "t"), "--filter", "iekf", "--iekf-iterations", "2", *common]) == 0
    assert "iekf" in capsys.readouterr().out
    assert cli.main(["run", "--data", str(data), "--out", str(tmp_path / "e"), "--filter", "ekf", "--iekf-iterations", "2", *common]) == 2
    assert "--iekf-iterations applies to --filter iekf only, not ekf" in capsys.readouterr().err
