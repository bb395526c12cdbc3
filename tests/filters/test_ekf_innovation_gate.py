"""The innovation gate of EKF-SLAM with known association (outlier rejection)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_ekf import nonlinear_problem

from jaxslam.filters import ekf
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.models import RangeBearing, Unicycle
from jaxslam.types import Gaussian
from compiled import run_jit

PRIOR = Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4)


def _with_gate(config, gate):
    return ekf.EKFConfig(config.motion, config.sensor, config.num_landmarks, config.dt, innovation_gate=gate)


def _corrupt(obs, step, slot, dz):
    """The scan with observation (step, slot) moved by dz (2,)."""
    return obs._replace(z=obs.z.at[step, slot].add(jnp.asarray(dz)))


def _drop(obs, step, slot):
    return obs._replace(valid=obs.valid.at[step, slot].set(False))


def test_a_wide_gate_changes_nothing():
    config, params, controls, obs = nonlinear_problem()
    _, plain = run_jit(ekf.build(config), params, PRIOR, controls, obs)
    _, gated = run_jit(ekf.build(_with_gate(config, 1e12)), params, PRIOR, controls, obs)
    np.testing.assert_array_equal(gated.gating.gated, 0)
    np.testing.assert_allclose(gated.core.pose_mean, plain.core.pose_mean, atol=1e-13)
    np.testing.assert_allclose(gated.core.pose_cov, plain.core.pose_cov, atol=1e-13)
    assert plain.gating is None


def test_the_gate_leaves_out_a_misread_observation_as_if_it_were_absent():
    config, params, controls, obs = nonlinear_problem()
    bad = _corrupt(obs, 20, 1, [3.0, 0.5])  # 3 m and 29 deg off: a misread label
    final, out = run_jit(ekf.build(_with_gate(config, 100.0)), params, PRIOR, controls, bad)
    want_final, want = run_jit(ekf.build(config), params, PRIOR, controls, _drop(obs, 20, 1))
    assert int(out.gating.gated[20]) == 1 and int(out.gating.gated.sum()) == 1
    np.testing.assert_allclose(out.core.pose_mean, want.core.pose_mean, atol=1e-12)
    np.testing.assert_allclose(final.cov, want_final.cov, atol=1e-12)
    np.testing.assert_allclose(out.innovation.nis_dof, want.innovation.nis_dof)
    # without the gate the outlier pulls the estimate away
    _, ungated = run_jit(ekf.build(config), params, PRIOR, controls, bad)
    assert np.max(np.abs(ungated.core.pose_mean[20:, :2] - want.core.pose_mean[20:, :2])) > 0.05


def test_the_gate_is_the_individual_innovation_distance():
    """The gate's decision flips at the squared Mahalanobis distance of the
    observation's innovation, computed here with the dense H P H^T + R."""
    config, params, controls, obs = nonlinear_problem(steps=12)
    step_fn = jax.jit(ekf.step, static_argnames="config")
    state = ekf.init(params, PRIOR, config)
    for t in range(11):
        state, _ = step_fn(params, state, controls[t], jax.tree.map(lambda a: a[t], obs), config=config)
    scan = jax.tree.map(lambda a: a[11], obs)
    predicted = ekf.predict(params, state, controls[11], config)
    d, n = 3, predicted.mean.shape[0]
    x, lms = np.asarray(predicted.mean[:3]), np.asarray(predicted.mean[3:]).reshape(-1, 2)
    p = np.asarray(predicted.cov)
    k = 0
    label = int(scan.label[k])
    assert bool(state.active[label])
    hx, hm = config.sensor.jacobians(jnp.asarray(x), jnp.asarray(lms[label]))
    h = np.zeros((2, n))
    h[:, :d], h[:, d + 2 * label : d + 2 * label + 2] = hx, hm
    s = h @ p @ h.T + np.asarray(params.meas_cov)
    nu = np.asarray(config.sensor.residual(scan.z[k], config.sensor.h(jnp.asarray(x), jnp.asarray(lms[label]))))
    d2 = float(nu @ np.linalg.solve(s, nu))
    # move every other observation far out, so that only slot k decides near d2
    far = scan._replace(z=scan.z.at[1:, 0].add(50.0))
    for gate, kept in ((d2 * (1 + 1e-6), True), (d2 * (1 - 1e-6), False)):
        _, out = step_fn(params, state, controls[11], far, config=_with_gate(config, gate))
        assert int(out.gating.gated) == (far.valid.sum() - 1) + (0 if kept else 1)


def test_gated_nll_is_differentiable():
    config, params, controls, obs = nonlinear_problem(steps=15)
    bad = _corrupt(obs, 10, 0, [2.0, 0.0])
    gated = _with_gate(config, 50.0)

    @jax.jit
    def loss(scale):
        p = ekf.EKFParams(params.control_cov, params.meas_cov * scale)
        return -jnp.sum(run(ekf.build(gated), p, PRIOR, controls, bad)[1].core.log_likelihood)

    g = jax.jit(jax.grad(loss))(1.0)
    eps = 1e-6
    fd = (loss(1.0 + eps) - loss(1.0 - eps)) / (2 * eps)
    assert np.isfinite(g) and abs(g - fd) < 1e-5 * max(1.0, abs(fd))


def test_bad_gates_are_refused():
    from jaxslam.filters.ekf_association import AssociationConfig

    motion, sensor = Unicycle(), RangeBearing(max_range=10.0)
    for gate in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="innovation_gate"):
            ekf.EKFConfig(motion, sensor, 4, 0.1, innovation_gate=gate)
    with pytest.raises(ValueError, match="known association"):
        ekf.EKFConfig(motion, sensor, 4, 0.1, association=AssociationConfig(), innovation_gate=9.0)
    filt, _ = make_filter("fej", motion, sensor, 4, 0.1, np.eye(2) * 0.01, np.eye(2) * 0.01, innovation_gate=13.8)
    assert filt.config.innovation_gate == 13.8 and filt.config.jacobians == "fej"


def test_command_line_gate(tmp_path, capsys):
    from jaxslam.cli import main

    common = ["--scenario", "bench", "--steps", "20", "--runs", "2", "--no-figures", "--no-progress"]
    assert main(["consistency", *common, "--filter", "fastslam1", "--innovation-gate", "9", "--out", str(tmp_path / "a")]) == 2
    assert "--innovation-gate applies to --filter ekf, fej, ideal, iekf only, not fastslam1" in capsys.readouterr().err
    assert main(["consistency", *common, "--association", "nn", "--innovation-gate", "9", "--out", str(tmp_path / "b")]) == 2
    assert main(["consistency", *common, "--innovation-gate", "1e9", "--out", str(tmp_path / "c")]) == 0
    assert "observations gated out" in capsys.readouterr().out
    with open(tmp_path / "c" / "summary.json") as f:
        assert json.load(f)["observations_gated"] == 0
