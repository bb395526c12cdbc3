import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.association import NEW, REJECT
from jaxslam.filters.ekf_association import AssociationConfig, _labels_from_assignment, landmark_bookkeeping, map_predictions
from jaxslam.models import RangeBearing


def test_map_predictions_equal_dense_jacobian_products():
    rng = np.random.default_rng(0)
    L, d = 4, 3
    n = d + 2 * L
    mean = np.concatenate([[0.5, -0.2, 0.3], rng.uniform(-6, 6, 2 * L)])
    a = rng.normal(size=(n, n))
    cov = a @ a.T / n
    active = np.array([True, False, True, True])
    sensor = RangeBearing()
    zhat, c = map_predictions(jnp.array(mean), jnp.array(cov), jnp.array(active), sensor, d, L)
    h = np.zeros((2 * L, n))
    for i in range(L):
        if active[i]:
            hx, hm = sensor.jacobians(jnp.array(mean[:3]), jnp.array(mean[d + 2 * i : d + 2 * i + 2]))
            h[2 * i : 2 * i + 2, :3] = hx
            h[2 * i : 2 * i + 2, d + 2 * i : d + 2 * i + 2] = hm
            np.testing.assert_allclose(zhat[i], sensor.h(jnp.array(mean[:3]), jnp.array(mean[d + 2 * i : d + 2 * i + 2])))
    want = (h @ cov @ h.T).reshape(L, 2, L, 2).transpose(0, 2, 1, 3)
    np.testing.assert_allclose(c, want, atol=1e-12)


def test_new_observations_take_free_slots_in_order_and_overflow_is_counted():
    active = jnp.array([True, False, True, False])
    labels, overflow = _labels_from_assignment(jnp.array([2, NEW, REJECT, NEW, NEW, 0]), active)
    np.testing.assert_array_equal(labels, [2, 1, -1, 3, -1, 0])
    assert int(overflow) == 1


def test_landmark_bookkeeping_deletes_after_misses_and_tentative_at_first_miss():
    acfg = AssociationConfig(max_misses=2, confirm_after=2)
    active = jnp.array([True, True, True])
    in_view = jnp.array([True, True, True])
    matches, misses = jnp.array([5, 1, 5]), jnp.array([1, 0, 0])
    matched = jnp.array([False, False, True])
    m2, x2, delete = landmark_bookkeeping(matches, misses, active, in_view, matched, jnp.array(True), acfg)
    np.testing.assert_array_equal(delete, [True, True, False])  # 2 misses; tentative missed once
    np.testing.assert_array_equal(m2, [0, 0, 6])
    _, x3, delete = landmark_bookkeeping(matches, misses, active, in_view, matched, jnp.array(False), acfg)
    assert not np.any(delete)  # no scan, no miss
    with pytest.raises(ValueError, match="association method"):
        AssociationConfig(method="greedy")
