"""Ranked assignment (linear assignment, Murty, Gibbs sampling) and the PHD cost matrix against brute-force enumeration."""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam.association import gibbs_assignments, linear_assignment, murty, phd_assignment_costs

ROWS, COLS, COUNT, PROBLEMS = 4, 7, 12, 24

# ----------------------------------------------------------------------------
# brute-force references


def enumerate_assignments(cost):
    """Every assignment of finite cost of `cost (R, C)`, as (cost, columns), cheapest first."""
    R, C = cost.shape
    found = []
    for columns in itertools.permutations(range(C), R):
        total = float(sum(cost[r, c] for r, c in enumerate(columns)))
        if np.isfinite(total):
            found.append((total, columns))
    return sorted(found)


def enumerate_phd_hypotheses(log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask):
    """Negative log weights of every data-association hypothesis, written from the model.

    Each active component is missed or detected as a distinct gated active
    measurement; the other measurements are clutter. Weight = prod over
    detected (P_D w N / c) * prod over missed ((1 - P_D) w).
    """
    comps = [i for i in range(len(log_w)) if comp_mask[i]]
    meas = [j for j in range(len(clutter)) if meas_mask[j]]
    costs = []
    for choice in itertools.product(*[[None] + [j for j in meas if in_gate[i, j] and p_d[i] > 0] for i in comps]):
        taken = [j for j in choice if j is not None]
        if len(taken) != len(set(taken)) or any(p_d[i] == 1 and j is None for i, j in zip(comps, choice)):
            continue
        log_weight = 0.0
        for i, j in zip(comps, choice):
            if j is None:
                log_weight += np.log(1 - p_d[i]) + log_w[i]
            else:
                log_weight += np.log(p_d[i]) + log_w[i] - np.log(clutter[j]) + log_lik[i, j]
        costs.append(-log_weight)
    return np.sort(costs)


# ----------------------------------------------------------------------------
# problems


@functools.lru_cache(maxsize=None)
def random_problems():
    """PROBLEMS matrices (ROWS, COLS): forbidden fractions 0 to 0.7, some rows with one
    allowed column, some infeasible (a forbidden row, or two rows on one column), and
    per-problem thresholds (inf for half of them)."""
    rng = np.random.default_rng(20)
    cost = rng.normal(size=(PROBLEMS, ROWS, COLS)) * rng.uniform(0.5, 3.0, size=(PROBLEMS, 1, 1))
    for p in range(PROBLEMS):
        cost[p][rng.random((ROWS, COLS)) < 0.7 * p / PROBLEMS] = np.inf
    cost[3, 1] = np.inf  # a row with no allowed column
    cost[5, :2] = np.inf
    cost[5, :2, 4] = 1.0  # two rows that can only take column 4
    cost[7, 2] = np.inf
    cost[7, 2, 6] = -0.5  # a row with one allowed column
    threshold = np.where(np.arange(PROBLEMS) % 2 == 0, np.inf, rng.uniform(0.5, 4.0, size=PROBLEMS))
    return cost, threshold


@functools.lru_cache(maxsize=None)
def ranked_batch():
    """Murty and the linear assignment on every random problem, in one vmapped program."""
    cost, threshold = random_problems()
    both = jax.jit(jax.vmap(lambda c, t: (murty(c, COUNT, threshold=t), linear_assignment(c))))
    ranked, best = both(jnp.asarray(cost), jnp.asarray(threshold))
    return jax.tree.map(np.asarray, ranked), jax.tree.map(np.asarray, best)


def expected_ranking(cost, threshold):
    """The brute-force ranking cut at COUNT hypotheses and at the threshold."""
    every = enumerate_assignments(cost)
    return [(c, cols) for c, cols in every[:COUNT] if c - every[0][0] <= threshold]


# ----------------------------------------------------------------------------
# tests


def test_linear_assignment_is_the_brute_force_optimum():
    cost, _ = random_problems()
    _, best = ranked_batch()
    infeasible = 0
    for p in range(PROBLEMS):
        every = enumerate_assignments(cost[p])
        if not every:
            infeasible += 1
            assert not best.feasible[p] and np.isinf(best.cost[p]) and (best.columns[p] == -1).all()
            continue
        assert best.feasible[p]
        np.testing.assert_allclose(best.cost[p], every[0][0], rtol=1e-12, atol=1e-12)
        assert tuple(best.columns[p]) == every[0][1]
    assert infeasible >= 2  # problems 3 and 5


