import numpy as np
import pytest
from scipy.linalg import orthogonal_procrustes
from scipy.spatial.transform import Rotation

from jaxslam.analysis import rigid_alignment


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _best_angle(p, q):
    """The least-squares rotation angle of centred pairs in closed form: atan2(sum a x b, sum a . b)."""
    a, b = p - p.mean(0), q - q.mean(0)
    return np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))


def test_recovers_a_known_rigid_motion_exactly():
    rng = np.random.default_rng(0)
    p = rng.uniform(-50, 50, (20, 2))
    rot, shift = _rot(2.4), np.array([103.0, -7.5])
    fit = rigid_alignment(p, p @ rot.T + shift)
    np.testing.assert_allclose(fit.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(fit.translation, shift, atol=1e-10)
    np.testing.assert_allclose(fit.aligned, p @ rot.T + shift, atol=1e-10)
    # two points determine the motion
    two = rigid_alignment(p[:2], p[:2] @ rot.T + shift)
    np.testing.assert_allclose(two.rotation, rot, atol=1e-12)


def test_noisy_fit_equals_scipy():
    rng = np.random.default_rng(1)
    p = rng.uniform(-10, 10, (30, 2))
    q = p @ _rot(-0.7).T + np.array([3.0, 4.0]) + rng.normal(0, 0.3, p.shape)
    fit = rigid_alignment(p, q)
    a, b = p - p.mean(0), q - q.mean(0)
    omega, _ = orthogonal_procrustes(a, b)  # a @ omega ~ b over all orthogonal matrices
    np.testing.assert_allclose(fit.rotation, omega.T, atol=1e-12)
    rotation_3d, _ = Rotation.align_vectors(np.c_[b, np.zeros(30)], np.c_[a, np.zeros(30)])
    np.testing.assert_allclose(fit.rotation, rotation_3d.as_matrix()[:2, :2], atol=1e-10)
    np.testing.assert_allclose(fit.rotation, _rot(_best_angle(p, q)), atol=1e-12)
    np.testing.assert_allclose(fit.translation, q.mean(0) - fit.rotation @ p.mean(0), atol=1e-12)


def test_mirrored_reference_gets_the_best_rotation_not_a_reflection():
    rng = np.random.default_rng(2)
    p = rng.uniform(-10, 10, (25, 2))
    q = p * np.array([1.0, -1.0]) + rng.normal(0, 0.1, p.shape)
    fit = rigid_alignment(p, q)
    omega, _ = orthogonal_procrustes(p - p.mean(0), q - q.mean(0))
    assert np.linalg.det(omega) < 0  # the unconstrained optimum is a reflection
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(fit.rotation, _rot(_best_angle(p, q)), atol=1e-12)
    cost = lambda r: np.sum((p @ r.T + fit.translation - q) ** 2)  # noqa: E731
    assert all(cost(fit.rotation) <= cost(_rot(t)) + 1e-9 for t in np.linspace(-np.pi, np.pi, 721))


def test_weights_repeat_or_drop_pairs():
    rng = np.random.default_rng(3)
    p = rng.uniform(-10, 10, (8, 2))
    q = p @ _rot(0.3).T + rng.normal(0, 0.5, p.shape)
    counts = np.array([1, 2, 3, 1, 1, 4, 2, 1])
    weighted = rigid_alignment(p, q, counts)
    repeated = rigid_alignment(np.repeat(p, counts, 0), np.repeat(q, counts, 0))
    np.testing.assert_allclose(weighted.rotation, repeated.rotation, atol=1e-12)
    np.testing.assert_allclose(weighted.translation, repeated.translation, atol=1e-12)
    mask = np.array([1, 1, 0, 1, 0, 1, 1, 1], float)
    masked = rigid_alignment(p, q, mask)
    kept = rigid_alignment(p[mask > 0], q[mask > 0])
    np.testing.assert_allclose(masked.rotation, kept.rotation, atol=1e-12)
    np.testing.assert_allclose(masked.aligned, p @ kept.rotation.T + kept.translation, atol=1e-12)


def test_degenerate_inputs_are_value_errors():
    p = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, -1.0]])
    with pytest.raises(ValueError, match="at least 2 pairs"):
        rigid_alignment(p[:1], p[:1])
    with pytest.raises(ValueError, match="at least 2 pairs"):
        rigid_alignment(p, p, [0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="NaN"):
        rigid_alignment(np.where(p == 3.0, np.nan, p), p)
    with pytest.raises(ValueError, match="NaN"):
        rigid_alignment(p, np.where(p == 3.0, np.inf, p))
    with pytest.raises(ValueError, match="one shape"):
        rigid_alignment(p, p[:2])
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        rigid_alignment(p[:, :1], p[:, :1])
    with pytest.raises(ValueError, match="weights"):
        rigid_alignment(p, p, [1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="undetermined"):
        rigid_alignment(np.full((4, 2), 0.1), p[[0, 1, 2, 0]])
