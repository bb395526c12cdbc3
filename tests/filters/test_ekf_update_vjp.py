"""The EKF batch update's written derivative (jaxslam.filters.ekf_update) against references."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

from jaxslam.filters import ekf
from jaxslam.filters.base import run
from jaxslam.filters.ekf_update import touched_update, touched_update_reverse
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario, simulate
from jaxslam.tuning import get_objective, make_batch, noise_covariances, noise_parameterisation
from jaxslam.tuning.fit import value_and_grad_forward
from jaxslam.types import Gaussian, Observations

D, L = 3, 6
N = D + 2 * L
LABELS = np.array([2, 0, 5, 0, 4])  # slot 3 does not update and names the landmark of slot 1
UPDATING = np.array([1.0, 1.0, 1.0, 0.0, 0.0])
INDEX = jnp.asarray((D + 2 * LABELS[:, None] + np.arange(2)).reshape(-1))


def dense_update(cov, vehicle_rows, hx, hm, nu, r, index):
    """The batch update by its direct formulas: P with its vehicle rows, dense H (2K, n), K = P H^T S^-1."""
    d, k, n = vehicle_rows.shape[0], nu.shape[0], cov.shape[0]
    p = cov.at[:d].set(vehicle_rows).at[:, :d].set(vehicle_rows.T)
    h = jnp.zeros((k, 2, n)).at[:, :, :d].set(hx)
    h = h.at[jnp.arange(k)[:, None, None], jnp.arange(2)[None, :, None], index.reshape(k, 2)[:, None, :]].add(hm).reshape(2 * k, n)
    s = h @ p @ h.T + jsl.block_diag(*r)
    gain = jnp.linalg.solve(s, h @ p).T
    v = nu.reshape(-1)
    updated = p - gain @ s @ gain.T
    return updated, updated[:d], gain @ v, v @ jnp.linalg.solve(s, v), jnp.linalg.slogdet(s)[1]


def build(b, hx, hm, nu, rr):
    """Update inputs from free arrays: P = B B^T + I/10 (its vehicle rows given
    separately, cov's own replaced by junk), masked slots with zero Jacobians
    and residual and identity noise."""
    p = b @ b.T + 0.1 * jnp.eye(N)
    cov = p.at[:D].set(2.0 * p[:D]).at[:, :D].set(2.0 * p[:, :D])
    w = jnp.asarray(UPDATING)
    r = w[:, None, None] * (rr @ jnp.swapaxes(rr, 1, 2) + 0.01 * jnp.eye(2)) + (1.0 - w)[:, None, None] * jnp.eye(2)
    return cov, p[:D], hx * w[:, None, None], hm * w[:, None, None], nu * w[:, None], r, INDEX


def free_arrays(seed):
    rng = np.random.default_rng(seed)
    k = len(LABELS)
    shapes = [(N, N), (k, 2, D), (k, 2, 2), (k, 2), (k, 2, 2)]
    return tuple(jnp.asarray(rng.normal(size=s)) for s in shapes)


@pytest.mark.parametrize("seed", [0, 1])
def test_written_vjp_and_jvp_equal_those_of_the_dense_update(seed):
    args = free_arrays(seed)
    rng = np.random.default_rng(seed + 10)
    cts = tuple(jnp.asarray(rng.normal(size=np.shape(o))) for o in dense_update(*build(*args)))
    tangents = tuple(jnp.asarray(rng.normal(size=np.shape(a))) for a in args)

    @functools.partial(jax.jit, static_argnums=0)
    def derivatives(update):
        fn = lambda *a: update(*build(*a))  # noqa: E731
        out, vjp = jax.vjp(fn, *args)
        return out, vjp(cts), jax.jvp(fn, args, tangents)[1]

    for x, y in zip(jax.tree.leaves(derivatives(touched_update)), jax.tree.leaves(derivatives(dense_update))):
        np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(y))))

    @jax.jit
    def reverse_only(*a):
        out, vjp = jax.vjp(lambda *a: touched_update_reverse(*build(*a)), *a)
        return out, vjp(cts)

    dense_out, dense_vjp, _ = derivatives(dense_update)
    for x, y in zip(jax.tree.leaves(reverse_only(*args)), jax.tree.leaves((dense_out, dense_vjp))):
        np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(y))))


def test_slots_that_do_not_update_get_zero_finite_gradients():
    cov, vehicle_rows, hx, hm, nu, r, index = build(*free_arrays(2))
    arrays = (cov, vehicle_rows, hx, hm, nu, r)
    cts = tuple(jnp.ones(o.shape) for o in jax.eval_shape(touched_update, *arrays, index))
    grads = jax.jit(lambda cts, *a: jax.vjp(lambda *a: touched_update(*a, index), *a)[1](cts))(cts, *arrays)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    g_hx, g_hm, g_nu, g_r = grads[2:]
    off = UPDATING == 0
    assert not np.any(np.asarray(g_hx)[off]) and not np.any(np.asarray(g_hm)[off]) and not np.any(np.asarray(g_nu)[off])
    # their noise block only enters log det S (as log det I): its cotangent is that of log det S times I
    np.testing.assert_allclose(np.asarray(g_r)[off], np.broadcast_to(np.eye(2), (off.sum(), 2, 2)), atol=1e-12)
    assert np.any(np.asarray(g_hx)[~off]) and np.any(np.asarray(grads[0]))


@pytest.fixture(scope="module")
def bench():
    s = get_scenario("bench", steps=30)
    data = simulate(s, 2, jax.random.PRNGKey(5))
    return s, data, make_batch(data, np.arange(2), jax.random.PRNGKey(0))


@pytest.mark.parametrize("derivative", ["reverse", "any"])
def test_filter_outputs_equal_those_with_the_dense_update(bench, monkeypatch, derivative):
    s, data, batch = bench
    config = ekf.EKFConfig(s.motion, s.sensor, len(s.landmarks), s.dt, derivative=derivative)
    params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))

    def filter_runs():
        one = lambda x0, u, obs: run(ekf.build(config), params, Gaussian(x0, jnp.asarray(s.initial_cov)), u, obs)  # noqa: E731
        return jax.jit(jax.vmap(one))(batch.initial_pose, batch.controls, batch.observations)

    now = filter_runs()
    monkeypatch.setattr(ekf, "touched_update", dense_update)
    monkeypatch.setattr(ekf, "touched_update_reverse", dense_update)
    dense = filter_runs()
    assert float(jnp.sum(now[1].innovation.nis_dof)) > 50  # the landmarks are updated
    for x, y in zip(jax.tree.leaves(now), jax.tree.leaves(dense)):
        if jnp.issubdtype(x.dtype, jnp.floating):
            np.testing.assert_allclose(x, y, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(y))))
        else:
            np.testing.assert_array_equal(x, y)


def test_nll_gradient_equals_central_differences_and_forward_mode(bench):
    s, data, batch = bench
    p = noise_parameterisation()
    free, frozen = p.unconstrain({k: 1.5 * v for k, v in s.noise().items()})

    def nll(derivative):
        filt, params = make_filter("ekf", s.motion, s.sensor, len(s.landmarks), s.dt, s.control_cov, s.meas_cov, derivative=derivative)
        return jax.jit(lambda u: get_objective("nll")(filt, params, p.constrain(u, frozen), batch, s.initial_cov))

    f = nll("reverse")
    value, grad = jax.jit(jax.value_and_grad(f))(free)
    value_fwd, grad_fwd = jax.jit(value_and_grad_forward(nll("any")))(free)
    _, grad_any = jax.jit(jax.value_and_grad(nll("any")))(free)
    assert float(value) == pytest.approx(float(f(free)), rel=1e-12) and float(value_fwd) == pytest.approx(float(value), rel=1e-12)
    for k in free:
        eps = 1e-5
        fd = (f(dict(free, **{k: free[k] + eps})) - f(dict(free, **{k: free[k] - eps}))) / (2 * eps)
        assert float(grad[k]) == pytest.approx(float(fd), rel=1e-6), k
        assert float(grad_fwd[k]) == pytest.approx(float(grad[k]), rel=1e-9), k
        assert float(grad_any[k]) == pytest.approx(float(grad[k]), rel=1e-9), k
    with pytest.raises(TypeError, match="custom_vjp"):
        value_and_grad_forward(f)(free)


@pytest.mark.parametrize("variant", [dict(iterations=2), dict(joseph=True)])
def test_iterated_and_joseph_gradients_equal_central_differences(bench, variant):
    s, data, batch = bench
    config = dataclasses.replace(ekf.EKFConfig(s.motion, s.sensor, len(s.landmarks), s.dt), **variant)
    obs = Observations(*(a[0, :20] for a in batch.observations))
    log_sigma = jnp.log(jnp.asarray([s.sigma_v, s.sigma_w, s.sigma_r, s.sigma_b]))

    @jax.jit
    def loglik(log_sigma):
        q, r = noise_covariances(dict(zip(("sigma_v", "sigma_w", "sigma_r", "sigma_b"), jnp.exp(log_sigma))))
        out = run(ekf.build(config), ekf.EKFParams(q, r), Gaussian(batch.initial_pose[0], jnp.asarray(s.initial_cov)), batch.controls[0, :20], obs)[1]
        return jnp.sum(out.core.log_likelihood)

    grad = jax.jit(jax.grad(loglik))(log_sigma)
    eps = 1e-5
    fd = [(loglik(log_sigma.at[i].add(eps)) - loglik(log_sigma.at[i].add(-eps))) / (2 * eps) for i in range(4)]
    np.testing.assert_allclose(grad, np.asarray(fd), rtol=1e-6)