def test_murty_gives_the_best_assignments_in_order():
    cost, threshold = random_problems()
    ranked, _ = ranked_batch()
    cut_by_count = cut_by_threshold = 0
    for p in range(PROBLEMS):
        want = expected_ranking(cost[p], threshold[p])
        n = len(want)
        assert ranked.valid[p].tolist() == [True] * n + [False] * (COUNT - n)
        np.testing.assert_allclose(ranked.cost[p, :n], [c for c, _ in want], rtol=1e-12, atol=1e-12)
        assert [tuple(cols) for cols in ranked.columns[p, :n]] == [cols for _, cols in want]
        assert np.isinf(ranked.cost[p, n:]).all() and (ranked.columns[p, n:] == -1).all()
        every = enumerate_assignments(cost[p])
        cut_by_count += len(every) > COUNT and n == COUNT
        cut_by_threshold += 0 < n < min(len(every), COUNT)
    # the batch exercises both stops and the exhaustion of all assignments
    assert cut_by_count >= 3 and cut_by_threshold >= 3
    assert any(0 < len(enumerate_assignments(c)) < COUNT for c in cost)


def test_vmap_equals_a_loop_and_jit_equals_a_direct_call():
    """The batch (vmapped inside an outer jit) equals calls one problem at a time."""
    cost, threshold = random_problems()
    ranked, _ = ranked_batch()
    for p in (0, 7, 21):
        one = murty(jnp.asarray(cost[p]), COUNT, threshold=threshold[p])
        np.testing.assert_array_equal(np.asarray(one.columns), ranked.columns[p])
        np.testing.assert_array_equal(np.asarray(one.cost), ranked.cost[p])


def test_gibbs_sampler_returns_distinct_cheap_assignments():
    """Every hypothesis is a distinct assignment of the enumeration with its cost, in increasing
    cost, the first is the optimum, the threshold holds; on the problems with at most 30
    assignments, 8 chains of 16 sweeps at temperature 2 find the exact ranking."""
    cost, threshold = random_problems()
    keys = jax.random.split(jax.random.PRNGKey(4), PROBLEMS)
    sample = jax.jit(jax.vmap(lambda k, c, t: gibbs_assignments(k, c, COUNT, chains=8, sweeps=16, temperature=2.0, threshold=t)))
    sampled = jax.tree.map(np.asarray, sample(keys, jnp.asarray(cost), jnp.asarray(threshold)))
    exact_problems = 0
    for p in range(PROBLEMS):
        every = dict((cols, c) for c, cols in enumerate_assignments(cost[p]))
        n = int(sampled.valid[p].sum())
        assert sampled.valid[p].tolist() == [True] * n + [False] * (COUNT - n)
        found = [tuple(cols) for cols in sampled.columns[p, :n]]
        assert len(set(found)) == n and all(cols in every for cols in found)
        np.testing.assert_allclose(sampled.cost[p, :n], [every[cols] for cols in found], rtol=1e-12)
        assert np.all(np.diff(sampled.cost[p, :n]) >= 0)
        want = expected_ranking(cost[p], threshold[p])
        assert (n > 0) == bool(want) and (n == 0 or found[0] == want[0][1])
        assert np.all(sampled.cost[p, :n] - sampled.cost[p, 0] <= threshold[p])
        if 0 < len(every) <= 30:
            exact_problems += 1
            assert found == [cols for _, cols in want]
    assert exact_problems >= 4


def test_square_problems():
    """R = C (no padding rows): the optimum and the full ranking of a 3 x 3 problem."""
    rng = np.random.default_rng(3)
    c = rng.normal(size=(3, 3))
    c[0, 1] = np.inf
    every = enumerate_assignments(c)
    ranked = murty(jnp.asarray(c), 6)
    n = len(every)
    assert np.asarray(ranked.valid).tolist() == [True] * n + [False] * (6 - n)
    np.testing.assert_allclose(np.asarray(ranked.cost)[:n], [e[0] for e in every], rtol=1e-12)
    assert [tuple(a) for a in np.asarray(ranked.columns)[:n]] == [e[1] for e in every]


