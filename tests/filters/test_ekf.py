import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.filters import ekf
from jaxslam.filters.base import run
from jaxslam.models import RandomWalk, RangeBearing, RelativePosition, Unicycle
from jaxslam.types import Gaussian, Observations
from compiled import run_jit


def linear_problem(seed=0, steps=30, num_landmarks=4, slots=3):
    """Random-walk vehicle with world-frame relative-position sensing: a linear-Gaussian SLAM."""
    rng = np.random.default_rng(seed)
    landmarks = rng.uniform(-5, 5, (num_landmarks, 2))
    q = np.diag([0.05, 0.03, 0.01]) ** 2
    r = np.array([[0.04, 0.01], [0.01, 0.09]])
    pose = np.zeros(3)
    controls, zs, valid, labels = [], [], [], []
    for _ in range(steps):
        u = rng.normal(0, 0.3, 3)
        pose = pose + u + rng.multivariate_normal(np.zeros(3), q)
        seen = rng.permutation(num_landmarks)[:slots]
        ok = rng.random(slots) < 0.7
        z = landmarks[seen] - pose[:2] + rng.multivariate_normal(np.zeros(2), r, slots)
        controls.append(u), zs.append(z), valid.append(ok), labels.append(np.where(ok, seen, -1))
    obs = Observations(jnp.array(np.stack(zs)), jnp.array(np.stack(valid)), jnp.array(np.stack(labels), dtype=jnp.int32))
    return np.stack(controls), obs, q, r


def kalman_reference(controls, obs, q, r, num_landmarks, p0):
    """Plain dense Kalman filter on the stacked state [pose, landmarks]."""
    n = 3 + 2 * num_landmarks
    x, p = np.zeros(n), np.zeros((n, n))
    p[:3, :3] = p0
    active = np.zeros(num_landmarks, bool)
    means = []
    for t in range(len(controls)):
        x[:3] += controls[t]
        p[:3, :3] += q
        z, valid, label = (np.asarray(a[t]) for a in obs)
        rows = [k for k in range(len(z)) if valid[k] and active[label[k]]]
        if rows:
            h = np.zeros((2 * len(rows), n))
            for i, k in enumerate(rows):
                h[2 * i : 2 * i + 2, :2] = -np.eye(2)
                h[2 * i : 2 * i + 2, 3 + 2 * label[k] : 5 + 2 * label[k]] = np.eye(2)
            rr = np.kron(np.eye(len(rows)), r)
            s = h @ p @ h.T + rr
            gain = p @ h.T @ np.linalg.inv(s)
            innov = np.concatenate([z[k] - (x[3 + 2 * label[k] : 5 + 2 * label[k]] - x[:2]) for k in rows])
            x = x + gain @ innov
            a = np.eye(n) - gain @ h
            p = a @ p @ a.T + gain @ rr @ gain.T
        for k in range(len(z)):
            if valid[k] and not active[label[k]]:
                j = 3 + 2 * label[k]
                t_ = np.eye(n)
                t_[j : j + 2, :] = 0
                t_[j : j + 2, :2] = np.eye(2)
                x = t_ @ x
                x[j : j + 2] += z[k]
                p = t_ @ p @ t_.T
                p[j : j + 2, j : j + 2] += r
                active[label[k]] = True
        means.append(x.copy())
    return np.array(means), p


@pytest.mark.parametrize("joseph", [False, True])
def test_ekf_on_linear_model_equals_kalman_filter(joseph):
    controls, obs, q, r = linear_problem()
    p0 = np.diag([0.1, 0.2, 0.05])
    config = ekf.EKFConfig(RandomWalk(), RelativePosition(frame="world"), num_landmarks=4, dt=1.0, joseph=joseph)
    params = ekf.EKFParams(jnp.array(q), jnp.array(r))
    final, out = run_jit(ekf.build(config), params, Gaussian(jnp.zeros(3), jnp.array(p0)), jnp.array(controls), obs)
    want_means, want_cov = kalman_reference(controls, obs, q, r, 4, p0)
    np.testing.assert_allclose(out.core.pose_mean, want_means[:, :3], atol=1e-9)
    np.testing.assert_allclose(final.mean, want_means[-1], atol=1e-9)
    np.testing.assert_allclose(final.cov, want_cov, atol=1e-9)


