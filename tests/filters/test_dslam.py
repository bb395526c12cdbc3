"""D-SLAM: the recast scan, the relative map and its frame, covariance intersection, the exactly
sparse information matrix, the NumPy reference, the relinearisation of kept scans, consistency,
and the input checks.

One small hand-made scenario (8 features in a zig-zag row, 20 steps past them with a 5.5 m
forward-looking sensor, so that each scan sees a sliding window of 2-3 features: features 6 m
apart are never seen together) is filtered once per run, three runs; most tests read that result.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxslam.baselines import numpy_dslam
from jaxslam.filters import dslam
from jaxslam.filters import dslam_geometry as geo
from jaxslam.filters.base import run
from jaxslam.models import RangeBearing, RelativePosition, Unicycle
from jaxslam.types import Gaussian, MapEstimate, Observations, Scenario, SimData, Truth

RUNS = 3


LANDMARKS = np.stack([2.0 * np.arange(8), np.where(np.arange(8) % 2 == 0, 1.0, -1.0)], 1)
"""8 features at x = 0, 2, ..., 14 m, y = +1, -1, +1, ... [m]."""
SENSOR = RangeBearing(max_range=5.5, fov_half_angle=0.5 * math.pi)
STEPS, DT, SPEED, SLOTS = 20, 0.5, 1.5, 3
NOISE = {"sigma_v": 0.05, "sigma_w": math.radians(1.0), "sigma_r": 0.05, "sigma_b": math.radians(1.0)}


def zigzag_data(runs: int, seed: int) -> SimData:
    """The robot drives along y = 0 at 1.5 m/s from (-1, 0, 0), dt = 0.5 s, past the features, seen
    to 5.5 m over +-90 deg, nearest first in K = 3 slots (every visible feature fits); the controls
    and the measurements carry Gaussian noise (NOISE). Plain NumPy."""
    rng = np.random.default_rng(seed)
    x0 = np.array([-1.0, 0.0, 0.0])
    truth = x0 + np.stack([SPEED * DT * np.arange(1, STEPS + 1), np.zeros(STEPS), np.zeros(STEPS)], 1)
    d = LANDMARKS[None] - truth[:, None, :2]
    r, b = np.linalg.norm(d, axis=-1), np.arctan2(d[..., 1], d[..., 0])
    seen = (r <= SENSOR.max_range) & (np.abs(b) <= SENSOR.fov_half_angle)
    order = np.argsort(np.where(seen, r, np.inf), axis=1)[:, :SLOTS]
    valid = np.take_along_axis(seen, order, 1)
    assert seen.sum(1).max() <= SLOTS
    z = np.stack([np.take_along_axis(r, order, 1), np.take_along_axis(b, order, 1)], -1)
    z = z[None] + rng.normal(size=(runs,) + z.shape) * [NOISE["sigma_r"], NOISE["sigma_b"]]
    controls = np.array([SPEED, 0.0]) + rng.normal(size=(runs, STEPS, 2)) * [NOISE["sigma_v"], NOISE["sigma_w"]]
    rep = lambda a: np.broadcast_to(a, (runs,) + a.shape).copy()  # noqa: E731
    return SimData(controls, np.where(valid[..., None], z, 0.0), rep(valid), rep(np.where(valid, order, -1).astype(np.int32)), rep(x0), rep(truth), rep(LANDMARKS), DT)


def _observations(data, r=None):
    pick = (lambda a: a) if r is None else (lambda a: a[r])
    return Observations(jnp.asarray(pick(data.z)), jnp.asarray(pick(data.valid)), jnp.asarray(pick(data.label), dtype=jnp.int32))


@pytest.fixture(scope="module")
def study():
    """The scenario, its data (RUNS runs), the map-frame filter and params, and its runs (final
    states and outputs stacked over the runs)."""
    data = zigzag_data(RUNS, seed=3)
    s = Scenario("zigzag", Unicycle(exact=True), SENSOR, LANDMARKS, data.controls[0], data.truth_pose[0], data.initial_pose[0], np.zeros((3, 3)), DT, max_obs=SLOTS, **NOISE)
    config = dslam.DSLAMConfig(s.motion, s.sensor, len(s.landmarks), s.dt, frame="map")
    filt, params = dslam.build(config), dslam.DSLAMParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))

    def one(x0, controls, obs):
        return run(filt, params, Gaussian(x0, jnp.asarray(s.initial_cov)), controls, obs)

    compiled = jax.jit(one)  # one program for the runs, called in turn (cheaper to compile than its vmap)
    runs = [compiled(jnp.asarray(data.initial_pose[r]), jnp.asarray(data.controls[r]), _observations(data, r)) for r in range(RUNS)]
    final, out = jax.tree.map(lambda *a: jnp.stack(a), *runs)
    return s, data, config, params, final, out


def _run(tree, r):
    return jax.tree.map(lambda a: a[r], tree)


def _truth_in_map_frame(data, r, anchors):
    """The true poses (T, 3) and landmarks (L, 2) of run r in the map frame of anchors (f1, f2)."""
    true = data.landmarks[r]
    frame = np.asarray(geo.frame_of(true[anchors[0]], true[anchors[1]]))
    pose = data.truth_pose[r]
    return np.concatenate([np.asarray(geo.points_to_frame(frame, pose[:, :2])), (pose[:, 2] - frame[2])[:, None]], 1), np.asarray(geo.points_to_frame(frame, true))


# -- the information matrix -------------------------------------------------------------------


def test_information_pattern_is_the_co_observation_graph(study):
    s, data, config, params, final, out = study
    for r in range(RUNS):
        state = _run(final, r)
        anchors = [int(a) for a in state.anchors]
        estimated = np.asarray(dslam.entry_mask(state.active, state.anchors)).reshape(-1)
        linked = np.eye(len(s.landmarks), dtype=bool)
        for labels, valid in zip(data.label[r], data.valid[r]):
            seen = labels[valid]
            if len(seen) >= 2:  # every scan of this run has two mapped features once the frame exists
                linked[np.ix_(seen, seen)] = True
        expected = np.kron(linked, np.ones((2, 2), bool)) & estimated[:, None] & estimated[None, :]
        y = np.asarray(state.info_matrix)
        found = np.abs(y) > dslam.SPARSITY_THRESHOLD * np.abs(np.diag(y)).max()
        np.testing.assert_array_equal(found, expected)
        assert not linked[0, 3] and not linked.all()  # features 6 m apart are never seen together
        assert int(out.sparsity.nonzeros[r, -1]) == expected.sum()
        assert int(out.sparsity.entries[r, -1]) == (2 * int(state.active.sum()) - 3) ** 2 == estimated.sum() ** 2
        assert anchors == [0, 1] and bool(state.active.all())


def test_sparsity_grows_with_the_map(study):
    *_, out = study
    entries = np.asarray(out.sparsity.entries[0])
    assert entries[0] == 9 and np.all(np.diff(entries) >= 0) and entries[-1] == 13**2  # 3 features first, 8 at the end


# -- the recast scan --------------------------------------------------------------------------


FEATURES = np.array([[2.0, 1.0], [4.0, -1.5], [3.0, 3.0]])


def _scan(pose, sensor=RangeBearing()):
    """Exact measurements (3, 2) of FEATURES from pose (3,)."""
    d = FEATURES - np.asarray(pose[:2]) - np.array([[np.cos(pose[2]), -np.sin(pose[2])], [np.sin(pose[2]), np.cos(pose[2])]]) @ np.asarray(getattr(sensor, "offset", (0.0, 0.0)))
    return np.stack([np.linalg.norm(d, axis=1), (np.arctan2(d[:, 1], d[:, 0]) - pose[2] + np.pi) % (2 * np.pi) - np.pi], 1)


def test_z_map_does_not_depend_on_the_robot_pose():
    sensor, valid = RangeBearing(), jnp.ones(3, bool)
    rows = np.asarray(geo.map_rows(valid))
    recast = jax.jit(lambda z: geo.recast_scan(sensor, z, valid, jnp.eye(2))[0])
    z_a, z_b = np.asarray(recast(_scan([0.0, 0.0, 0.1]))), np.asarray(recast(_scan([1.0, -0.7, -0.6])))
    np.testing.assert_allclose(z_a[rows], z_b[rows], atol=1e-12)
    assert rows.sum() == 2 * 3 - 3
    assert np.abs(z_a[~rows] - z_b[~rows]).min() > 0.1  # z_rob does depend on it
    # the z_map entries are the distances and angles among the true features
    v12, v13 = FEATURES[1] - FEATURES[0], FEATURES[2] - FEATURES[0]
    angle = np.arctan2(v13[1], v13[0]) - np.arctan2(v12[1], v12[0])
    np.testing.assert_allclose(z_a[rows], [np.linalg.norm(v12), angle, np.linalg.norm(v13)], rtol=1e-12)
    # z_rob with the two reference features gives the pose back
    pose = geo.robot_from_recast(jnp.stack([z_a[0, 0], z_a[0, 1], z_a[1, 0]]), FEATURES[0], FEATURES[1])
    np.testing.assert_allclose(np.asarray(pose), [0.0, 0.0, 0.1], atol=1e-12)


def test_recast_covariance_is_the_jacobian_propagation():
    sensor = RangeBearing(offset=(0.3, -0.1))
    z = _scan([0.2, -0.4, 0.3], sensor)
    meas_cov = np.array([[0.01, 0.002], [0.002, 0.0004]])
    recast_scan = jax.jit(lambda zz, valid: geo.recast_scan(sensor, zz, valid, meas_cov))
    z_new, cov = recast_scan(z, jnp.ones(3, bool))
    recast = jax.jit(lambda zz: geo.recast(geo.scan_points(sensor, zz)).reshape(-1))
    eps = 1e-6
    jac = np.stack([(np.asarray(recast(z + eps * e.reshape(3, 2))) - np.asarray(recast(z - eps * e.reshape(3, 2)))) / (2 * eps) for e in np.eye(6)], 1)
    np.testing.assert_allclose(np.asarray(cov), jac @ np.kron(np.eye(3), meas_cov) @ jac.T, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.asarray(z_new).reshape(-1), np.asarray(recast(z)), atol=1e-12)
    # an invalid slot has no rows or columns, and the others are unchanged
    _, part = recast_scan(z, jnp.array([True, True, False]))
    np.testing.assert_allclose(np.asarray(part)[:4, :4], np.asarray(cov)[:4, :4], atol=1e-15)
    assert not np.asarray(part)[4:].any() and not np.asarray(part)[:, 4:].any()


# -- the relative map and the common frame ------------------------------------------------------


def test_relative_and_absolute_maps_invert_each_other():
    rng = np.random.default_rng(0)
    points = rng.uniform(-10, 10, (6, 2))
    first, second = 4, 1
    rel = geo.relative_from_absolute(points, first, second)
    local = np.asarray(geo.points_to_frame(geo.frame_of(points[first], points[second]), points))
    np.testing.assert_allclose(np.asarray(geo.absolute_from_relative(rel)), local, atol=1e-12)
    np.testing.assert_allclose(local[first], 0.0, atol=1e-12)
    assert abs(local[second, 1]) < 1e-12 and local[second, 0] > 0
    assert np.asarray(rel)[first].tolist() == [0.0, 0.0] and np.asarray(rel)[second, 0] == 0.0
    np.testing.assert_allclose(np.asarray(geo.relative_from_absolute(local, first, second)), np.asarray(rel), atol=1e-12)
    # distances and angles are those of the points
    np.testing.assert_allclose(np.asarray(rel)[:, 1], np.linalg.norm(points - points[first], axis=1), atol=1e-12)
    frame = np.array([3.0, -2.0, 2.5])
    np.testing.assert_allclose(np.asarray(geo.points_to_frame(frame, geo.points_from_frame(frame, points))), points, atol=1e-12)


def test_an_ekf_map_in_the_common_frame():
    rng = np.random.default_rng(1)
    means = rng.uniform(-10, 10, (5, 2))
    a = rng.normal(size=(10, 10))
    joint = a @ a.T * 0.01 + 0.01 * np.eye(10)
    estimate = MapEstimate(jnp.asarray(means), None, jnp.ones(5, bool), jnp.asarray(joint))
    moved = jax.jit(geo.common_frame_map, static_argnums=(1, 2))(estimate, 2, 0)
    m = np.asarray(moved.means)
    np.testing.assert_allclose(m[2], 0.0, atol=1e-12)
    assert abs(m[0, 1]) < 1e-12 and m[0, 0] > 0
    np.testing.assert_allclose(np.linalg.norm(m, axis=1), np.linalg.norm(means - means[2], axis=1), atol=1e-12)

    def transform(flat):
        pts = flat.reshape(5, 2)
        return np.asarray(geo.points_to_frame(geo.frame_of(pts[2], pts[0]), pts)).reshape(-1)

    eps, flat = 1e-6, means.reshape(-1)
    jac = np.stack([(transform(flat + eps * e) - transform(flat - eps * e)) / (2 * eps) for e in np.eye(10)], 1)
    np.testing.assert_allclose(np.asarray(moved.joint_cov), jac @ joint @ jac.T, rtol=1e-6, atol=1e-10)
    cov = np.asarray(moved.covs)
    assert np.abs(cov[2]).max() < 1e-12 and abs(cov[0, 1, 1]) < 1e-12 and cov[0, 0, 0] > 0
    with pytest.raises(ValueError, match="joint covariance"):
        geo.common_frame_map(estimate._replace(joint_cov=None), 2, 0)


# -- covariance intersection ------------------------------------------------------------------


def _spd(rng, n, scale):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + 0.3 * np.eye(n))


@pytest.mark.parametrize("criterion", dslam.CI_CRITERIA)
def test_covariance_intersection_is_consistent_and_minimises_its_criterion(criterion):
    rng = np.random.default_rng(7)
    cases = 20
    p1 = np.stack([_spd(rng, 3, 0.1) for _ in range(cases)])
    p2 = np.stack([_spd(rng, 3, 0.1) * rng.uniform(0.1, 10) for _ in range(cases)])
    x1, x2 = rng.normal(size=(cases, 3)), rng.normal(size=(cases, 3))
    fuse = jax.jit(jax.vmap(lambda a, pa, b, pb: dslam.covariance_intersection(a, pa, b, pb, criterion)))
    x, p, w = (np.asarray(v) for v in fuse(x1, p1, x2, p2))
    for i in range(cases):
        i1, i2 = np.linalg.inv(p1[i]), np.linalg.inv(p2[i])
        gain1, gain2 = p[i] @ (w[i] * i1), p[i] @ ((1 - w[i]) * i2)
        np.testing.assert_allclose(gain1 + gain2, np.eye(3), atol=1e-9)  # unbiased
        diff = x1[i] - x2[i]
        diff[2] = (diff[2] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(x[i], x2[i] + gain1 @ diff, atol=1e-9)
        # any correlation: the true covariance of the fused error never exceeds P
        l1, l2 = np.linalg.cholesky(p1[i]), np.linalg.cholesky(p2[i])
        for _ in range(10):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            cross = l1 @ (rng.uniform(0, 1) * q) @ l2.T  # |correlation| <= 1: a valid joint covariance
            true = gain1 @ p1[i] @ gain1.T + gain2 @ p2[i] @ gain2.T + gain1 @ cross @ gain2.T + gain2 @ cross.T @ gain1.T
            assert np.linalg.eigvalsh(p[i] - true).min() > -1e-9 * np.abs(p[i]).max()
        # the weight minimises the criterion over a grid of weights
        grid = np.linspace(0.0, 1.0, 401)
        fused = [np.linalg.inv(g * i1 + (1 - g) * i2) for g in grid]
        cost = [np.linalg.det(f) if criterion == "det" else np.trace(f) for f in fused]
        best = np.linalg.det(p[i]) if criterion == "det" else np.trace(p[i])
        assert best <= min(cost) * (1 + 1e-9)


def test_covariance_intersection_of_a_sample_is_conservative():
    """A small Monte-Carlo: two estimates with strongly correlated errors, fused; the sample
    covariance of the fused error lies within P (fused with det and with trace)."""
    rng = np.random.default_rng(4)
    p1, p2 = np.diag([0.04, 0.01, 0.002]), np.diag([0.01, 0.05, 0.004])
    common = rng.multivariate_normal(np.zeros(3), np.diag([0.008, 0.008, 0.0015]), 4000)
    e1 = common + rng.multivariate_normal(np.zeros(3), p1 - np.diag([0.008, 0.008, 0.0015]), 4000)
    e2 = common + rng.multivariate_normal(np.zeros(3), p2 - np.diag([0.008, 0.008, 0.0015]), 4000)
    for criterion in dslam.CI_CRITERIA:
        _, p, w = numpy_dslam.covariance_intersection(np.zeros(3), p1, np.zeros(3), p2, criterion)
        g1, g2 = p @ (w * np.linalg.inv(p1)), p @ ((1 - w) * np.linalg.inv(p2))
        fused = e1 @ g1.T + e2 @ g2.T
        assert np.linalg.eigvalsh(p - np.cov(fused.T)).min() > 0
        naive = np.linalg.inv(np.linalg.inv(p1) + np.linalg.inv(p2))  # the fusion that ignores the correlation
        assert np.linalg.eigvalsh(naive - np.cov((e1 @ (naive @ np.linalg.inv(p1)).T + e2 @ (naive @ np.linalg.inv(p2)).T).T)).min() < 0


# -- the filter -------------------------------------------------------------------------------


def test_equals_the_numpy_reference(study):
    s, data, config, params, final, out = study
    for r in range(2):
        ref = numpy_dslam.dslam(
            data.controls[r], data.z[r], data.valid[r], data.label[r], data.initial_pose[r], s.initial_cov, s.control_cov, s.meas_cov,
            motion=s.motion, sensor=s.sensor, num_landmarks=len(s.landmarks), dt=s.dt,
        )  # fmt: skip
        state = _run(final, r)
        assert ref.anchors == tuple(int(a) for a in state.anchors)
        np.testing.assert_array_equal(ref.active, np.asarray(state.active))
        np.testing.assert_allclose(np.asarray(out.core.pose_mean[r]), ref.pose_mean, atol=1e-8)
        np.testing.assert_allclose(np.asarray(out.core.pose_cov[r]), ref.pose_cov, atol=1e-10)
        np.testing.assert_allclose(np.asarray(state.rel), ref.rel, atol=1e-9)
        y = np.asarray(state.info_matrix)
        np.testing.assert_allclose(y, ref.info_matrix, atol=1e-8 * np.abs(y).max())
        np.testing.assert_allclose(np.asarray(state.info_vector), ref.info_vector, atol=1e-8 * np.abs(ref.info_vector).max())


def test_polar_coordinates_equal_the_numpy_reference_and_the_cartesian_map(study):
    """The paper's relative map (Eq. 7, coordinates="polar") equals the NumPy reference in polar
    coordinates, its information matrix has the same pattern with f2's distance (not its x)
    estimated, and on this short run without a loop its map agrees with the Cartesian filter's."""
    s, data, config, params, final, out = study
    r = 0
    polar = dslam.build(dataclasses.replace(config, coordinates="polar"))
    state, _ = jax.jit(lambda x0, c, obs: run(polar, params, Gaussian(x0, jnp.asarray(s.initial_cov)), c, obs))(
        jnp.asarray(data.initial_pose[r]), jnp.asarray(data.controls[r]), _observations(data, r)
    )
    ref = numpy_dslam.dslam(
        data.controls[r], data.z[r], data.valid[r], data.label[r], data.initial_pose[r], s.initial_cov, s.control_cov, s.meas_cov,
        motion=s.motion, sensor=s.sensor, num_landmarks=len(s.landmarks), dt=s.dt, coordinates="polar",
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(state.rel), ref.rel, atol=1e-9)
    y = np.asarray(state.info_matrix)
    np.testing.assert_allclose(y, ref.info_matrix, atol=1e-8 * np.abs(y).max())
    estimated = np.asarray(dslam.entry_mask(state.active, state.anchors, "polar"))
    assert not estimated[0].any() and estimated[1].tolist() == [False, True] and estimated[2:].all()
    assert np.asarray(dslam.entry_mask(state.active, state.anchors))[1].tolist() == [True, False]
    cartesian = dslam.absolute_map(_run(final, r), config, placed=False)
    np.testing.assert_allclose(np.asarray(dslam.absolute_map(state, polar.config, placed=False).means), np.asarray(cartesian.means), atol=0.05)


