"""Ranked assignments by Gibbs sampling, deduplicated (Vo, Vo and Hoang, IEEE T-SP 2017).

The target is the distribution p(a) proportional to exp(-cost(a) / T) over
the assignments a of `cost (R, C)` (R <= C, +inf forbids a pair). Each chain
starts from the optimal assignment and sweeps the rows in order; a row's
conditional, given the columns of the other rows, is proportional to
exp(-cost[r, c] / T) over the columns c that no other row holds (its own column
included, so a chain never leaves the feasible set). The state after each
sweep is a candidate; the distinct candidates are ranked
by cost and the `count` cheapest returned, with the same threshold stop as
`murty`. The first hypothesis is always the optimum; the others are the
cheapest ones the chains visited, so some of the true J best may be missing
(the sampler is approximate, unlike `murty`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float, PRNGKeyArray

from jaxslam.association.ranked import RankedAssignments, assignment_cost, check_positive_int, check_ranking_arguments, optimal_square_solution


def gibbs_assignments(
    key: PRNGKeyArray,
    cost: Float[ArrayLike, "R C"],
    count: int,
    *,
    chains: int = 4,
    sweeps: int = 16,
    temperature: Float[ArrayLike, ""] = 1.0,
    threshold: Float[ArrayLike, ""] = np.inf,
) -> RankedAssignments:
    """Up to `count` (J) distinct cheap assignments of `cost (R, C)`, found by Gibbs sampling.

    `chains` independent chains (run in parallel) of `sweeps` sweeps each
    (static); chains * sweeps candidates besides the optimum. The chains sample
    exp(-cost / temperature): a temperature above 1 visits less likely
    assignments more often. Returns `RankedAssignments` like `murty`; the
    costs are differentiable in `cost`.
    """
    check_ranking_arguments(cost, count, threshold)
    check_positive_int("chains", chains)
    check_positive_int("sweeps", sweeps)
    if np.ndim(temperature) != 0:
        raise ValueError(f"temperature must be a scalar, got shape {np.shape(temperature)}")
    if not isinstance(temperature, jax.core.Tracer) and not float(temperature) > 0.0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    return _gibbs(key, cost, temperature, threshold, count=int(count), chains=int(chains), sweeps=int(sweeps))


@functools.partial(jax.jit, static_argnames=("count", "chains", "sweeps"))
def _gibbs(key, cost, temperature, threshold, *, count, chains, sweeps) -> RankedAssignments:
    cost = jnp.asarray(cost)
    cost = cost.astype(jnp.result_type(cost, jnp.float32))
    fixed = jax.lax.stop_gradient(cost)
    R, C = cost.shape
    start, feasible = optimal_square_solution(fixed)
    start = start.col4row[:R]
    cols = jnp.arange(C)

    def sweep(columns, uniforms):
        def update_row(r, columns):
            held = jnp.zeros((C,), bool).at[columns].set(True) & (cols != columns[r])
            logits = jnp.where(held, -jnp.inf, -fixed[r] / temperature)
            # inverse-CDF draw with one uniform in (0, 1]: held columns add nothing to the CDF
            cdf = jnp.cumsum(jax.nn.softmax(logits))
            pick = jnp.sum(cdf < uniforms[r] * cdf[-1])
            return columns.at[r].set(jnp.minimum(pick, C - 1).astype(jnp.int32))

        columns = jax.lax.fori_loop(0, R, update_row, columns)
        return columns, columns

    def chain(chain_key):
        return jax.lax.scan(sweep, start, 1.0 - jax.random.uniform(chain_key, (sweeps, R), fixed.dtype))[1]

    candidates = jnp.concatenate([start[None], jax.vmap(chain)(jax.random.split(key, chains)).reshape(-1, R)])
    candidate_cost = jnp.where(feasible, assignment_cost(fixed, candidates), jnp.inf)
    # sort by cost, then by columns: equal assignments become neighbours
    order = jnp.lexsort(tuple(candidates.T[::-1]) + (candidate_cost,))
    candidates, candidate_cost = candidates[order], candidate_cost[order]
    repeated = jnp.concatenate([jnp.zeros((1,), bool), jnp.all(candidates[1:] == candidates[:-1], axis=1)])
    keep = ~repeated & jnp.isfinite(candidate_cost) & (candidate_cost - candidate_cost[0] <= threshold)
    rank = jnp.cumsum(keep) - 1
    slot = jnp.where(keep & (rank < count), rank, count)
    columns = jnp.full((count, R), -1, jnp.int32).at[slot].set(candidates, mode="drop")
    valid = columns[:, 0] >= 0
    return RankedAssignments(columns, assignment_cost(cost, columns), valid)
