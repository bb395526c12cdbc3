import datetime
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from stonesoup.metricgenerator.ospametric import GOSPAMetric, OSPAMetric
from stonesoup.types.state import State

from jaxslam.analysis.metrics import (
    gospa,
    gospa_batch,
    ospa,
    ospa_batch,
    rmse_over_time,
    rmse_overall,
)


def test_rmse_on_known_arrays():
    truth = np.zeros((2, 3, 3))
    truth[:, :, 2] = np.pi - 0.05
    est = truth.copy()
    est[0, :, :2] = [3.0, 4.0]  # run 0: 5 m off at every step
    est[1, 1, :2] = [1.0, 0.0]  # run 1: 1 m off at step 1
    est[0, 2, 2] = -np.pi + 0.05  # wrapped heading error 0.1 rad
    out = rmse_over_time(est, truth)
    np.testing.assert_allclose(out["pos_rmse"], np.sqrt([12.5, 13.0, 12.5]), rtol=1e-12)
    np.testing.assert_allclose(out["heading_rmse"], [0.0, 0.0, np.sqrt(0.01 / 2)], atol=1e-12)
    overall = rmse_overall(est, truth)
    assert float(overall["pos_rmse_m"]) == pytest.approx(np.sqrt((25 * 3 + 1) / 6), rel=1e-12)
    assert float(overall["heading_rmse_deg"]) == pytest.approx(np.rad2deg(np.sqrt(0.01 / 6)), rel=1e-9)


def test_rmse_gradient_finite_at_zero_error():
    truth = jnp.ones((2, 4, 3))
    grad = jax.grad(lambda e: rmse_overall(e, truth)["pos_rmse_m"])(truth)
    assert np.all(np.isfinite(grad))
    with pytest.raises(ValueError, match="shape"):
        rmse_over_time(np.zeros((2, 4, 2)), np.zeros((2, 4, 2)))


def brute_force_gospa(x, y, c, p):
    """min over partial assignments of sum d^p + c^p / 2 per unassigned point (alpha = 2)."""
    best = np.inf
    n, m = len(x), len(y)
    for choice in itertools.product(range(-1, m), repeat=n):
        used = [j for j in choice if j >= 0]
        if len(used) != len(set(used)):
            continue
        cost = sum(np.linalg.norm(x[i] - y[j]) ** p for i, j in enumerate(choice) if j >= 0)
        cost += c**p / 2 * (n + m - 2 * len(used))
        best = min(best, cost)
    return best ** (1 / p)


def brute_force_ospa(x, y, c, p):
    if len(x) > len(y):
        x, y = y, x
    m, n = len(x), len(y)
    if n == 0:
        return 0.0
    best = np.inf
    for perm in itertools.permutations(range(n), m):
        cost = sum(min(np.linalg.norm(x[i] - y[j]), c) ** p for i, j in enumerate(perm))
        best = min(best, cost)
    return ((best + c**p * (n - m)) / n) ** (1 / p)


def padded(rng, n_max, n, spread=3.0):
    pts = np.full((n_max, 2), np.nan)  # padding is garbage on purpose
    pts[:n] = rng.uniform(-spread, spread, size=(n, 2))
    mask = np.arange(n_max) < n
    perm = rng.permutation(n_max)
    return pts[perm], mask[perm]


def test_gospa_known_values():
    c, p = 2.0, 2
    empty = np.zeros((0, 2)), np.zeros(0, bool)
    assert gospa(*empty, *empty, c, p).distance == 0.0
    one = np.array([[1.0, 1.0]]), np.array([True])
    r = gospa(*one, *empty, c, p)
    assert r.distance == pytest.approx((c**p / 2) ** (1 / p))
    assert (r.localisation, r.missed, r.false) == (0.0, c**p / 2, 0.0)
    r = gospa(*empty, *one, c, p)
    assert (r.missed, r.false) == (0.0, c**p / 2)
    x = np.array([[0.0, 0.0], [5.0, 5.0], [9.0, 0.0]])
    r = gospa(x, np.ones(3, bool), x[::-1], np.ones(3, bool), c, p)
    assert r == (0.0, 0.0, 0.0, 0.0)
    # one pair 0.5 m apart, one pair beyond the cut-off: a missed and a false point
    y = np.array([[0.5, 0.0], [5.0, 9.0]])
    r = gospa(x[:2], np.ones(2, bool), y, np.ones(2, bool), c, p)
    assert r.localisation == pytest.approx(0.25)
    assert (r.missed, r.false) == (c**p / 2, c**p / 2)
    assert r.distance == pytest.approx(np.sqrt(0.25 + c**p))


def test_gospa_and_ospa_equal_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(40):
        c, p = rng.choice([0.5, 1.0, 2.5]), rng.choice([1, 2, 3])
        X, xm = padded(rng, 5, rng.integers(0, 5))
        Y, ym = padded(rng, 5, rng.integers(0, 5))
        x, y = X[xm], Y[ym]
        r = gospa(X, xm, Y, ym, c, p)
        assert r.distance == pytest.approx(brute_force_gospa(x, y, c, p), rel=1e-10, abs=1e-12)
        assert r.distance ** p == pytest.approx(r.localisation + r.missed + r.false, rel=1e-10, abs=1e-12)
        o = ospa(X, xm, Y, ym, c, p)
        assert o.distance == pytest.approx(brute_force_ospa(x, y, c, p), rel=1e-10, abs=1e-12)
        assert o.distance ** p == pytest.approx(o.localisation**p + o.cardinality**p, rel=1e-10, abs=1e-12)
        assert o.distance == pytest.approx(ospa(Y, ym, X, xm, c, p).distance, rel=1e-12)
        assert o.distance <= c + 1e-12


