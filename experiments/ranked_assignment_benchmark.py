"""Murty against the Gibbs sampler on PHD-SLAM assignment problems: time per call and missed hypotheses.

Each problem is the cost matrix `phd_assignment_costs` of M map components
in view against K measurement slots (the measurement-driven importance
density of RB-PHD-SLAM): predicted measurements uniform in a 100 x 100 box,
each component detected with P_D = 0.9 (measurement = prediction + N(0,
sigma^2 I)), the remaining slots clutter uniform in the box (intensity 1 /
box area per slot), weights uniform in (0.5, 1), gate chi2 = 41.4 (the
reference's gate). `sigma` sets how ambiguous the problems are (1: most
components have one measurement in their gate; 8: several).

Murty (J = 50, stop at hypotheses 1e3 times less likely than the best, as
PHD-SLAM 3.0) is exact; for the Gibbs sampler (chains x sweeps, temperature)
the table gives the share of Murty's hypotheses it misses, the share of
problems where it misses at least one, and the mean share of the hypotheses' weight exp(-cost) (normalised over
Murty's hypotheses) that it misses: what matters to a mixture built from them.
Times are per problem, from one compiled call vmapped over
`--batch` problems (the way the filter calls it, over particles and runs),
after a compile call; the median of `--repeats` calls. Writes
ranked_assignment_benchmark.json into --out.

    python experiments/ranked_assignment_benchmark.py [--quick] [--out DIR] [--batch B] [--dtype f32|f64]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam import files
from jaxslam.association import gibbs_assignments, murty, phd_assignment_costs

COUNT = 50
THRESHOLD = float(np.log(1e3))
GATE = 41.4
BOX = 100.0
FULL = dict(sizes=[(5, 5), (10, 10), (20, 20)], sigmas=[1.0, 8.0], gibbs=[(8, 16, 1.0), (16, 64, 3.0)])
QUICK = dict(sizes=[(5, 5), (10, 10)], sigmas=[1.0, 8.0], gibbs=[(8, 16, 1.0), (8, 16, 3.0)])


def problems(rng: np.random.Generator, batch: int, M: int, K: int, sigma: float) -> dict:
    """Inputs of `phd_assignment_costs` for `batch` random scans (see the module docstring)."""
    predicted = rng.uniform(0, BOX, size=(batch, M, 2))
    detected = rng.random((batch, M)) < 0.9
    z = rng.uniform(0, BOX, size=(batch, K, 2))  # clutter, overwritten by the detections
    for b in range(batch):
        seen = np.flatnonzero(detected[b])[:K]
        z[b, : len(seen)] = predicted[b, seen] + sigma * rng.normal(size=(len(seen), 2))
    d2 = np.sum((z[:, None] - predicted[:, :, None]) ** 2, axis=-1) / sigma**2
    return dict(
        log_likelihood=-0.5 * d2 - np.log(2 * np.pi * sigma**2),
        in_gate=d2 <= GATE,
        log_weight=np.log(rng.uniform(0.5, 1.0, size=(batch, M))),
        detection=np.full((batch, M), 0.9),
        clutter=np.full((batch, K), 1.0 / BOX**2),
        component_mask=np.ones((batch, M), bool),
        measurement_mask=np.ones((batch, K), bool),
    )


def per_problem_ms(fn, args, batch: int, repeats: int) -> float:
    """Median milliseconds per problem of the compiled `fn(*args)` over `repeats` calls."""
    jax.block_until_ready(fn(*args))
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        seconds.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(seconds)) / batch


def missed(exact, approximate) -> tuple[float, float, float]:
    """Share of the exact hypotheses absent from the approximate ones, share of problems with
    any absent, and mean share of the exact hypotheses' weight exp(-cost) that is absent."""
    absent, total, problems_missing, weight_missing = 0, 0, 0, 0.0
    for b in range(exact.valid.shape[0]):
        got = {tuple(a) for a in approximate.columns[b][approximate.valid[b]]}
        costs = exact.cost[b][exact.valid[b]]
        weights = np.exp(-(costs - costs.min()))
        lost = np.array([tuple(a) not in got for a in exact.columns[b][exact.valid[b]]])
        absent += lost.sum()
        total += lost.size
        problems_missing += lost.any()
        weight_missing += weights[lost].sum() / weights.sum()
    problems = exact.valid.shape[0]
    return absent / max(total, 1), problems_missing / problems, weight_missing / problems


