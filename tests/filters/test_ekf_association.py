import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.association import NEW, REJECT
from jaxslam.filters.ekf_association import AssociationConfig, labels_from_assignment, landmark_bookkeeping, map_predictions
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
    labels, overflow = labels_from_assignment(jnp.array([2, NEW, REJECT, NEW, NEW, 0]), active)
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


# --- EKF-SLAM with unknown association, end to end ---------------------------------

import dataclasses  # noqa: E402

import jax  # noqa: E402

from jaxslam import mc  # noqa: E402
from jaxslam.analysis import association_accuracy  # noqa: E402
from jaxslam.filters import ekf  # noqa: E402
from jaxslam.filters.registry import make_filter  # noqa: E402
from jaxslam.sim import get_scenario, simulate  # noqa: E402
from jaxslam.types import Gaussian, Observations  # noqa: E402
from compiled import run_jit  # noqa: E402


def _bench_run(steps=150, **scenario_changes):
    scenario = dataclasses.replace(get_scenario("bench", steps=steps), **scenario_changes)
    data = simulate(scenario, 1, jax.random.PRNGKey(3))
    obs = Observations(jnp.asarray(data.z[0]), jnp.asarray(data.valid[0]), jnp.asarray(data.label[0], dtype=jnp.int32))
    return scenario, data, obs


def _creators(labels, created, truth, valid):
    """The true landmark of each filter slot (from the observation that created it)."""
    out = {}
    for t in range(labels.shape[0]):
        for k in range(labels.shape[1]):
            if valid[t, k] and created[t, k]:
                out[int(labels[t, k])] = int(truth[t, k])
    return out


@pytest.mark.parametrize("method", ["nn", "jcbb"])
def test_clean_data_and_generous_gates_recover_the_true_labels(method):
    scenario, data, obs = _bench_run(sigma_r=0.02, sigma_b=0.002)
    capacity = 2 * len(scenario.landmarks)
    acfg = AssociationConfig(method=method, gate_accept=30.0, gate_new=200.0, jcbb_confidence=1 - 1e-9)
    filt, params = make_filter("ekf", scenario.motion, scenario.sensor, capacity, scenario.dt, scenario.control_cov, scenario.meas_cov, association=acfg)
    _, out = run_jit(filt, params, Gaussian(jnp.asarray(data.initial_pose[0]), jnp.zeros((3, 3))), jnp.asarray(data.controls[0]), obs, None)
    labels, created, valid, truth = (np.asarray(a) for a in (out.association.labels, out.association.created, data.valid[0], data.label[0]))
    creator = _creators(labels, created, truth, valid)
    assert len(creator) == len(set(creator.values())) == len(np.unique(truth[valid]))  # one slot per true landmark
    mapped = np.array([[creator.get(int(s), -99) for s in row] for row in labels])
    np.testing.assert_array_equal(mapped[valid], truth[valid])
    right, total, mispaired, *_ = association_accuracy(truth, valid, labels, created, len(scenario.landmarks), capacity)
    assert int(right.sum()) == int(total.sum()) == int(valid.sum()) and int(mispaired.sum()) == 0


def test_unknown_association_with_right_labels_equals_known_association():
    """When the assignment is right, the filter is the known-association EKF with its slots renamed."""
    scenario, data, obs = _bench_run(steps=80, sigma_r=0.02, sigma_b=0.002)
    L = len(scenario.landmarks)
    prior = Gaussian(jnp.asarray(data.initial_pose[0]), jnp.zeros((3, 3)))
    known = make_filter("ekf", scenario.motion, scenario.sensor, L, scenario.dt, scenario.control_cov, scenario.meas_cov)
    nn = make_filter("ekf", scenario.motion, scenario.sensor, L, scenario.dt, scenario.control_cov, scenario.meas_cov, association=AssociationConfig(gate_accept=30.0, gate_new=200.0))
    _, out_known = run_jit(*known, prior, jnp.asarray(data.controls[0]), obs, None)
    _, out_nn = run_jit(*nn, prior, jnp.asarray(data.controls[0]), obs, None)
    np.testing.assert_allclose(out_nn.core.pose_mean, out_known.core.pose_mean, atol=1e-9)
    np.testing.assert_allclose(out_nn.core.pose_cov, out_known.core.pose_cov, atol=1e-9)
    np.testing.assert_allclose(out_nn.innovation.nis, out_known.innovation.nis, atol=1e-7)


