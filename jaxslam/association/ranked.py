"""Ranked assignment inside jit: the best, and the J best, assignments of a cost matrix.

A cost matrix `cost (R, C)`, R <= C, assigns every row to one column, each
column to at most one row; the cost of an assignment is the sum of its R
entries. `+inf` forbids a pair (a finite entry, however large, is an allowed
pair with that cost).

`linear_assignment` solves the problem exactly by shortest augmenting paths
(Jonker and Volgenant 1987, in the dual form of Crouse, IEEE T-AES 2016):
one Dijkstra search over the columns per row, with row and column duals
u, v kept feasible (c_ij - u_i - v_j >= 0, equal on assigned pairs).

`murty` ranks assignments (Murty 1968) with the improvements of Miller,
Stone and Cox (1997) that make each subproblem one augmenting path. The
problem is padded to C x C with C - R zero-cost rows so that every column is
always held (a column left free in the R x C problem is held by a padding
row), which keeps the duals of a solved subproblem valid for its children.
A subproblem is a solution plus its constraints: the rows before its
`active` row are forced to their columns, its active row may not use the
columns in `forbidden`. Splitting a solution at row r >= active gives the
child that forces rows < r, forbids the solution's column at r (and the
parent's forbidden columns when r == active), and re-solves with one
augmenting path from row r warm-started from the parent's duals. All the
children of a solution are solved at once (vmap); a pool of fixed capacity
keeps the cheapest unsolved subproblems, so that the ranking is exact when
the capacity is at least J - 1 (a dropped subproblem costs no less than any
kept one, and each kept one yields a distinct solution). Each of the J - 1
rounds costs R parallel searches of at most C steps of O(C) work; the
threshold stop ends the rounds early when few hypotheses are likely.

Assignments are computed on `stop_gradient(cost)`; the returned costs are
gathered from `cost` again, so they are differentiable in it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int


class Assignment(NamedTuple):
    """The best assignment of a cost matrix (R, C).

    columns:  (R,) int32 column of each row, -1 when infeasible.
    cost:     () sum of the assigned entries, +inf when infeasible.
    feasible: () bool, some assignment has a finite cost.
    """

    columns: jax.Array
    cost: jax.Array
    feasible: jax.Array


class RankedAssignments(NamedTuple):
    """The J best assignments of a cost matrix (R, C), in increasing cost.

    columns: (J, R) int32 column of each row per hypothesis, -1 where invalid.
    cost:    (J,) cost of each hypothesis, +inf where invalid.
    valid:   (J,) bool; the valid hypotheses come first.
    """

    columns: jax.Array
    cost: jax.Array
    valid: jax.Array


class _Duals(NamedTuple):
    """A solution of the padded square problem (n = C) with its duals."""

    col4row: jax.Array  # (n,) int32, -1 = unassigned row
    row4col: jax.Array  # (n,) int32, -1 = free column
    u: jax.Array  # (n,) row duals
    v: jax.Array  # (n,) column duals


class _Search(NamedTuple):
    """Dijkstra search of one augmenting path."""

    row: jax.Array  # () row being scanned
    delta: jax.Array  # () length of the path to the last column reached
    path_cost: jax.Array  # (n,) reduced-cost distance to each column
    pred: jax.Array  # (n,) int32 row before each column on its shortest path
    scanned_rows: jax.Array  # (n,) bool
    scanned_cols: jax.Array  # (n,) bool
    sink: jax.Array  # () int32 free column reached, -1 while searching
    feasible: jax.Array  # () bool


class _Subproblems(NamedTuple):
    """Solved subproblems of Murty's partition (leading axis: one per subproblem)."""

    solution: _Duals
    active: jax.Array  # () int32 first row that is not forced
    forbidden: jax.Array  # (n,) bool columns the active row may not take
    cost: jax.Array  # () cost of the solution, +inf = no subproblem


