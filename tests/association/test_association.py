"""Association: gating, nearest neighbour and JCBB against plain NumPy references."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxslam.association import (
    BAILEY_GATE_AUGMENT,
    BAILEY_GATE_REJECT,
    NEW,
    REJECT,
    chi2_gate,
    difference_residual,
    innovation_covariances,
    jcbb,
    nearest_neighbour,
    pairwise_mahalanobis_sq,
    wrap_bearing_residual,
)

# ----------------------------------------------------------------------------
# plain-Python references


def np_difference(z, zhat):
    return z - zhat


def np_wrap_bearing(z, zhat):
    d = z - zhat
    return np.array([d[0], np.pi - np.mod(np.pi - d[1], 2 * np.pi)])


def reference_d2(z, valid, zhat, active, S, residual=np_difference):
    """D2 (K, M) by a double loop with np.linalg.solve."""
    K, M = len(z), len(zhat)
    D2 = np.full((K, M), np.inf)
    for k in range(K):
        for i in range(M):
            if valid[k] and active[i]:
                nu = residual(z[k], zhat[i])
                D2[k, i] = nu @ np.linalg.solve(S[i], nu)
    return D2


def reference_unpaired(D2, valid, gate_new):
    return [NEW if valid[k] and D2[k].min() > gate_new else REJECT for k in range(len(valid))]


def reference_nn(D2, valid, gate_accept, gate_new):
    """Greedy: all compatible pairs sorted by (D2, k, i), each side used once."""
    K, M = D2.shape
    pairs = sorted((D2[k, i], k, i) for k in range(K) for i in range(M) if valid[k] and D2[k, i] < gate_accept)
    assoc = reference_unpaired(D2, valid, gate_new)
    obs_used, lm_used = set(), set()
    for _, k, i in pairs:
        if k not in obs_used and i not in lm_used:
            assoc[k] = i
            obs_used.add(k)
            lm_used.add(i)
    return np.array(assoc)


def reference_joint_d2(pairs, z, zhat, C, R, residual=np_difference):
    """Joint distance of a hypothesis [(k, i), ...], covariance built from scratch."""
    if not pairs:
        return 0.0
    n = len(pairs)
    lms = [i for _, i in pairs]
    nu = np.concatenate([residual(z[k], zhat[i]) for k, i in pairs])
    S = C[np.ix_(lms, lms)].transpose(0, 2, 1, 3).reshape(2 * n, 2 * n) + np.kron(np.eye(n), R)
    return float(nu @ np.linalg.solve(S, nu))


def reference_jcbb(
    z,
    valid,
    zhat,
    active,
    C,
    R,
    *,
    confidence=0.99,
    gate_accept=None,
    gate_new=BAILEY_GATE_AUGMENT,
    residual=np_difference,
    use_bound=True,
):
    """Recursive JCBB over the interpretation tree.

    Children in increasing joint distance (then landmark index), the star
    branch last; with use_bound=False the whole tree of jointly compatible
    hypotheses is enumerated. Returns (assoc, pairings, joint_d2, nodes,
    leaves): `nodes` counts the tree nodes generated, `leaves[n]` the complete
    hypotheses reached with n pairings.
    """
    K, M = len(z), len(zhat)
    if gate_accept is None:
        gate_accept = stats.chi2.ppf(confidence, 2)
    S = np.array([C[i, i] + R for i in range(M)])
    D2 = reference_d2(z, valid, zhat, active, S, residual)
    compatible = D2 < gate_accept
    pairable_after = [int(compatible[k:].any(axis=1).sum()) for k in range(K + 1)]
    joint_gate = [stats.chi2.ppf(confidence, 2 * n) for n in range(1, K + 2)]
    best = {"pairs": [], "d2": 0.0, "nodes": 0, "leaves": np.zeros(K + 1, int)}

    def better(n, d2):
        nb = len(best["pairs"])
        return n > nb or (n == nb and d2 < best["d2"])

    def worth(n_potential, d2):
        return (not use_bound) or better(n_potential, d2)

    def expand(k, pairs, d2):
        best["nodes"] += 1
        if k == K:
            best["leaves"][len(pairs)] += 1
            if better(len(pairs), d2):
                best["pairs"], best["d2"] = pairs, d2
            return
        n = len(pairs)
        used = {i for _, i in pairs}
        kids = []
        for i in range(M):
            if compatible[k, i] and i not in used:
                d = reference_joint_d2(pairs + [(k, i)], z, zhat, C, R, residual)
                if d < joint_gate[n]:
                    kids.append((d, i))
        for d, i in sorted(kids):
            if worth(n + 1 + pairable_after[k + 1], d):
                expand(k + 1, pairs + [(k, i)], d)
        if worth(n + pairable_after[k + 1], d2):
            expand(k + 1, pairs, d2)

    expand(0, [], 0.0)
    assoc = np.array(reference_unpaired(D2, valid, gate_new))
    for k, i in best["pairs"]:
        assoc[k] = i
    return assoc, len(best["pairs"]), best["d2"], best["nodes"] - 1, best["leaves"]


# ----------------------------------------------------------------------------
# problem generators


def random_spd(rng, n, scale):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def random_problem(rng, K=5, M=6, n_state=7):
    """A small, ambiguous scan: correlated C = H P H^T, observations drawn from it.

    Random numbers of valid slots and active landmarks; some slots are
    clutter; occasionally everything is far away (all-new case).
    """
    zhat = rng.uniform(0.0, 3.0, size=(M, 2))
    H = rng.normal(size=(M, 2, n_state))
    P = random_spd(rng, n_state, rng.choice([0.02, 0.1, 0.3]))
    C = np.einsum("ian,nm,jbm->ijab", H, P, H)
    R = random_spd(rng, 2, 0.05)
    active = rng.random(M) < 0.8
    valid = rng.random(K) < 0.85
    x = rng.multivariate_normal(np.zeros(n_state), P)
    targets = rng.permutation(M)[:K] if K <= M else rng.integers(0, M, K)
    z = np.empty((K, 2))
    for k in range(K):
        if rng.random() < 0.2:
            z[k] = rng.uniform(-1.0, 4.0, 2)
        else:
            t = targets[k]
            z[k] = zhat[t] + H[t] @ x + rng.multivariate_normal(np.zeros(2), R)
    if rng.random() < 0.05:
        z = z + 100.0
    z = np.where(valid[:, None], z, np.nan)  # padding must never matter
    return z, valid, zhat, active, C, R


def stack_problems(problems):
    return tuple(np.stack(parts) for parts in zip(*problems))


# ----------------------------------------------------------------------------
# gating


def test_chi2_gate_matches_closed_form():
    # for 2 dof the chi-square quantile is -2 ln(1 - p)
    for p in (0.5, 0.9, 0.99, 0.999):
        assert chi2_gate(p) == pytest.approx(-2.0 * np.log1p(-p), rel=1e-12)
    assert chi2_gate(0.95, dof=1) == pytest.approx(1.959964**2, rel=1e-6)
    assert BAILEY_GATE_REJECT < BAILEY_GATE_AUGMENT
    with pytest.raises(ValueError, match="confidence"):
        chi2_gate(1.0)
    with pytest.raises(ValueError, match="dof"):
        chi2_gate(0.9, dof=0)


def test_wrap_bearing_residual():
    cases = [
        ((1.0, np.pi - 0.01), (0.5, -np.pi + 0.01), (0.5, -0.02)),
        ((0.0, -np.pi + 0.01), (0.0, np.pi - 0.01), (0.0, 0.02)),
        ((0.0, 3 * np.pi / 2), (0.0, 0.0), (0.0, -np.pi / 2)),
        ((0.0, np.pi), (0.0, 0.0), (0.0, np.pi)),
        ((0.0, -np.pi), (0.0, 0.0), (0.0, np.pi)),
    ]
    for z, zhat, want in cases:
        got = wrap_bearing_residual(jnp.array(z), jnp.array(zhat))
        np.testing.assert_allclose(got, want, atol=1e-12)
    a = np.random.default_rng(0).uniform(-20, 20, 1000)
    w = jax.vmap(wrap_bearing_residual)(jnp.stack([a, a], 1), jnp.zeros((1000, 2)))[:, 1]
    assert np.all((w > -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


@pytest.mark.parametrize(
    "residual, np_residual", [(difference_residual, np_difference), (wrap_bearing_residual, np_wrap_bearing)]
)
def test_mahalanobis_matches_numpy_loop(residual, np_residual):
    rng = np.random.default_rng(1)
    K, M = 7, 9
    z = rng.normal(size=(K, 2)) * 3.0
    zhat = rng.normal(size=(M, 2)) * 3.0
    S = np.stack([random_spd(rng, 2, 0.5) for _ in range(M)])
    valid = np.array([1, 1, 0, 1, 1, 0, 1], bool)
    active = np.array([1, 0, 1, 1, 1, 1, 0, 1, 1], bool)
    z[~valid] = np.nan
    S[~active] = 0.0  # unused slots may hold anything
    D2 = pairwise_mahalanobis_sq(z, valid, zhat, S, active, residual)
    ref = reference_d2(z, valid, zhat, active, S, np_residual)
    assert np.all(np.isinf(np.asarray(D2)[~valid]))
    assert np.all(np.isinf(np.asarray(D2)[:, ~active]))
    np.testing.assert_allclose(D2, ref, rtol=1e-10)


def test_mahalanobis_gradients_finite_with_padding():
    rng = np.random.default_rng(2)
    K, M = 4, 5
    z = rng.normal(size=(K, 2))
    zhat = rng.normal(size=(M, 2))
    S = np.stack([random_spd(rng, 2, 0.5) for _ in range(M)])
    valid = np.array([1, 0, 1, 1], bool)
    active = np.array([1, 1, 0, 1, 0], bool)
    z[~valid] = np.nan
    S[~active] = 0.0

    def total(z, zhat, S):
        D2 = pairwise_mahalanobis_sq(z, valid, zhat, S, active, wrap_bearing_residual)
        return jnp.sum(jnp.where(jnp.isfinite(D2), D2, 0.0))

    grads = jax.grad(total, argnums=(0, 1, 2))(z, zhat, S)
    for g in grads:
        assert np.all(np.isfinite(g))
    assert np.all(np.asarray(grads[0])[~valid] == 0.0)
    assert np.all(np.asarray(grads[2])[~active] == 0.0)


def test_innovation_covariances_are_diagonal_blocks_plus_noise():
    rng = np.random.default_rng(3)
    H = rng.normal(size=(4, 2, 5))
    P = random_spd(rng, 5, 1.0)
    C = np.einsum("ian,nm,jbm->ijab", H, P, H)
    R = random_spd(rng, 2, 0.1)
    np.testing.assert_allclose(innovation_covariances(C, R), [H[i] @ P @ H[i].T + R for i in range(4)], rtol=1e-12)


def test_bad_inputs_raise_clear_errors():
    z, valid, zhat, active = np.zeros((3, 2)), np.ones(3, bool), np.zeros((4, 2)), np.ones(4, bool)
    S, C, R = np.tile(np.eye(2), (4, 1, 1)), np.zeros((4, 4, 2, 2)), np.eye(2)
    with pytest.raises(ValueError, match="z must have shape"):
        pairwise_mahalanobis_sq(np.zeros((3, 3)), valid, zhat, S, active)
    with pytest.raises(ValueError, match="valid must have shape"):
        pairwise_mahalanobis_sq(z, np.ones(2, bool), zhat, S, active)
    with pytest.raises(ValueError, match="active must be a bool mask"):
        pairwise_mahalanobis_sq(z, valid, zhat, S, np.ones(4))
    with pytest.raises(ValueError, match="S_diag must have shape"):
        pairwise_mahalanobis_sq(z, valid, zhat, S[:3], active)
    D2 = np.ones((3, 4))
    with pytest.raises(ValueError, match="gate_accept must be positive"):
        nearest_neighbour(D2, valid, -1.0, 25.0)
    with pytest.raises(ValueError, match="gate_new .* must not be below gate_accept"):
        nearest_neighbour(D2, valid, 9.0, 4.0)
    with pytest.raises(ValueError, match="C must have shape"):
        jcbb(z, valid, zhat, active, C[:3], R)
    with pytest.raises(ValueError, match="R must be positive definite"):
        jcbb(z, valid, zhat, active, C, -R)
    with pytest.raises(ValueError, match="confidence"):
        jcbb(z, valid, zhat, active, C, R, confidence=1.5)
    with pytest.raises(ValueError, match="max_nodes"):
        jcbb(z, valid, zhat, active, C, R, max_nodes=0)


# ----------------------------------------------------------------------------
# nearest neighbour


def test_nn_mutual_exclusion():
    # both observations are closest to landmark 0; observation 1 is closer
    D2 = np.array(
        [
            [2.0, 3.0, 50.0],  # second choice 1 is compatible
            [1.0, 40.0, 60.0],
            [3.5, 30.0, 30.0],  # wants 0 too, no other compatible: ambiguous
            [30.0, 30.0, 26.0],  # nothing within 25: new landmark
            [1.0, 1.0, 1.0],  # invalid slot
        ]
    )
    valid = np.array([1, 1, 1, 1, 0], bool)
    assoc = nearest_neighbour(D2, valid, BAILEY_GATE_REJECT, BAILEY_GATE_AUGMENT)
    np.testing.assert_array_equal(assoc, [1, 0, REJECT, NEW, REJECT])
    # with the second choice out of the gate, observation 0 is ambiguous too
    D2[0, 1] = 5.0
    assoc = nearest_neighbour(D2, valid, BAILEY_GATE_REJECT, BAILEY_GATE_AUGMENT)
    np.testing.assert_array_equal(assoc, [REJECT, 0, REJECT, NEW, REJECT])


def test_nn_matches_greedy_reference_on_random_cases():
    rng = np.random.default_rng(4)
    nn = jax.jit(functools.partial(nearest_neighbour, gate_accept=4.0, gate_new=9.0))
    for _ in range(200):
        K, M = 6, 7
        D2 = rng.exponential(4.0, size=(K, M))
        D2[:, rng.random(M) < 0.2] = np.inf  # inactive landmarks
        valid = rng.random(K) < 0.85
        D2[~valid] = np.inf
        np.testing.assert_array_equal(nn(D2, valid), reference_nn(D2, valid, 4.0, 9.0))


# ----------------------------------------------------------------------------
# JCBB


@jax.jit
def batched_jcbb(z, valid, zhat, active, C, R, max_nodes):
    """JCBB over a batch of scans, each with its own node budget."""
    return jax.vmap(lambda *a: jcbb(*a[:-1], max_nodes=a[-1]))(z, valid, zhat, active, C, R, max_nodes)


@pytest.fixture(scope="module")
def random_problems():
    rng = np.random.default_rng(5)
    problems = [random_problem(rng) for _ in range(150)]
    references = [reference_jcbb(*p) for p in problems]
    return problems, references


def test_jcbb_matches_recursive_reference(random_problems):
    problems, references = random_problems
    batch = stack_problems(problems)
    out = batched_jcbb(*batch, np.full(len(problems), 100_000))
    assert not np.any(out.truncated)
    ties = all_new = 0
    for b, (p, (assoc, n, d2, _, _)) in enumerate(zip(problems, references)):
        np.testing.assert_array_equal(out.assoc[b], assoc)
        assert int(out.pairings[b]) == n
        np.testing.assert_allclose(out.joint_d2[b], d2, rtol=1e-9, atol=1e-12)
        # the search returns the exact optimum over the whole tree
        exh_assoc, exh_n, exh_d2, _, leaves = reference_jcbb(*p, use_bound=False)
        assert (exh_n, exh_d2) == pytest.approx((n, d2), rel=1e-12)
        np.testing.assert_array_equal(exh_assoc, assoc)
        assert leaves[n + 1 :].sum() == 0
        ties += leaves[n] > 1
        all_new += n == 0 and np.all(assoc[p[1]] == NEW)
    # the sample exercises the tie-break and the all-new case
    assert ties >= 20
    assert all_new >= 1


def test_jcbb_effort_bound(random_problems):
    problems, references = random_problems
    nodes = np.array([r[3] for r in references])
    assert nodes.max() > 10
    batch = stack_problems(problems)
    # exactly the reference's node count suffices; one fewer stops the search early
    enough = batched_jcbb(*batch, np.maximum(nodes, 1))
    assert not np.any(enough.truncated)
    for b, r in enumerate(references):
        np.testing.assert_array_equal(enough.assoc[b], r[0])
    short = nodes >= 2
    cut = batched_jcbb(*batch, np.maximum(nodes - 1, 1))
    np.testing.assert_array_equal(cut.truncated, short)
    # a tiny budget on a problem needing a real search
    tiny = batched_jcbb(*batch, np.ones(len(problems), int))
    assert np.all(tiny.truncated[nodes >= 2])
    generous = batched_jcbb(*batch, np.full(len(problems), 1_000_000))
    assert not np.any(generous.truncated)
    # a truncated result is still a jointly compatible hypothesis
    for b, p in enumerate(problems):
        pairs = [(k, int(i)) for k, i in enumerate(np.asarray(cut.assoc[b])) if i >= 0]
        assert len(pairs) == int(cut.pairings[b])
        d2 = reference_joint_d2(pairs, p[0], p[2], p[4], p[5])
        np.testing.assert_allclose(cut.joint_d2[b], d2, rtol=1e-9, atol=1e-12)
        if pairs:
            assert d2 < stats.chi2.ppf(0.99, 2 * len(pairs))


def test_jcbb_all_new():
    rng = np.random.default_rng(6)
    z, valid, zhat, active, C, R = random_problem(rng)
    valid = np.array([1, 1, 0, 1, 1], bool)
    z = np.where(valid[:, None], rng.uniform(50, 60, (5, 2)), 0.0)
    out = jcbb(z, valid, zhat, active, C, R)
    np.testing.assert_array_equal(out.assoc, [NEW, NEW, REJECT, NEW, NEW])
    assert int(out.pairings) == 0 and float(out.joint_d2) == 0.0 and not out.truncated
    out = jcbb(z, valid, zhat, np.zeros(6, bool), C, R)  # empty map
    np.testing.assert_array_equal(out.assoc, [NEW, NEW, REJECT, NEW, NEW])


# ----------------------------------------------------------------------------
# behaviour on constructed scenes


def range_bearing(pose, landmark):
    d = landmark - pose[:2]
    return jnp.stack([jnp.hypot(d[0], d[1]), jnp.arctan2(d[1], d[0]) - pose[2]])


def test_clean_range_bearing_scene_recovers_true_labels():
    rng = np.random.default_rng(7)
    angles = np.linspace(-np.pi, np.pi, 8, endpoint=False) + 0.2
    landmarks = np.stack([np.array([12 * np.cos(a), 12 * np.sin(a)]) for a in angles])
    landmarks[0] = [-10.0, 0.01]  # right behind the robot: bearing next to pi
    pose = np.array([0.0, 0.0, 0.0])
    n = 3 + 2 * len(landmarks)
    mean = np.concatenate([pose, landmarks.ravel()])
    P = np.diag(np.concatenate([[0.05**2, 0.05**2, 0.005**2], np.full(2 * len(landmarks), 0.05**2)]))
    R = np.diag([0.05**2, np.deg2rad(0.5) ** 2])

    def predict(x):
        return jax.vmap(range_bearing, in_axes=(None, 0))(x[:3], x[3:].reshape(-1, 2))

    zhat = np.asarray(predict(mean))
    H = np.asarray(jax.jacfwd(predict)(mean)).reshape(len(landmarks), 2, n)
    C = np.einsum("ian,nm,jbm->ijab", H, P, H)

    # 10 slots: 7 mapped landmarks in shuffled order, one unmapped, two empty
    seen = rng.permutation(len(landmarks))[:7]
    seen = np.concatenate([[0], seen[seen != 0]])[:7]
    z = np.asarray(predict(mean))[seen] + rng.normal(size=(7, 2)) * np.sqrt(np.diag(R))
    z[0, 1] = -np.pi + 0.001  # observed bearing crossed the cut
    z = np.concatenate([z, [[20.0, 0.5 * (angles[1] + angles[2])]], np.zeros((2, 2))])
    truth = np.concatenate([seen, [NEW, REJECT, REJECT]])
    order = rng.permutation(10)
    z, truth = z[order], truth[order]
    valid = truth != REJECT
    active = np.ones(len(landmarks), bool)

    S = innovation_covariances(C, R)
    D2 = pairwise_mahalanobis_sq(z, valid, zhat, S, active, wrap_bearing_residual)
    np.testing.assert_array_equal(nearest_neighbour(D2, valid, chi2_gate(0.999), 25.0), truth)
    out = jcbb(z, valid, zhat, active, C, R, residual=wrap_bearing_residual, confidence=0.999)
    np.testing.assert_array_equal(out.assoc, truth)
    assert int(out.pairings) == 7 and not out.truncated
    # without wrapping, the observation behind the robot would be out of every gate
    behind = np.flatnonzero(truth == 0)[0]
    assert D2[behind, 0] < 1.0
    assert pairwise_mahalanobis_sq(z, valid, zhat, S, active)[behind, 0] > 1e4


def test_jcbb_beats_nn_under_common_pose_error():
    # four landmarks 1 m apart, uncertain robot position (0.5 m), precise sensor:
    # every observation is shifted by the same 0.6 m pose error. Padded to
    # 5 slots / 6 map slots (one empty slot, two inactive landmarks).
    landmarks = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [0.6, 0.0], [1.6, 0.0]])
    active = np.array([1, 1, 1, 1, 0, 0], bool)
    M = len(landmarks)
    pose_cov = 0.5**2 * np.eye(2)
    map_cov = 0.01**2 * np.eye(2)
    C = np.array([[pose_cov + (map_cov if i == j else 0.0) for j in range(M)] for i in range(M)])
    R = 0.05**2 * np.eye(2)
    truth = np.array([0, 1, 2, 3, REJECT])
    z = np.concatenate([landmarks[truth[:4]] + np.array([0.6, 0.0]), np.zeros((1, 2))])
    valid = truth != REJECT

    D2 = pairwise_mahalanobis_sq(z, valid, landmarks, innovation_covariances(C, R), active)
    nn = nearest_neighbour(D2, valid, chi2_gate(0.99), BAILEY_GATE_AUGMENT)
    np.testing.assert_array_equal(nn, [1, 2, 3, REJECT, REJECT])  # each takes the wrong neighbour

    out = jcbb(z, valid, landmarks, active, C, R)
    np.testing.assert_array_equal(out.assoc, truth)
    assert int(out.pairings) == 4
    pairs = list(zip(range(4), truth[:4]))
    np.testing.assert_allclose(out.joint_d2, reference_joint_d2(pairs, z, landmarks, C, R), rtol=1e-10)
    # float32 inputs run in float32 and agree
    f32 = [np.asarray(a, np.float32) for a in (z, landmarks, C, R)]
    out32 = jcbb(f32[0], valid, f32[1], active, f32[2], f32[3])
    assert out32.joint_d2.dtype == np.float32
    np.testing.assert_array_equal(out32.assoc, truth)
    np.testing.assert_allclose(out32.joint_d2, out.joint_d2, rtol=1e-4)


# ----------------------------------------------------------------------------
# transformations


def test_jit_and_vmap_equal_unbatched_calls():
    rng = np.random.default_rng(8)
    problems = [random_problem(rng) for _ in range(6)]
    z, valid, zhat, active, C, R = stack_problems(problems)
    S = jax.vmap(innovation_covariances)(C, R)

    D2 = jax.vmap(pairwise_mahalanobis_sq)(z, valid, zhat, S, active)
    nn = jax.vmap(functools.partial(nearest_neighbour, gate_accept=9.0, gate_new=25.0))(D2, valid)
    out = jax.vmap(jcbb)(z, valid, zhat, active, C, R)
    jitted = jax.jit(jcbb)
    for b, p in enumerate(problems):
        D2_b = pairwise_mahalanobis_sq(p[0], p[1], p[2], S[b], p[3])
        np.testing.assert_array_equal(D2[b], D2_b)
        np.testing.assert_array_equal(nn[b], nearest_neighbour(D2_b, p[1], 9.0, 25.0))
        single, jit_single = jcbb(*p), jitted(*p)
        for got in (jax.tree.map(lambda x: x[b], out), jit_single):
            np.testing.assert_array_equal(got.assoc, single.assoc)
            assert int(got.pairings) == int(single.pairings)
            assert bool(got.truncated) == bool(single.truncated)
            np.testing.assert_allclose(got.joint_d2, single.joint_d2, rtol=1e-12)
