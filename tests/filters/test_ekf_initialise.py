"""The landmark initialisation's covariance write (jaxslam.filters.ekf_initialise) and its written derivative."""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

from jaxslam.filters.ekf_initialise import write_new_rows, write_new_rows_reverse

D, K, N = 3, 4, 15
INDEX = jnp.asarray([5, 6, N, N + 1, 11, 12, N + 4, N + 5])  # slots 0 and 2 create landmarks, 1 and 3 nothing


def inputs(seed):
    rng = np.random.default_rng(seed)
    shapes = [(N, N), (D, N), (2 * K, D), (K, 2, 2)]
    return tuple(jnp.asarray(rng.normal(size=s)) for s in shapes)


def test_the_write_sets_the_new_rows_and_columns_and_keeps_the_rest():
    cov, vehicle_rows, gx, meas = inputs(0)
    out = np.asarray(write_new_rows(cov, vehicle_rows, gx, meas, INDEX))
    written = np.asarray(INDEX[INDEX < N])
    slots = np.flatnonzero(np.asarray(INDEX) < N)
    rows = np.asarray(gx @ vehicle_rows)[slots]
    block = np.asarray(gx @ vehicle_rows[:, :D] @ gx.T + jsl.block_diag(*meas))[np.ix_(slots, slots)]
    rows[:, written] = 0.5 * (block + block.T)
    np.testing.assert_allclose(out[written], rows, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[:, written], rows.T, rtol=1e-12, atol=1e-12)
    kept = np.setdiff1d(np.arange(N), written)
    np.testing.assert_array_equal(out[np.ix_(kept, kept)], np.asarray(cov)[np.ix_(kept, kept)])


@pytest.mark.parametrize("seed", [1, 2])
def test_written_vjp_equals_that_of_the_plain_write(seed):
    cov, vehicle_rows, gx, meas = inputs(seed)
    g = jnp.asarray(np.random.default_rng(seed + 10).normal(size=(N, N)))  # not symmetric
    out, plain = jax.vjp(lambda *a: write_new_rows(*a, INDEX), cov, vehicle_rows, gx, meas)
    out_r, written = jax.vjp(lambda *a: write_new_rows_reverse(*a, INDEX), cov, vehicle_rows, gx, meas)
    np.testing.assert_array_equal(out_r, out)
    for a, b in zip(written(g), plain(g)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_written_vjp_under_vmap_equals_a_loop():
    batch = [inputs(s) for s in range(3)]
    stacked = tuple(jnp.stack(x) for x in zip(*batch))
    loss = lambda *a: jnp.sum(jnp.sin(write_new_rows_reverse(*a, INDEX)))  # noqa: E731
    grads = jax.vmap(jax.grad(loss, argnums=(0, 1, 2, 3)))(*stacked)
    for i, args in enumerate(batch):
        for a, b in zip(grads, jax.grad(lambda *x: jnp.sum(jnp.sin(write_new_rows(*x, INDEX))), argnums=(0, 1, 2, 3))(*args)):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-12)