def linear_assignment(cost: Float[ArrayLike, "R C"]) -> Assignment:
    """Minimum-cost assignment of every row of `cost (R, C)`, R <= C, to a distinct column.

    Exact (shortest augmenting paths). Returns an `Assignment`; its cost is
    differentiable in `cost`.
    """
    _check_cost(cost)
    return _linear_assignment(cost)


def murty(
    cost: Float[ArrayLike, "R C"],
    count: int,
    *,
    capacity: int | None = None,
    threshold: Float[ArrayLike, ""] = np.inf,
) -> RankedAssignments:
    """The `count` (J) cheapest assignments of `cost (R, C)`, R <= C, in increasing cost.

    Hypotheses whose cost exceeds the best one by more than `threshold` (a
    hypothesis exp(-threshold) times less likely than the best, when costs
    are negative log-likelihoods; e.g. log(1e3)) are not returned and stop the
    search. `capacity` (static, default J - 1) is the number of unsolved
    subproblems kept; the ranking is exact when capacity >= J - 1. Fewer than
    J hypotheses are valid when fewer assignments have a finite cost.
    Returns `RankedAssignments`; the costs are differentiable in `cost`.
    """
    check_ranking_arguments(cost, count, threshold)
    capacity = max(int(count) - 1, 1) if capacity is None else capacity
    check_positive_int("capacity", capacity)
    return _murty(cost, threshold, count=int(count), capacity=int(capacity))


def assignment_cost(cost: Float[ArrayLike, "R C"], columns: Int[ArrayLike, "... R"]) -> Float[Array, "..."]:
    """Sum over rows of cost[r, columns[..., r]]; +inf where any column is -1."""
    cost = jnp.asarray(cost)
    columns = jnp.asarray(columns)
    rows = jnp.arange(cost.shape[0])
    picked = cost[rows, jnp.maximum(columns, 0)]
    return jnp.where(jnp.all(columns >= 0, axis=-1), jnp.sum(picked, axis=-1), jnp.inf)


def check_ranking_arguments(cost: Float[ArrayLike, "R C"], count: int, threshold: Float[ArrayLike, ""]) -> None:
    """Raise ValueError unless `cost` is valid, `count` a positive integer and `threshold` a scalar >= 0."""
    _check_cost(cost)
    check_positive_int("count", count)
    if np.ndim(threshold) != 0:
        raise ValueError(f"threshold must be a scalar, got shape {np.shape(threshold)}")
    if not isinstance(threshold, jax.core.Tracer) and not float(threshold) >= 0.0:
        raise ValueError(f"threshold must be >= 0, got {threshold}")


def check_positive_int(name: str, value: int) -> None:
    """Raise ValueError unless `value` is a positive integer (not a bool)."""
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value}")


def _check_cost(cost) -> None:
    """Raise ValueError unless `cost` is a real (R, C) matrix with 1 <= R <= C and no NaN."""
    if np.ndim(cost) != 2:
        raise ValueError(f"cost must be a matrix (R, C), got shape {np.shape(cost)}")
    R, C = np.shape(cost)
    if not 1 <= R <= C:
        raise ValueError(f"cost must have 1 <= rows <= columns, got shape {(R, C)}")
    if not jnp.issubdtype(jnp.result_type(cost), jnp.floating):
        raise ValueError(f"cost must be a floating-point matrix, got dtype {jnp.result_type(cost)}")
    if not isinstance(cost, jax.core.Tracer) and np.isnan(np.asarray(cost)).any():
        raise ValueError("cost contains NaN (use +inf for a forbidden pair)")


def _padded(cost: Float[Array, "R C"]) -> Float[Array, "C C"]:
    """The square problem: C - R zero-cost padding rows below `cost`."""
    R, C = cost.shape
    return jnp.concatenate([cost, jnp.zeros((C - R, C), cost.dtype)])