def test_association_accuracy_counts_first_sightings_mispairings_and_clutter():
    # slots: 0 created from landmark 4, 1 from clutter
    truth = np.array([[4, -1, 2], [4, 2, -1], [4, 2, -1]])
    valid = np.ones((3, 3), bool)
    labels = np.array([[0, 1, -1], [0, 0, -1], [0, 1, 2]])
    created = np.array([[True, True, False], [False, False, False], [False, False, True]])
    counts = association_accuracy(truth, valid, labels, created, 5, 4)
    right, total, mispaired = counts.right, counts.observations, counts.mispaired
    # step 0: new 4 right, clutter made a landmark wrong, 2 ignored wrong;
    # step 1: 4 right, 2 paired with 4's slot wrong, clutter ignored right;
    # step 2: 4 right, 2 paired with the clutter slot wrong, clutter as new wrong
    np.testing.assert_array_equal(right, [1, 2, 1])
    np.testing.assert_array_equal(total, [3, 3, 3])
    np.testing.assert_array_equal(mispaired, [0, 1, 1])
    np.testing.assert_array_equal(counts.detections, [2, 2, 2])
    np.testing.assert_array_equal(counts.detections_right, [1, 1, 1])
    np.testing.assert_array_equal(counts.clutter, [1, 1, 1])
    np.testing.assert_array_equal(counts.clutter_paired, [0, 0, 0])  # step 2's clutter made a landmark: not a pairing


def test_landmarks_not_reobserved_are_deleted_and_their_slots_freed():
    scenario, data, obs = _bench_run(steps=60)
    L = len(scenario.landmarks)
    # the scan at step 10 sees a clutter point far from every landmark; it is never seen again
    z = np.asarray(obs.z).copy()
    valid = np.asarray(obs.valid).copy()
    slot = int(np.argmin(valid[10]))
    z[10, slot], valid[10, slot] = (3.0, 0.0), True
    obs = Observations(jnp.asarray(z), jnp.asarray(valid), obs.label)
    acfg = AssociationConfig(confirm_after=2)
    config = ekf.EKFConfig(scenario.motion, scenario.sensor, 2 * L, scenario.dt, association=acfg)
    params = ekf.EKFParams(jnp.asarray(scenario.control_cov), jnp.asarray(scenario.meas_cov))
    prior = Gaussian(jnp.asarray(data.initial_pose[0]), jnp.zeros((3, 3)))
    _, out = run_jit(ekf.build(config), params, prior, jnp.asarray(data.controls[0]), obs)
    created = np.asarray(out.association.created)
    ghost = int(np.asarray(out.association.labels)[10, slot])
    assert created[10, slot] and ghost >= 0
    assert bool(out.landmarks.active[10, ghost]) and not bool(out.landmarks.active[11, ghost])  # tentative, missed at the next scan
    np.testing.assert_array_equal(np.asarray(out.landmarks.means)[11, ghost], 0.0)
    np.testing.assert_array_equal(np.asarray(out.landmarks.covs)[11, ghost], 0.0)
    # the real landmarks survive: every active slot at the end was matched more than once
    assert int(np.asarray(out.landmarks.active)[-1].sum()) == len(np.unique(np.asarray(data.label[0])[np.asarray(data.valid[0])]))