@pytest.fixture(scope="module")
def relinearised(study):
    """Run 0 filtered keeping every scan and relinearising the moved ones twice a step: (config, final state)."""
    s, data, config, params, final, out = study
    config = dataclasses.replace(config, scan_buffer=STEPS, relinearise_iterations=2, slots=SLOTS)
    filt = dslam.build(config)
    final, _ = jax.jit(lambda x0, c, obs: run(filt, params, Gaussian(x0, jnp.asarray(s.initial_cov)), c, obs))(
        jnp.asarray(data.initial_pose[0]), jnp.asarray(data.controls[0]), _observations(data, 0)
    )
    return config, final


def test_relinearisation_equals_the_numpy_reference_and_reaches_the_batch_optimum(study, relinearised):
    """Relinearising the kept scans: equal to the NumPy reference's relinearisation, the pattern of Y
    is still the co-observation graph (that of the filter without it), and the map is the batch
    least-squares optimum of all the scans' z_map: the last pass relinearised every scan at the
    mean it then recovered (a Gauss-Newton step of zero), a map the paper's filter, linearising
    each scan once, misses."""
    s, data, config, params, final, out = study
    config, state = relinearised
    ref = numpy_dslam.dslam(
        data.controls[0], data.z[0], data.valid[0], data.label[0], data.initial_pose[0], s.initial_cov, s.control_cov, s.meas_cov,
        motion=s.motion, sensor=s.sensor, num_landmarks=len(s.landmarks), dt=s.dt, scan_buffer=STEPS, relinearise_iterations=2,
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(state.rel), ref.rel, atol=1e-9)
    y = np.asarray(state.info_matrix)
    np.testing.assert_allclose(y, ref.info_matrix, atol=1e-8 * np.abs(y).max())
    np.testing.assert_allclose(np.asarray(state.info_vector), ref.info_vector, atol=1e-8 * np.abs(ref.info_vector).max())
    plain = _run(final, 0)
    pattern = lambda m: np.abs(m) > dslam.SPARSITY_THRESHOLD * np.abs(np.diag(m)).max()  # noqa: E731
    np.testing.assert_array_equal(pattern(y), pattern(np.asarray(plain.info_matrix)))
    assert int(state.scans.scans) == int(np.sum(data.valid[0].sum(1) >= 2)) and int(state.scans.relinearised) > 0
    kept = np.asarray(state.scans.valid)
    last_step = np.abs(np.asarray(state.rel)[np.asarray(state.scans.labels)] - np.asarray(state.scans.lin))[kept].max()
    assert last_step < 1e-9 < 1e-4 < np.abs(np.asarray(state.rel) - np.asarray(plain.rel)).max()