def _augment(square: Float[Array, "n n"], s: _Duals, start: Int[Array, ""], allowed: Bool[Array, " n"], forbidden: Bool[Array, " n"]) -> tuple[_Duals, Bool[Array, ""]]:
    """One shortest augmenting path from the unassigned row `start`.

    Only `allowed` columns are scanned (the rows holding the others are
    forced); `start` may not take the `forbidden` columns. With feasible
    duals this yields the optimum of the problem with one more assigned row
    and keeps the duals feasible. Returns the new solution and whether a path
    exists (when it does not, the solution is returned unchanged).
    """
    n = square.shape[0]
    dtype = square.dtype
    rows = cols = jnp.arange(n, dtype=jnp.int32)

    def scan_row(q: _Search) -> _Search:
        reduced = q.delta + square[q.row] - s.u[q.row] - s.v
        open_col = allowed & ~q.scanned_cols
        usable = open_col & ~((q.row == start) & forbidden)
        better = usable & (reduced < q.path_cost)
        path_cost = jnp.where(better, reduced, q.path_cost)
        pred = jnp.where(better, q.row, q.pred)
        candidate = jnp.where(open_col, path_cost, jnp.inf)
        col = jnp.argmin(candidate).astype(jnp.int32)
        delta = jnp.min(candidate)
        feasible = jnp.isfinite(delta)
        holder = s.row4col[col]
        return _Search(
            row=jnp.where(feasible & (holder >= 0), holder, q.row),
            delta=jnp.where(feasible, delta, q.delta),
            path_cost=path_cost,
            pred=pred,
            scanned_rows=q.scanned_rows | (rows == q.row),
            scanned_cols=q.scanned_cols | ((cols == col) & feasible),
            sink=jnp.where(feasible & (holder < 0), col, -1).astype(jnp.int32),
            feasible=feasible,
        )

    init = _Search(
        row=start,
        delta=jnp.zeros((), dtype),
        path_cost=jnp.full((n,), jnp.inf, dtype),
        pred=jnp.full((n,), -1, jnp.int32),
        scanned_rows=jnp.zeros((n,), bool),
        scanned_cols=jnp.zeros((n,), bool),
        sink=jnp.asarray(-1, jnp.int32),
        feasible=jnp.asarray(True),
    )
    q = jax.lax.while_loop(lambda q: q.feasible & (q.sink < 0), scan_row, init)

    others = q.scanned_rows & (rows != start)
    held = jnp.where(others, q.path_cost[jnp.maximum(s.col4row, 0)], 0.0)
    u = s.u + jnp.where(rows == start, q.delta, jnp.where(others, q.delta - held, 0.0))
    v = s.v - jnp.where(q.scanned_cols, q.delta - q.path_cost, 0.0)

    def flip(carry):
        col, col4row, row4col, _ = carry
        row = q.pred[col]
        previous = col4row[row]
        return previous, jnp.where(rows == row, col, col4row), jnp.where(cols == col, row, row4col), row == start

    _, col4row, row4col, _ = jax.lax.while_loop(lambda c: ~c[3], flip, (q.sink, s.col4row, s.row4col, ~q.feasible))
    out = _Duals(col4row, row4col, jnp.where(q.feasible, u, s.u), jnp.where(q.feasible, v, s.v))
    return out, q.feasible


def optimal_square_solution(cost: Float[Array, "R C"]) -> tuple[_Duals, Bool[Array, ""]]:
    """Optimal assignment of `cost`, the free columns then given to the C - R padding rows.

    Returns the padded solution (col4row[:R] is the assignment) with its
    duals, and whether it is feasible.
    """
    R = cost.shape[0]
    square = _padded(cost)
    n = square.shape[0]
    dtype = square.dtype
    everything = jnp.ones((n,), bool)
    nothing = jnp.zeros((n,), bool)

    def add_row(r, carry):
        s, feasible = carry
        s2, ok = _augment(square, s, r, everything, nothing)
        return s2, feasible & ok

    empty = _Duals(jnp.full((n,), -1, jnp.int32), jnp.full((n,), -1, jnp.int32), jnp.zeros((n,), dtype), jnp.zeros((n,), dtype))
    s, feasible = jax.lax.fori_loop(0, R, add_row, (empty, jnp.asarray(True)))
    # free columns have v = 0, so padding rows with u = 0 hold them at zero reduced cost
    free = s.row4col < 0
    pad_row = (R + jnp.cumsum(free) - 1).astype(jnp.int32)
    row4col = jnp.where(free, pad_row, s.row4col)
    col4row = s.col4row.at[jnp.where(free, pad_row, n)].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    return _Duals(col4row, row4col, s.u, s.v), feasible


