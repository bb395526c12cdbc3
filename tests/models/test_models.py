import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.models import (
    Ackermann,
    Bicycle,
    ConstantVelocity,
    RandomWalk,
    RangeBearing,
    RelativePosition,
    Unicycle,
    clutter_intensity,
    detection_probability,
    make_motion_model,
    make_sensor_model,
    sample_clutter,
)


def central_difference(f, x, eps=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * eps))
    return np.stack(cols, axis=-1)


MOTION = [
    (Unicycle(exact=True), [1.0, 2.0, 0.3], [2.0, 0.4]),
    (Unicycle(exact=False), [1.0, 2.0, 0.3], [2.0, 0.4]),
    (Bicycle(wheelbase=4.0), [1.0, 2.0, 0.3], [3.0, 0.2]),
    (Ackermann(wheelbase=2.83, encoder_offset=0.76), [1.0, 2.0, 0.3], [3.0, 0.2]),
    (ConstantVelocity(), [1.0, 2.0, 0.3, 1.5, 0.1], [0.01, -0.02]),
    (RandomWalk(), [1.0, 2.0, 0.3], [0.1, -0.2, 0.05]),
]


@pytest.mark.parametrize("model,x,u", MOTION, ids=lambda m: type(m).__name__ if not isinstance(m, list) else "")
def test_motion_jacobians_equal_finite_differences(model, x, u):
    x, u, dt = jnp.array(x), jnp.array(u), 0.1
    f, g = model.jacobians(x, u, dt)
    np.testing.assert_allclose(f, central_difference(lambda v: model(jnp.array(v), u, dt), x), atol=1e-7)
    np.testing.assert_allclose(g, central_difference(lambda v: model(x, jnp.array(v), dt), u), atol=1e-7)
    assert f.shape == (model.dim, model.dim) and g.shape == (model.dim, model.control_dim)


def test_exact_unicycle_matches_arc_formula_and_is_safe_at_zero_turn_rate():
    x = jnp.array([1.0, -2.0, 0.7])
    v, w, dt = 1.3, 0.25, 0.5
    got = Unicycle()(x, jnp.array([v, w]), dt)
    th = x[2]
    want = [x[0] + v / w * (np.sin(th + w * dt) - np.sin(th)), x[1] - v / w * (np.cos(th + w * dt) - np.cos(th)), th + w * dt]
    np.testing.assert_allclose(got, want, rtol=1e-12)

    def moved(w):
        return Unicycle()(x, jnp.stack([jnp.asarray(v), w]), dt)

    at_zero = moved(jnp.asarray(0.0))
    np.testing.assert_allclose(at_zero, Unicycle(exact=False)(x, jnp.array([v, 0.0]), dt), rtol=1e-12)
    jac = jax.jacfwd(moved)(jnp.asarray(0.0))
    grad = jax.grad(lambda w: jnp.sum(moved(w)))(jnp.asarray(0.0))
    assert np.all(np.isfinite(jac)) and np.isfinite(grad)
    np.testing.assert_allclose(jac, central_difference(lambda w: moved(jnp.asarray(w[0])), [0.0])[:, 0], atol=1e-7)
    f, g = Unicycle().jacobians(x, jnp.array([v, 0.0]), dt)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(g))


def test_bicycle_is_baileys_model():
    x = jnp.array([0.0, 0.0, 0.1])
    got = Bicycle(wheelbase=4.0)(x, jnp.array([3.0, 0.2]), 0.025)
    want = [3 * 0.025 * np.cos(0.3), 3 * 0.025 * np.sin(0.3), 0.1 + 3 * 0.025 * np.sin(0.2) / 4.0]
    np.testing.assert_allclose(got, want, rtol=1e-12)


SENSORS = [
    RangeBearing(),
    RangeBearing(offset=(3.78, 0.5), max_range=30.0),
    RelativePosition(frame="robot"),
    RelativePosition(frame="world"),
]