def test_ospa_known_values():
    empty = np.zeros((0, 2)), np.zeros(0, bool)
    one = np.array([[1.0, 1.0]]), np.array([True])
    assert ospa(*empty, *empty, 1.5, 2) == (0.0, 0.0, 0.0)
    assert ospa(*one, *empty, 1.5, 2).distance == pytest.approx(1.5)
    x = np.array([[0.0, 0.0], [3.0, 0.0]])
    y = np.array([[0.0, 0.6], [3.0, 0.0], [30.0, 30.0]])
    r = ospa(x, np.ones(2, bool), y, np.ones(3, bool), 2.0, 1)
    assert r.localisation == pytest.approx(0.2)
    assert r.cardinality == pytest.approx(2.0 / 3)
    assert r.distance == pytest.approx(0.2 + 2.0 / 3)


@pytest.mark.parametrize("metric", ["ospa", "gospa"])
def test_triangle_inequality_on_random_sets(metric):
    rng = np.random.default_rng(1)
    dist = (lambda a, b: ospa(*a, *b, 1.5, 2).distance) if metric == "ospa" else (
        lambda a, b: gospa(*a, *b, 1.5, 2).distance)
    for _ in range(60):
        sets = [padded(rng, 6, rng.integers(0, 7)) for _ in range(3)]
        assert dist(sets[0], sets[2]) <= dist(sets[0], sets[1]) + dist(sets[1], sets[2]) + 1e-10


def test_batch_helpers_match_single_calls():
    rng = np.random.default_rng(2)
    X = rng.uniform(-3, 3, size=(2, 3, 4, 2))
    Y = rng.uniform(-3, 3, size=(2, 3, 5, 2))
    xm = rng.random((2, 3, 4)) < 0.7
    ym = rng.random((2, 3, 5)) < 0.7
    g = gospa_batch(X, xm, Y, ym, 1.0, 2)
    o = ospa_batch(X, xm, Y, ym, 1.0, 2)
    assert g.distance.shape == (2, 3) and o.cardinality.shape == (2, 3)
    for idx in np.ndindex(2, 3):
        assert tuple(r[idx] for r in g) == pytest.approx(gospa(X[idx], xm[idx], Y[idx], ym[idx], 1.0, 2))
        assert tuple(r[idx] for r in o) == pytest.approx(ospa(X[idx], xm[idx], Y[idx], ym[idx], 1.0, 2))
    # one truth set broadcast against a batch of estimates
    g1 = gospa_batch(X[0, 0], xm[0, 0], Y, ym, 1.0, 2)
    assert g1.distance[1, 2] == pytest.approx(gospa(X[0, 0], xm[0, 0], Y[1, 2], ym[1, 2], 1.0, 2).distance)


def test_metric_arguments_are_checked():
    x = np.zeros((2, 2))
    m = np.ones(2, bool)
    with pytest.raises(ValueError, match="alpha"):
        gospa(x, m, x, m, 1.0, 2, alpha=1)
    with pytest.raises(ValueError, match="order p"):
        ospa(x, m, x, m, 1.0, 0.5)
    with pytest.raises(ValueError, match="cut-off"):
        gospa(x, m, x, m, 0.0, 2)
    with pytest.raises(ValueError, match="mask"):
        ospa(x, np.ones(3, bool), x, m, 1.0, 2)
    with pytest.raises(ValueError, match="dimension"):
        gospa(x, m, np.zeros((2, 3)), m, 1.0, 2)


def test_against_stonesoup():
    rng = np.random.default_rng(3)
    stamp = datetime.datetime(2020, 1, 1)

    def states(points):
        return [State(pt.reshape(-1, 1), timestamp=stamp) for pt in points]

    for _ in range(30):
        c, p = rng.choice([0.7, 2.0]), rng.choice([1, 2])
        X, xm = padded(rng, 6, rng.integers(1, 7))
        Y, ym = padded(rng, 6, rng.integers(1, 7))
        truth, est = states(X[xm]), states(Y[ym])
        ref = GOSPAMetric(c=c, p=p).compute_gospa_metric(est, truth)[0].value
        r = gospa(X, xm, Y, ym, c, p)
        for name in ("distance", "localisation", "missed", "false"):
            assert getattr(r, name) == pytest.approx(ref[name], rel=1e-10, abs=1e-12), name
        ref_ospa = OSPAMetric(c=c, p=p).compute_OSPA_distance(est, truth).value
        ours = ospa(X, xm, Y, ym, c, p).distance
        if p == 1:
            assert ours == pytest.approx(ref_ospa, rel=1e-10, abs=1e-12)
        else:
            # Stone Soup's OSPAMetric (1.9) assigns on min(d, c) rather than
            # min(d, c)^p, which for p > 1 can miss the optimum (see the brute
            # force test above): it may only be larger
            assert ours <= ref_ospa + 1e-12