def nonlinear_problem(seed=1, steps=40, slots=4):
    rng = np.random.default_rng(seed)
    landmarks = rng.uniform(-8, 8, (6, 2))
    sensor = RangeBearing(max_range=12.0)
    pose = np.zeros(3)
    controls, zs, valid, labels = [], [], [], []
    for _ in range(steps):
        u = np.array([1.0, 0.2])
        pose = np.asarray(Unicycle()(jnp.array(pose), jnp.array(u), 0.5))
        d = np.linalg.norm(landmarks - pose[:2], axis=1)
        seen = np.argsort(d)[:slots]
        z = np.array([np.asarray(sensor.h(jnp.array(pose), jnp.array(landmarks[i]))) for i in seen])
        z += rng.normal(0, [0.05, 0.01], z.shape)
        controls.append(u + rng.normal(0, [0.05, 0.02])), zs.append(z)
        valid.append(np.ones(slots, bool)), labels.append(seen)
    obs = Observations(jnp.array(np.stack(zs)), jnp.array(np.stack(valid)), jnp.array(np.stack(labels), dtype=jnp.int32))
    config = ekf.EKFConfig(Unicycle(), sensor, num_landmarks=6, dt=0.5)
    params = ekf.EKFParams(jnp.diag(jnp.array([0.05, 0.02]) ** 2), jnp.diag(jnp.array([0.05, 0.01]) ** 2))
    return config, params, jnp.array(np.stack(controls)), obs


def test_jit_equals_eager_and_vmap_equals_loop():
    config, params, controls, obs = nonlinear_problem(steps=8)
    filt = ekf.build(config)
    prior = Gaussian(jnp.zeros(3), jnp.eye(3) * 1e-4)
    with jax.disable_jit():
        eager_final, eager_out = run(filt, params, prior, controls, obs)
    final, out = run_jit(filt, params, prior, controls, obs)
    np.testing.assert_allclose(final.cov, eager_final.cov, atol=1e-12)
    np.testing.assert_allclose(out.core.pose_mean, eager_out.core.pose_mean, atol=1e-12)

    runs = [nonlinear_problem(seed=s, steps=8)[2:] for s in range(3)]
    batch_u = jnp.stack([u for u, _ in runs])
    batch_obs = jax.tree.map(lambda *a: jnp.stack(a), *[o for _, o in runs])
    vm_final, vm_out = jax.vmap(lambda u, o: run_jit(filt, params, prior, u, o))(batch_u, batch_obs)
    for i, (u, o) in enumerate(runs):
        f, out_i = run_jit(filt, params, prior, u, o)
        np.testing.assert_allclose(vm_out.core.pose_mean[i], out_i.core.pose_mean, atol=1e-12)
        np.testing.assert_allclose(vm_final.cov[i], f.cov, atol=1e-12)


def test_outputs_overflow_and_landmark_state():
    config, params, controls, obs = nonlinear_problem()
    prior = Gaussian(jnp.zeros(3), jnp.zeros((3, 3)))
    final, out = run_jit(ekf.build(config), params, prior, controls, obs)
    assert int(final.overflow) == 0
    assert out.landmarks.means.shape == (40, 6, 2) and out.landmarks.covs.shape == (40, 6, 2, 2)
    np.testing.assert_array_equal(out.innovation.nis_dof[0], 0.0)  # first scan only initialises
    assert np.all(out.innovation.nis_dof[1:] > 0)
    assert np.all(np.isfinite(out.core.log_likelihood))
    eig = np.linalg.eigvalsh(np.asarray(final.cov))
    assert eig.min() > -1e-12
    # landmarks beyond the capacity are counted, never silently dropped
    small = ekf.EKFConfig(config.motion, config.sensor, num_landmarks=3, dt=config.dt, landmark_outputs=False)
    final_small, out_small = run_jit(ekf.build(small), params, prior, controls, obs)
    assert int(final_small.overflow) == int(np.sum(np.asarray(obs.label) >= 3))
    assert out_small.landmarks is None