@jax.jit
def _linear_assignment(cost) -> Assignment:
    cost = jnp.asarray(cost)
    cost = cost.astype(jnp.result_type(cost, jnp.float32))
    R = cost.shape[0]
    s, feasible = optimal_square_solution(jax.lax.stop_gradient(cost))
    columns = jnp.where(feasible, s.col4row[:R], -1)
    return Assignment(columns, assignment_cost(cost, columns), feasible)


def _split(square: Float[Array, "n n"], cost: Float[Array, "R C"], node: _Subproblems) -> _Subproblems:
    """The R children of a solved subproblem (+inf cost where a row gives none)."""
    R, n = cost.shape[0], square.shape[0]
    s = node.solution

    def child(r):
        allowed = s.row4col >= r  # rows before r are forced
        own = s.col4row[r]
        forbidden = (jnp.arange(n) == own) | ((r == node.active) & node.forbidden)
        freed = _Duals(s.col4row.at[r].set(-1), s.row4col.at[own].set(-1), s.u, s.v)
        allowed = allowed & (r >= node.active)  # rows before the active one give no child
        solution, ok = _augment(square, freed, r, allowed, forbidden)
        child_cost = jnp.where(ok, assignment_cost(cost, solution.col4row[:R]), jnp.inf)
        return _Subproblems(solution, r, forbidden, child_cost)

    return jax.vmap(child)(jnp.arange(R, dtype=jnp.int32))


@functools.partial(jax.jit, static_argnames=("count", "capacity"))
def _murty(cost, threshold, *, count, capacity) -> RankedAssignments:
    cost = jnp.asarray(cost)
    cost = cost.astype(jnp.result_type(cost, jnp.float32))
    fixed = jax.lax.stop_gradient(cost)
    R, C = cost.shape
    square = _padded(fixed)
    root, feasible = optimal_square_solution(fixed)
    root_cost = jnp.where(feasible, assignment_cost(fixed, root.col4row[:R]), jnp.inf)
    best = _Subproblems(root, jnp.asarray(0, jnp.int32), jnp.zeros((C,), bool), root_cost)
    pool = jax.tree.map(lambda a: jnp.broadcast_to(a, (capacity,) + a.shape), best)._replace(cost=jnp.full((capacity,), jnp.inf, cost.dtype))
    columns = jnp.full((count, R), -1, jnp.int32).at[0].set(jnp.where(feasible, root.col4row[:R], -1))

    def within(c):
        return jnp.isfinite(c) & (c - root_cost <= threshold)

    def rank_next(carry):
        k, node, pool, columns, _ = carry
        merged = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), pool, _split(square, fixed, node))
        _, order = jax.lax.top_k(-merged.cost, capacity + 1)
        merged = jax.tree.map(lambda a: a[order], merged)
        head = jax.tree.map(lambda a: a[0], merged)
        found = within(head.cost)
        columns = columns.at[k].set(jnp.where(found, head.solution.col4row[:R], -1))
        return k + 1, head, jax.tree.map(lambda a: a[1:], merged), columns, found

    carry = (jnp.asarray(1, jnp.int32), best, pool, columns, within(root_cost))
    _, _, _, columns, _ = jax.lax.while_loop(lambda c: (c[0] < count) & c[4], rank_next, carry)
    valid = columns[:, 0] >= 0
    return RankedAssignments(columns, assignment_cost(cost, columns), valid)