@functools.lru_cache(maxsize=None)
def phd_problem():
    """4 components (one masked) against 3 measurement slots (one masked), one component with P_D = 0."""
    rng = np.random.default_rng(7)
    M, K = 4, 3
    log_lik = rng.normal(size=(M, K)) - 2.0
    in_gate = rng.random((M, K)) < 0.75
    log_w = np.log(rng.uniform(0.2, 1.0, size=M))
    p_d = np.array([0.9, 0.6, 0.0, 0.8])
    clutter = rng.uniform(0.01, 0.1, size=K)
    comp_mask = np.array([True, True, True, False])
    meas_mask = np.array([True, False, True])
    return log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask


def test_phd_cost_matrix_ranks_the_association_hypotheses():
    """Murty on the cost matrix gives the weights of the hypotheses enumerated from the model,
    masked components on their own miss column, masked measurements never taken."""
    log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask = phd_problem()
    M, K = log_lik.shape
    cost = phd_assignment_costs(log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask)
    assert cost.shape == (M, K + M)
    want = enumerate_phd_hypotheses(log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask)
    ranked = jax.tree.map(np.asarray, murty(cost, COUNT))  # the program of the (ROWS, COLS) problems
    n = len(want)
    assert 3 < n < COUNT
    assert ranked.valid.tolist() == [True] * n + [False] * (COUNT - n)
    np.testing.assert_allclose(ranked.cost[:n], want, rtol=1e-12)
    assert (ranked.columns[:n, 3] == K + 3).all() and (ranked.columns[:n, 2] == K + 2).all()
    assert not (ranked.columns[:n] == 1).any()
    # a scalar clutter intensity is the same as a constant vector
    np.testing.assert_array_equal(
        np.asarray(phd_assignment_costs(log_lik, in_gate, log_w, p_d, 0.05, comp_mask, meas_mask)),
        np.asarray(phd_assignment_costs(log_lik, in_gate, log_w, p_d, np.full(K, 0.05), comp_mask, meas_mask)),
    )


def test_costs_are_differentiable_and_assignments_are_not():
    """d/d(inputs) of a weighted sum of the ranked costs equals central finite differences
    (one random direction per input; the costs are linear in the inputs between changes of
    the ranking, so the differences are exact up to rounding)."""
    log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask = phd_problem()
    weights = jnp.linspace(1.0, 0.2, COUNT)

    def objective(log_lik, log_w, p_d):
        cost = phd_assignment_costs(log_lik, in_gate, log_w, p_d, clutter, comp_mask, meas_mask)
        ranked = murty(cost, COUNT)
        return jnp.sum(jnp.where(ranked.valid, weights * ranked.cost, 0.0))

    args = tuple(jnp.asarray(a) for a in (log_lik, log_w, p_d))
    grads = jax.grad(objective, argnums=(0, 1, 2))(*args)
    assert all(np.isfinite(np.asarray(g)).all() for g in grads)
    assert np.abs(np.asarray(grads[0])).sum() > 0  # some detection is in the ranked hypotheses
    rng = np.random.default_rng(1)
    eps = 1e-6
    for which, (a, g) in enumerate(zip(args, grads)):
        direction = rng.normal(size=a.shape)
        if which == 2:
            direction[p_d == 0.0] = 0.0  # P_D = 0 forbids every detection: one-sided there
        shifted = [[x + s * eps * direction if i == which else x for i, x in enumerate(args)] for s in (1, -1)]
        fd = (float(objective(*shifted[0])) - float(objective(*shifted[1]))) / (2 * eps)
        np.testing.assert_allclose(np.sum(np.asarray(g) * direction), fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("call, message", [
    (lambda: murty(np.zeros((3, 2)), 2), "rows <= columns"),
    (lambda: murty(np.zeros((2, 3)), 0), "count"),
    (lambda: murty(np.zeros((2, 3)), 2, capacity=0), "capacity"),
    (lambda: murty(np.zeros((2, 3)), 2, threshold=-1.0), "threshold"),
    (lambda: gibbs_assignments(jax.random.PRNGKey(0), np.zeros((2, 3)), 2, chains=0), "chains"),
    (lambda: gibbs_assignments(jax.random.PRNGKey(0), np.zeros((2, 3)), 2, temperature=0.0), "temperature"),
    (lambda: linear_assignment(np.full((2, 3), np.nan)), "NaN"),
    (lambda: linear_assignment(np.zeros(3)), "matrix"),
    (lambda: phd_assignment_costs(np.zeros((2, 3)), np.ones((2, 3), bool), np.zeros(2), np.ones(2) * 0.5, np.ones(2), np.ones(2, bool), np.ones(3, bool)), "clutter"),
])
def test_bad_input_is_a_clear_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()
