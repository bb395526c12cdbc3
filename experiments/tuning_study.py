"""Gradient-based noise tuning studies of EKF-SLAM.

1. Recovery on simulated data: `bench` (50 runs, 500 steps) generated with
   known sigmas; start at 5x and at 0.2x the true sigma_v, sigma_w, sigma_r,
   sigma_b and fit by `nll`; report the recovered values, their relative
   errors and the pose ANEES of the tuned filter against its bounds.
2. Real data: MRCLAM Dataset 6, tune on robot 1 by `nll`, evaluate on robots
   2-5: position RMSE against Vicon and ANEES/ANIS before and after.
3. Gradient correctness: jax.grad of nll against central differences.
4. Cost: value-and-gradient of nll over R runs x T steps against the forward pass.

Writes tuning_study.json and PNGs into --out. --quick runs tiny sizes.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam import mc, plotting
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario, simulate
from jaxslam.tuning.fit import value_and_grad_forward
from jaxslam.tuning import fit, get_objective, make_batch, noise_covariances, noise_parameterisation

MRCLAM_DEFAULT = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "mrclam", "dataset6")


def _spec(motion, sensor, num_landmarks, dt, natural):
    q, r = (np.asarray(a) for a in noise_covariances({k: jnp.asarray(v) for k, v in natural.items()}))
    return make_filter("ekf", motion, sensor, num_landmarks, dt, q, r)


def _evaluate(motion, sensor, num_landmarks, data, natural, initial_cov):
    spec = _spec(motion, sensor, num_landmarks, data.dt, natural)
    res = mc.run_monte_carlo(spec, mc.data_source(data), data.runs, initial_cov=initial_cov, chunk=min(25, data.runs), progress=False)
    s = mc.summarize(res, filter_name="ekf", scenario="", wall_s=0.0)
    return {k: s[k] for k in ("pos_rmse_m", "heading_rmse_deg", "anees_pose", "anees_pose_bounds", "frac_inside_pose", "anis", "frac_inside_nis") if k in s}


def recovery(args, out):
    s = get_scenario("bench", steps=args.steps)
    data = simulate(s, args.runs, jax.random.PRNGKey(10))
    truth = s.noise()
    spec = _spec(s.motion, s.sensor, len(s.landmarks), s.dt, truth)
    objective = functools.partial(get_objective("nll"), spec, initial_cov=s.initial_cov)
    rows = {}
    for scale in (5.0, 0.2):
        init = {k: v * scale for k, v in truth.items()}
        t0 = time.perf_counter()
        res = fit(lambda p, b: objective(p, b), noise_parameterisation(), init, data, key=jax.random.PRNGKey(11), steps=args.fit_steps, learning_rate=0.1, progress=not args.no_progress)
        wall = time.perf_counter() - t0
        rel = {k: res.params[k] / truth[k] - 1.0 for k in truth}
        rows[f"x{scale:g}"] = {"initial": init, "tuned": res.params, "relative_error": rel, "max_abs_relative_error": max(abs(v) for v in rel.values()), "evaluation": _evaluate(s.motion, s.sensor, len(s.landmarks), data, res.params, s.initial_cov), "wall_s": wall, "steps": len(res.history)}
        plotting.plot_tuning(os.path.join(out, f"recovery_x{scale:g}.png"), res.history, res.trajectory, truth=truth)
        print(f"recovery from {scale:g}x: " + ", ".join(f"{k} {res.params[k]:.4g} ({100 * rel[k]:+.1f} %)" for k in truth) + f"; {wall:.0f} s")
    return {"truth": truth, "runs": args.runs, "steps": args.steps, "fits": rows}


def mrclam(args, out):
    from jaxslam.datasets import load_mrclam

    if not os.path.isdir(args.mrclam):
        print(f"MRCLAM folder {args.mrclam} not found; skipping the real-data study", file=sys.stderr)
        return None
    train, meta, _ = load_mrclam(args.mrclam, robot=1, steps=args.mrclam_steps)
    test, _, _ = load_mrclam(args.mrclam, robot=[2, 3, 4, 5], steps=args.mrclam_steps)
    L = train.landmarks.shape[1]
    spec = _spec(meta.motion, meta.sensor, L, train.dt, meta.noise)
    objective = functools.partial(get_objective("nll"), spec, initial_cov=meta.initial_cov)
    t0 = time.perf_counter()
    res = fit(lambda p, b: objective(p, b), noise_parameterisation(), meta.noise, train, key=jax.random.PRNGKey(12), steps=args.fit_steps, learning_rate=0.05, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    plotting.plot_tuning(os.path.join(out, "mrclam_tuning.png"), res.history, res.trajectory)
    result = {"hand_set": meta.noise, "tuned": res.params, "wall_s": wall, "train_robot": 1, "test_robots": [2, 3, 4, 5], "steps": train.steps, "dt": train.dt}
    result["before"] = _evaluate(meta.motion, meta.sensor, L, test, meta.noise, meta.initial_cov)
    result["after"] = _evaluate(meta.motion, meta.sensor, L, test, res.params, meta.initial_cov)
    print(f"MRCLAM: hand-set {meta.noise} -> tuned {res.params}")
    print(f"  robots 2-5 before: {result['before']}\n  after: {result['after']}")
    return result


def gradient_check(args):
    s = get_scenario("bench", steps=30)
    data = simulate(s, 3, jax.random.PRNGKey(13))
    spec = _spec(s.motion, s.sensor, len(s.landmarks), s.dt, s.noise())
    batch = make_batch(data, np.arange(3), jax.random.PRNGKey(0))
    p = noise_parameterisation()
    free, frozen = p.unconstrain({k: 1.5 * v for k, v in s.noise().items()})
    f = lambda u: get_objective("nll")(spec, p.constrain(u, frozen), batch, s.initial_cov)  # noqa: E731
    grad = jax.grad(f)(free)
    rel = {}
    for k in free:
        eps = 1e-5
        fd = (f(dict(free, **{k: free[k] + eps})) - f(dict(free, **{k: free[k] - eps}))) / (2 * eps)
        rel[k] = abs(float(grad[k]) - float(fd)) / max(abs(float(fd)), 1e-12)
    print("gradient check, relative error vs central differences: " + ", ".join(f"{k} {v:.1e}" for k, v in rel.items()))
    return rel


def cost(args):
    s = get_scenario("bench", steps=args.cost_steps)
    data = simulate(s, args.cost_runs, jax.random.PRNGKey(14))
    spec = _spec(s.motion, s.sensor, len(s.landmarks), s.dt, s.noise())
    batch = make_batch(data, np.arange(args.cost_runs), jax.random.PRNGKey(0))
    p = noise_parameterisation()
    free, frozen = p.unconstrain(s.noise())
    f = lambda u, b: get_objective("nll")(spec, p.constrain(u, frozen), b, s.initial_cov)  # noqa: E731
    fwd, vg, vg_rev = jax.jit(f), jax.jit(value_and_grad_forward(f)), jax.jit(jax.value_and_grad(f))
    jax.block_until_ready(fwd(free, batch)), jax.block_until_ready(vg(free, batch)), jax.block_until_ready(vg_rev(free, batch))
    times = {}
    for name, fn in (("forward_s", fwd), ("value_and_grad_s", vg), ("value_and_grad_reverse_s", vg_rev)):
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            jax.block_until_ready(fn(free, batch))
        times[name] = (time.perf_counter() - t0) / args.repeats
    times["ratio"] = times["value_and_grad_s"] / times["forward_s"]
    times["ratio_reverse_mode"] = times["value_and_grad_reverse_s"] / times["forward_s"]
    times.update(runs=args.cost_runs, steps=args.cost_steps)
    print(f"cost over {args.cost_runs} runs x {args.cost_steps} steps: forward {times['forward_s']:.3f} s, value+grad {times['value_and_grad_s']:.3f} s (forward mode, ratio {times['ratio']:.2f}; reverse mode ratio {times['ratio_reverse_mode']:.2f})")
    return times


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="results/tuning_study")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--mrclam", default=MRCLAM_DEFAULT)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    q = args.quick
    args.runs, args.steps, args.fit_steps = (6, 100, 20) if q else (50, 500, 300)
    args.mrclam_steps = 3000 if q else None
    args.cost_runs, args.cost_steps, args.repeats = (10, 100, 2) if q else (100, 1000, 3)
    os.makedirs(args.out, exist_ok=True)
    report = {"quick": q}
    report["gradient_check_relative_error"] = gradient_check(args)
    report["cost"] = cost(args)
    report["recovery"] = recovery(args, args.out)
    report["mrclam"] = mrclam(args, args.out)
    with open(os.path.join(args.out, "tuning_study.json"), "w") as f:
        json.dump(report, f, indent=2, default=float)
    print(f"wrote {os.path.join(args.out, 'tuning_study.json')}")


if __name__ == "__main__":
    main()