@pytest.mark.parametrize("sensor", SENSORS, ids=lambda s: f"{type(s).__name__}")
@pytest.mark.parametrize("dim", [3, 5])
def test_sensor_jacobians_and_inverse(sensor, dim):
    pose = jnp.array([1.0, 2.0, 0.4, 0.3, 0.1][:dim])
    m = jnp.array([6.0, -1.0])
    z = sensor.h(pose, m)
    np.testing.assert_allclose(sensor.inverse(pose, z), m, atol=1e-12)
    hx, hm = sensor.jacobians(pose, m)
    np.testing.assert_allclose(hx, central_difference(lambda p: sensor.h(jnp.array(p), m), pose), atol=1e-7)
    np.testing.assert_allclose(hm, central_difference(lambda q: sensor.h(pose, jnp.array(q)), m), atol=1e-7)
    gx, gz = sensor.inverse_jacobians(pose, z)
    np.testing.assert_allclose(gx, central_difference(lambda p: sensor.inverse(jnp.array(p), z), pose), atol=1e-7)
    np.testing.assert_allclose(gz, central_difference(lambda q: sensor.inverse(pose, jnp.array(q)), z), atol=1e-7)


def test_range_bearing_values_field_of_view_and_residual_wrap():
    s = RangeBearing(min_range=0.5, max_range=5.0, fov_half_angle=np.pi / 2)
    pose = jnp.array([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(s.h(pose, jnp.array([0.0, 3.0])), [3.0, 0.0], atol=1e-12)
    assert bool(s.in_view(pose, jnp.array([1.0, 3.0])))
    assert not bool(s.in_view(pose, jnp.array([0.0, -3.0])))  # behind
    assert not bool(s.in_view(pose, jnp.array([0.0, 6.0])))  # too far
    assert not bool(s.in_view(pose, jnp.array([0.0, 0.2])))  # too close
    np.testing.assert_allclose(s.residual(jnp.array([1.0, 3.1]), jnp.array([1.0, -3.1])), [0.0, 6.2 - 2 * np.pi], atol=1e-12)


def test_range_bearing_is_safe_at_zero_range():
    s = RangeBearing()
    pose = jnp.array([1.0, 1.0, 0.0])
    val, grad = jax.value_and_grad(lambda m: jnp.sum(s.h(pose, m)))(jnp.array([1.0, 1.0]))
    assert np.all(np.isfinite(val)) and np.all(np.isfinite(grad))
    assert np.all(np.isfinite(s.jacobians(pose, jnp.array([1.0, 1.0]))[0]))


def test_detection_probability_and_clutter():
    s = RangeBearing(max_range=10.0, fov_half_angle=np.pi / 2)
    pose = jnp.zeros(3)
    assert float(detection_probability(s, pose, jnp.array([5.0, 0.0]), 0.8)) == pytest.approx(0.8)
    assert float(detection_probability(s, pose, jnp.array([-5.0, 0.0]), 0.8)) == 0.0
    assert clutter_intensity(s, 5.0) == pytest.approx(5.0 / (10.0 * np.pi))
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    z, valid = jax.vmap(lambda k: sample_clutter(k, s, 3.0, 20))(keys)
    counts = np.asarray(valid.sum(-1))
    assert abs(counts.mean() - 3.0) < 5 * np.sqrt(3.0 / 4000)
    assert abs(counts.var() - 3.0) < 0.3  # Poisson: variance = mean
    pts = np.asarray(z)[np.asarray(valid)]
    assert pts[:, 0].min() >= 0.0 and pts[:, 0].max() <= 10.0 and np.abs(pts[:, 1]).max() <= np.pi / 2
    assert abs(pts[:, 0].mean() - 5.0) < 0.1


def test_model_registries_round_trip_and_reject_unknown():
    for m in [Unicycle(exact=False), Bicycle(wheelbase=3.0), Ackermann(2.83, 0.76), RandomWalk(), ConstantVelocity()]:
        d = m.to_dict()
        assert make_motion_model(d.pop("motion_model"), **d) == m
    for s in SENSORS:
        d = s.to_dict()
        assert make_sensor_model(d.pop("sensor_model"), **d) == s
    with pytest.raises(ValueError, match="unknown motion model"):
        make_motion_model("hovercraft")
    with pytest.raises(ValueError, match="takes"):
        make_motion_model("bicycle", wheelbase=2.0, mass=3.0)
    with pytest.raises(ValueError, match="unknown sensor model"):
        make_sensor_model("sonar")