def test_a_scan_buffer_without_relinearisation_changes_nothing(study):
    """Scans kept but never relinearised (a threshold no feature moves by): the filter is the paper's
    (to rounding: the two are different compiled programs)."""
    s, data, config, params, final, out = study
    kept = dslam.build(dataclasses.replace(config, scan_buffer=8, relinearise_threshold=1e6, relinearise_iterations=1, slots=SLOTS))
    state, kept_out = jax.jit(lambda x0, c, obs: run(kept, params, Gaussian(x0, jnp.asarray(s.initial_cov)), c, obs))(
        jnp.asarray(data.initial_pose[1]), jnp.asarray(data.controls[1]), _observations(data, 1)
    )
    plain = _run(final, 1)
    for name in ("info_matrix", "info_vector", "rel", "chol"):
        np.testing.assert_allclose(np.asarray(getattr(state, name)), np.asarray(getattr(plain, name)), rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(np.asarray(kept_out.core.pose_mean), np.asarray(out.core.pose_mean[1]), atol=1e-8)
    np.testing.assert_allclose(np.asarray(kept_out.core.pose_cov), np.asarray(out.core.pose_cov[1]), atol=1e-10)
    assert int(state.scans.relinearised) == 0 and int(state.scans.scans) > 8  # the buffer filled up; the later scans are counted


def test_is_consistent_against_the_truth_in_the_map_frame(study):
    """Pose NEES in the map frame and the map's NEES in the common frame (2n - 3 dof), averaged
    over the runs, stay below their upper chi-square bounds: D-SLAM discards information, it
    must not invent it."""
    s, data, config, params, final, out = study
    pose_nees, map_nees, dof = [], [], []
    map_frame_nees = jax.jit(lambda state, truth, a, b: geo.common_frame_nees(dslam.absolute_map(state, config, placed=False, joint=True), truth, a, b))
    for r in range(RUNS):
        state = _run(final, r)
        pose, landmarks = _truth_in_map_frame(data, r, [int(a) for a in state.anchors])
        err = np.asarray(out.core.pose_mean[r]) - pose
        err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
        pose_nees.append(np.einsum("ti,ti->t", err, np.linalg.solve(np.asarray(out.core.pose_cov[r]), err[..., None])[..., 0]))
        nees, d = map_frame_nees(state, landmarks, *state.anchors)
        map_nees.append(float(nees))
        dof.append(int(d))
    assert dof[0] == 2 * 8 - 3
    assert np.mean(map_nees) < stats.chi2.ppf(0.99, RUNS * dof[0]) / RUNS
    mean_pose = np.mean(pose_nees, axis=0)
    assert np.mean(mean_pose <= stats.chi2.ppf(0.975, 3 * RUNS) / RUNS) > 0.9


def test_jit_equals_eager_and_the_truth_frame_places_the_map_frame(study):
    """Two steps without jit equal the jitted run's, and with frame="truth" their outputs are the
    map-frame outputs moved rigidly onto the true pose of the frame."""
    s, data, config, params, final, out = study
    r, steps = 1, 2
    placed = dslam.build(dataclasses.replace(config, frame="truth"))
    state = placed.init(params, Gaussian(jnp.asarray(data.initial_pose[r]), jnp.asarray(s.initial_cov)))
    truth = Truth(jnp.asarray(data.truth_pose[r, 0]), jnp.asarray(data.landmarks[r]))
    for t in range(steps):  # not jitted: every operation runs on its own
        state, step_out = placed.step(params, state, jnp.asarray(data.controls[r, t]), _run(_observations(data, r), t), None, truth)
    frame = geo.frame_of(data.landmarks[r, 0], data.landmarks[r, 1])
    np.testing.assert_allclose(np.asarray(state.frame), np.asarray(frame), atol=1e-12)
    mean, cov = geo.pose_from_frame(frame, out.core.pose_mean[r, steps - 1], out.core.pose_cov[r, steps - 1])
    np.testing.assert_allclose(np.asarray(step_out.core.pose_mean), np.asarray(mean), atol=1e-10)
    np.testing.assert_allclose(np.asarray(step_out.core.pose_cov), np.asarray(cov), atol=1e-8 * np.abs(np.asarray(cov)).max())
    np.testing.assert_array_equal(np.asarray(step_out.sparsity), np.asarray(out.sparsity)[:, r, steps - 1])
    world = placed.final_map(state)
    np.testing.assert_allclose(np.asarray(world.means)[:2], data.landmarks[r, :2], atol=0.3)


# -- inputs -----------------------------------------------------------------------------------


def test_bad_inputs_are_one_line_errors(study):
    s, data, config, params, final, out = study
    filt = dslam.build(config)
    prior = Gaussian(jnp.zeros(3), jnp.zeros((3, 3)))
    controls, obs = jnp.asarray(data.controls[0]), _observations(data, 0)
    cases = [
        (lambda: filt.check(params._replace(meas_cov=jnp.eye(3)), prior, controls, obs), "meas_cov must be 2x2"),
        (lambda: filt.check(params._replace(control_cov=-jnp.eye(2)), prior, controls, obs), "control_cov is not positive semi-definite"),
        (lambda: filt.check(params, prior, controls, jax.tree.map(lambda a: a[:, :1], obs)), "at least two features"),
        (lambda: dataclasses.replace(config, ci_criterion="max"), "ci_criterion must be one of"),
        (lambda: dataclasses.replace(config, frame="world"), "frame must be one of"),
        (lambda: dataclasses.replace(config, sensor=RelativePosition(frame="world")), "robot-frame"),
        (lambda: dataclasses.replace(config, num_landmarks=1), "at least 2"),
        (lambda: dataclasses.replace(config, scan_buffer=4), "give slots"),
        (lambda: dataclasses.replace(config, relinearise_threshold=-0.1), "relinearise_threshold must be a non-negative number"),
        (lambda: dslam.build(dataclasses.replace(config, scan_buffer=4, slots=5)).check(params, prior, controls, obs), "build it with slots=3"),
        (lambda: run(dslam.build(dataclasses.replace(config, frame="truth")), params, prior, controls, obs), "needs the true poses and landmarks"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message) as err:
            call()
        assert "\n" not in str(err.value)