def measure(M: int, K: int, sigma: float, gibbs: list, batch: int, repeats: int, dtype, seed: int = 0) -> list[dict]:
    """One row for Murty and one per Gibbs setting (chains, sweeps) on `batch` problems of size (M, K)."""
    inputs = {k: jnp.asarray(v, dtype if v.dtype == np.float64 else None) for k, v in problems(np.random.default_rng(seed), batch, M, K, sigma).items()}
    costs = jax.jit(jax.vmap(phd_assignment_costs))(**inputs)
    keys = jax.random.split(jax.random.PRNGKey(seed), batch)
    ranked = jax.jit(jax.vmap(lambda c: murty(c, COUNT, threshold=THRESHOLD)))
    exact = jax.tree.map(np.asarray, ranked(costs))
    base = dict(M=M, K=K, sigma=sigma, batch=batch, mean_hypotheses=float(exact.valid.sum(1).mean()))
    rows = [dict(base, method="murty", ms_per_problem=per_problem_ms(ranked, (costs,), batch, repeats), missed_share=0.0, problems_missing=0.0, weight_missing=0.0)]
    for chains, sweeps, temperature in gibbs:
        sampled = jax.jit(jax.vmap(lambda k, c: gibbs_assignments(k, c, COUNT, chains=chains, sweeps=sweeps, temperature=temperature, threshold=THRESHOLD)))
        share, any_missing, weight = missed(exact, jax.tree.map(np.asarray, sampled(keys, costs)))
        ms = per_problem_ms(sampled, (keys, costs), batch, repeats)
        rows.append(dict(base, method=f"gibbs {chains}x{sweeps} T{temperature:g}", ms_per_problem=ms, missed_share=share, problems_missing=any_missing, weight_missing=weight))
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two sizes, one Gibbs setting")
    parser.add_argument("--out", default="results/ranked_assignment", help="output folder")
    parser.add_argument("--batch", type=int, default=16, help="problems per vmapped call")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per measurement")
    parser.add_argument("--dtype", choices=["f32", "f64"], default="f32")
    args = parser.parse_args(argv)
    if args.batch < 1 or args.repeats < 1:
        parser.error("--batch and --repeats must be positive")
    if args.dtype == "f64":
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if args.dtype == "f64" else jnp.float32
    plan = QUICK if args.quick else FULL
    rows = []
    print(f"{'M':>3} {'K':>3} {'sigma':>5} {'method':<18} {'ms/problem':>10} {'hyp':>5} {'missed':>7} {'probs':>6} {'weight':>8}")
    for M, K in plan["sizes"]:
        for sigma in plan["sigmas"]:
            for row in measure(M, K, sigma, plan["gibbs"], args.batch, args.repeats, dtype):
                rows.append(row)
                print(f"{M:>3} {K:>3} {sigma:>5.1f} {row['method']:<18} {row['ms_per_problem']:>10.3f} {row['mean_hypotheses']:>5.1f} {row['missed_share']:>7.1%} {row['problems_missing']:>6.1%} {row['weight_missing']:>8.2%}", flush=True)
    os.makedirs(args.out, exist_ok=True)
    meta = dict(count=COUNT, threshold=THRESHOLD, gate=GATE, dtype=args.dtype, backend=jax.default_backend(), device=str(jax.devices()[0]))
    files.write_json(os.path.join(args.out, "ranked_assignment_benchmark.json"), dict(meta=meta, rows=rows))


if __name__ == "__main__":
    main()