def test_summary_reports_association_accuracy_and_created_landmarks():
    scenario = get_scenario("bench", steps=100)
    filt, params = make_filter("fej", scenario.motion, scenario.sensor, 40, scenario.dt, scenario.control_cov, scenario.meas_cov, association="jcbb")
    result = mc.run_monte_carlo(filt, params, mc.scenario_source(scenario, jax.random.PRNGKey(0)), 2, initial_cov=scenario.initial_cov, progress=False, num_landmarks=40)
    s = mc.summarize(result, filter_name="fej", scenario="bench", wall_s=0.0)
    assert 0.8 < s["association_accuracy"] <= 1.0 and s["association_mispaired"] < 0.05
    assert s["association_accuracy_detections"] == s["association_accuracy"] and s["clutter_paired"] == 0.0  # no clutter in bench
    assert s["landmarks_created"] >= 1 and s["association_truncated_scans"] == 0
    assert "anees_map_final" not in s  # slots are not the true landmarks' indices


def test_bad_association_requests_are_clear_errors():
    scenario = get_scenario("bench", steps=10)
    with pytest.raises(ValueError, match="'association' does not apply to ideal"):
        make_filter("ideal", scenario.motion, scenario.sensor, 20, scenario.dt, scenario.control_cov, scenario.meas_cov, association="nn")
    with pytest.raises(ValueError, match="association for ekf must be one of known, nn, jcbb"):
        make_filter("ekf", scenario.motion, scenario.sensor, 20, scenario.dt, scenario.control_cov, scenario.meas_cov, association="greedy")


def test_innovation_blocks_and_lazy_vehicle_rows_equal_the_full_products():
    from jaxslam.filters.ekf_association import innovation_blocks

    rng = np.random.default_rng(1)
    L, d = 5, 3
    n = d + 2 * L
    mean = jnp.array(np.concatenate([[0.5, -0.2, 0.3], rng.uniform(-6, 6, 2 * L)]))
    a = rng.normal(size=(n, n))
    cov = a @ a.T / n
    rows = rng.normal(size=(d, n))
    rows[:, :d] = rows[:, :d] @ rows[:, :d].T  # a symmetric vehicle block
    full = cov.copy()
    full[:d], full[:, :d] = rows, rows.T
    active = jnp.array([True, False, True, True, True])
    sensor = RangeBearing()
    zhat, c = map_predictions(mean, jnp.array(full), active, sensor, d, L)
    zhat_lazy, c_lazy = map_predictions(mean, jnp.array(cov), active, sensor, d, L, vehicle_rows=jnp.array(rows))
    zhat_diag, c_diag = innovation_blocks(mean, jnp.array(cov), active, sensor, d, L, vehicle_rows=jnp.array(rows))
    np.testing.assert_allclose(zhat_lazy, zhat) and np.testing.assert_allclose(zhat_diag, zhat)
    np.testing.assert_allclose(c_lazy, c, atol=1e-12)
    np.testing.assert_allclose(c_diag, c[np.arange(L), np.arange(L)], atol=1e-12)
    index = jnp.array([3, 0, 4])
    zhat_sub, c_sub = map_predictions(mean, jnp.array(cov), active, sensor, d, L, vehicle_rows=jnp.array(rows), index=index)
    np.testing.assert_allclose(zhat_sub, zhat[index])
    np.testing.assert_allclose(c_sub, c[np.ix_(index, index)], atol=1e-12)


def test_jcbb_on_its_candidates_equals_jcbb_on_every_landmark():
    scenario, data, obs = _bench_run(steps=120)
    capacity = 2 * len(scenario.landmarks)
    prior = Gaussian(jnp.asarray(data.initial_pose[0]), jnp.zeros((3, 3)))
    outs = []
    for candidates in (capacity, 6):
        acfg = AssociationConfig(method="jcbb", jcbb_candidates=candidates)
        filt, params = make_filter("ekf", scenario.motion, scenario.sensor, capacity, scenario.dt, scenario.control_cov, scenario.meas_cov, association=acfg)
        outs.append(run_jit(filt, params, prior, jnp.asarray(data.controls[0]), obs, None)[1])
    every, few = outs
    assert not bool(np.any(every.association.truncated)) and not bool(np.any(few.association.truncated))
    np.testing.assert_array_equal(few.association.labels, every.association.labels)
    np.testing.assert_allclose(few.core.pose_mean, every.core.pose_mean, atol=1e-10)
