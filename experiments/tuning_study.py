"""Gradient-based noise tuning studies of EKF-SLAM.

1. Recovery on simulated data: `bench` (50 runs, 500 steps) generated with
   known sigmas; start at 5x and at 0.2x the true sigma_v, sigma_w, sigma_r,
   sigma_b and fit by `nll`; report the recovered values, their relative
   errors and the pose ANEES of the tuned filter against its bounds.
2. Real data: MRCLAM Dataset 6, tune on robot 1 by `nll`, evaluate on robots
   2-5: position RMSE against Vicon and ANEES/ANIS before and after. The
   evaluated EKF leaves out observations beyond an innovation gate (99.9 %):
   some barcodes are misread, and one such observation can break a filter;
   the fit sees every observation (a gated likelihood favours small noise).
3. Gradient correctness: jax.grad of nll against central differences.
4. Cost: value-and-gradient of nll over R runs x T steps against the forward pass.

Writes tuning_study.json and PNGs into --out. --quick runs tiny sizes;
--parts runs a selection (e.g. `--parts mrclam`).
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

from jaxslam import files, mc, plotting
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario, simulate
from jaxslam.tuning.fit import value_and_grad_forward
from jaxslam.tuning import fit, get_objective, make_batch, noise_covariances, noise_parameterisation

MRCLAM_DEFAULT = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "mrclam", "dataset6")


def _filter(motion, sensor, num_landmarks, dt, natural, innovation_gate=None, derivative="reverse"):
    q, r = (np.asarray(a) for a in noise_covariances({k: jnp.asarray(v) for k, v in natural.items()}))
    return make_filter("ekf", motion, sensor, num_landmarks, dt, q, r, innovation_gate=innovation_gate, derivative=derivative)


def _evaluate(motion, sensor, num_landmarks, data, natural, initial_cov):
    filt, params = _filter(motion, sensor, num_landmarks, data.dt, natural)
    res = mc.run_monte_carlo(filt, params, mc.data_source(data), data.runs, initial_cov=initial_cov, chunk=min(25, data.runs), progress=False)
    s = mc.summarize(res, filter_name="ekf", scenario="", wall_s=0.0)
    return {k: s[k] for k in ("pos_rmse_m", "heading_rmse_deg", "anees_pose", "anees_pose_bounds", "frac_inside_pose", "anis", "frac_inside_nis") if k in s}


def recovery(args, out, previous=None):
    """Fits from each of args.scales times the true sigmas; the fits of other
    scales in `previous` (an earlier report's entry of the same study) are kept."""
    s = get_scenario("bench", steps=args.steps)
    data = simulate(s, args.runs, jax.random.PRNGKey(10))
    truth = s.noise()
    built = _filter(s.motion, s.sensor, len(s.landmarks), s.dt, truth)
    objective = functools.partial(get_objective("nll"), *built, initial_cov=s.initial_cov)
    same = previous is not None and (previous.get("runs"), previous.get("steps"), previous.get("truth")) == (args.runs, args.steps, truth)
    rows = dict(previous["fits"]) if same else {}
    for scale in args.scales:
        init = {k: v * scale for k, v in truth.items()}
        t0 = time.perf_counter()
        res = fit(lambda p, b: objective(p, b), noise_parameterisation(), init, data, key=jax.random.PRNGKey(11), steps=args.fit_steps, learning_rate=0.1, progress=not args.no_progress)
        wall = time.perf_counter() - t0
        rel = {k: res.params[k] / truth[k] - 1.0 for k in truth}
        rows[f"x{scale:g}"] = {"initial": init, "tuned": res.params, "relative_error": rel, "max_abs_relative_error": max(abs(v) for v in rel.values()), "evaluation": _evaluate(s.motion, s.sensor, len(s.landmarks), data, res.params, s.initial_cov), "wall_s": wall, "steps": len(res.history)}
        plotting.plot_tuning(os.path.join(out, f"recovery_x{scale:g}.png"), res.history, res.trajectory, truth=truth, title=f"ekf nll on {s.name}, {args.runs} runs, from {scale:g}x the simulated sigmas")
        print(f"recovery from {scale:g}x: " + ", ".join(f"{k} {res.params[k]:.4g} ({100 * rel[k]:+.1f} %)" for k in truth) + f"; {wall:.0f} s")
    return {"truth": truth, "runs": args.runs, "steps": args.steps, "fits": rows}


def _mrclam_summaries(motion, sensor, num_landmarks, data, natural, initial_cov, robots, innovation_gate):
    """EKF-SLAM of every run of `data` with the noise `natural`: the summary
    over all runs ("all", as `_evaluate`) and per robot (with the median and
    90th percentile of the heading error [deg], and the observations the
    innovation gate left out); the per-step ANEES over the runs."""
    filt, params = _filter(motion, sensor, num_landmarks, data.dt, natural, innovation_gate)
    res = mc.run_monte_carlo(filt, params, mc.data_source(data), data.runs, initial_cov=initial_cov, chunk=data.runs, progress=False)
    keys = ("pos_rmse_m", "heading_rmse_deg", "anees_pose", "anees_pose_bounds", "frac_inside_pose", "anis", "frac_inside_nis", "observations_gated")

    def summary(sel):
        part = mc.StudyResult(*(a[sel] if isinstance(a, np.ndarray) else a for a in res))
        s = mc.summarize(part, filter_name="ekf", scenario="", wall_s=0.0)
        out = {k: s[k] for k in keys if k in s}
        heading = np.degrees(np.abs(np.angle(np.exp(1j * (part.pose_mean[..., 2] - part.truth_pose[..., 2])))))
        out.update(heading_err_median_deg=float(np.median(heading)), heading_err_p90_deg=float(np.percentile(heading, 90)))
        return out

    per_robot = {f"robot{r}": summary(slice(i, i + 1)) for i, r in enumerate(robots)}
    return {"all": summary(slice(None)), **per_robot}, np.nanmean(res.nees_pose, axis=0)


def mrclam(args, out):
    """Tune the four sigmas by `nll` on Robot 1 of the MRCLAM folder, from the
    loader's hand-set values; evaluate both on Robot 1 and on Robots 2-5, with
    the innovation gate (`--mrclam-gate`) and without ("ungated").

    The fit sees every observation unless `--mrclam-fit-gate` is given: an
    observation the gate leaves out drops out of the likelihood, so that a
    gated fit pays nothing for the observations it gates away and is drawn
    to noise that is too small."""
    from jaxslam.datasets import load_mrclam
    from jaxslam.datasets.mrclam import ODOMETRY_DELAY, TURN_SPEED_LOSS

    if not os.path.isdir(args.mrclam):
        print(f"MRCLAM folder {args.mrclam} not found; skipping the real-data study", file=sys.stderr)
        return None
    corrections = {"odometry_delay": ODOMETRY_DELAY, "turn_speed_loss": TURN_SPEED_LOSS} if args.mrclam_corrections else {"odometry_delay": 0.0, "turn_speed_loss": 0.0}
    train_robots, test_robots = [1], [2, 3, 4, 5]
    train, meta, train_report = load_mrclam(args.mrclam, robot=train_robots, steps=args.mrclam_steps, **corrections)
    test, _, test_report = load_mrclam(args.mrclam, robot=test_robots, steps=args.mrclam_steps, **corrections)
    L = train.landmarks.shape[1]
    gate = args.mrclam_gate if args.mrclam_gate > 0 else None
    fit_gate = args.mrclam_fit_gate if args.mrclam_fit_gate > 0 else None
    built = _filter(meta.motion, meta.sensor, L, train.dt, meta.noise, fit_gate)
    objective = functools.partial(get_objective("nll"), *built, initial_cov=meta.initial_cov)
    t0 = time.perf_counter()
    res = fit(lambda p, b: objective(p, b), noise_parameterisation(), meta.noise, train, key=jax.random.PRNGKey(12), steps=args.mrclam_fit_steps, learning_rate=0.05, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    plotting.plot_tuning(os.path.join(out, "mrclam_tuning.png"), res.history, res.trajectory, title=f"ekf nll on MRCLAM, robots {'+'.join(map(str, train_robots))}")
    result = {
        "folder": os.path.basename(os.path.normpath(args.mrclam)),
        "hand_set": meta.noise,
        "tuned": res.params,
        "nll_hand_set": res.history[0],
        "nll_last_step": res.history[-1],
        "fit_steps": len(res.history),
        "wall_s": wall,
        "train_robots": train_robots,
        "test_robots": test_robots,
        "odometry_corrections": corrections,
        "innovation_gate": gate,
        "fit_innovation_gate": fit_gate,
        "initial_cov_diag": np.diag(meta.initial_cov).tolist(),
        "train_steps": train.steps,
        "test_steps": test.steps,
        "test_t0": test_report["t0"],
        "train_t0": train_report["t0"],
        "dt": train.dt,
    }
    for name, data, robots in (("train", train, train_robots), ("test", test, test_robots)):
        before, anees_before = _mrclam_summaries(meta.motion, meta.sensor, L, data, meta.noise, meta.initial_cov, robots, gate)
        after, anees_after = _mrclam_summaries(meta.motion, meta.sensor, L, data, res.params, meta.initial_cov, robots, gate)
        result[name] = {"before": before, "after": after}
        if gate is not None:
            result[name]["before_ungated"] = _mrclam_summaries(meta.motion, meta.sensor, L, data, meta.noise, meta.initial_cov, robots, None)[0]
            result[name]["after_ungated"] = _mrclam_summaries(meta.motion, meta.sensor, L, data, res.params, meta.initial_cov, robots, None)[0]
        lo, hi = before["all"]["anees_pose_bounds"]
        t = data.dt * np.arange(1, data.steps + 1)
        plotting.plot_anees_comparison(os.path.join(out, f"mrclam_anees_{name}.png"), t, {"hand-set": anees_before, "tuned": anees_after}, (lo, hi), ylabel="pose ANEES", title=f"ekf on MRCLAM {name}, robots {'+'.join(map(str, robots))} ({data.runs} runs)")
    print(f"MRCLAM: hand-set {meta.noise} -> tuned {res.params} ({len(res.history)} steps, {wall:.0f} s)")
    for name in ("train", "test"):
        for when in result[name]:
            a = result[name][when]["all"]
            print(f"  {name} {when}: position RMSE {a['pos_rmse_m']:.3f} m, heading error median {a['heading_err_median_deg']:.2f} deg, ANEES {a['anees_pose']:.2f}, ANIS {a['anis']:.2f}")
    return result


def gradient_check(args):
    s = get_scenario("bench", steps=30)
    data = simulate(s, 3, jax.random.PRNGKey(13))
    built = _filter(s.motion, s.sensor, len(s.landmarks), s.dt, s.noise())
    batch = make_batch(data, np.arange(3), jax.random.PRNGKey(0))
    p = noise_parameterisation()
    free, frozen = p.unconstrain({k: 1.5 * v for k, v in s.noise().items()})
    f = lambda u: get_objective("nll")(*built, p.constrain(u, frozen), batch, s.initial_cov)  # noqa: E731
    grad = jax.grad(f)(free)
    rel = {}
    for k in free:
        eps = 1e-5
        fd = (f(dict(free, **{k: free[k] + eps})) - f(dict(free, **{k: free[k] - eps}))) / (2 * eps)
        rel[k] = abs(float(grad[k]) - float(fd)) / max(abs(float(fd)), 1e-12)
    print("gradient check, relative error vs central differences: " + ", ".join(f"{k} {v:.1e}" for k, v in rel.items()))
    return rel


def cost(args):
    """Seconds of the forward pass and of one value-and-gradient of nll in forward
    mode (the EKF's derivative="any") and in reverse mode (its default
    derivative) over cost_runs x cost_steps of `bench`. Each of `repeats`
    rounds times the three in turn, so that a load drifting on a shared machine
    touches them alike; reports the medians of the times and of the rounds'
    ratios, and the ratios of the fastest rounds (the least disturbed)."""
    s = get_scenario("bench", steps=args.cost_steps)
    data = simulate(s, args.cost_runs, jax.random.PRNGKey(14))
    batch = make_batch(data, np.arange(args.cost_runs), jax.random.PRNGKey(0))
    p = noise_parameterisation()
    free, frozen = p.unconstrain(s.noise())

    def nll(derivative):
        built = _filter(s.motion, s.sensor, len(s.landmarks), s.dt, s.noise(), derivative=derivative)
        return lambda u, b: get_objective("nll")(*built, p.constrain(u, frozen), b, s.initial_cov)

    f = nll("reverse")
    fns = {"forward_s": jax.jit(f), "value_and_grad_s": jax.jit(value_and_grad_forward(nll("any"))), "value_and_grad_reverse_s": jax.jit(jax.value_and_grad(f))}
    for fn in fns.values():
        jax.block_until_ready(fn(free, batch))
    rounds = []
    for _ in range(args.repeats):
        row = {}
        for name, fn in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(free, batch))
            row[name] = time.perf_counter() - t0
        rounds.append(row)
    times = {name: float(np.median([r[name] for r in rounds])) for name in fns}
    times["ratio"] = float(np.median([r["value_and_grad_s"] / r["forward_s"] for r in rounds]))
    times["ratio_reverse_mode"] = float(np.median([r["value_and_grad_reverse_s"] / r["forward_s"] for r in rounds]))
    fastest = {name: min(r[name] for r in rounds) for name in fns}
    times["ratio_of_fastest"] = fastest["value_and_grad_s"] / fastest["forward_s"]
    times["ratio_of_fastest_reverse_mode"] = fastest["value_and_grad_reverse_s"] / fastest["forward_s"]
    times.update(runs=args.cost_runs, steps=args.cost_steps, rounds=args.repeats)
    print(f"cost over {args.cost_runs} runs x {args.cost_steps} steps: forward {times['forward_s']:.3f} s, value+grad {times['value_and_grad_s']:.3f} s (forward mode, ratio {times['ratio']:.2f}), {times['value_and_grad_reverse_s']:.3f} s (reverse mode, ratio {times['ratio_reverse_mode']:.2f}); medians of {args.repeats} rounds, fastest rounds' ratios {times['ratio_of_fastest']:.2f} and {times['ratio_of_fastest_reverse_mode']:.2f}")
    return times


def _write_entry(path, key, value, quick):
    """Set one entry of the JSON report at `path`, keeping the entries on disk
    (those of another study running at the same time included); written
    atomically as strict JSON (NaN and infinities as null)."""
    report = {}
    if os.path.exists(path):
        with open(path) as f:
            report = json.load(f)
    report.update({"quick": quick, key: value})
    # values JSON has no type for (JAX and NumPy scalars) are written as floats
    files.write_json(path, json.loads(json.dumps(report, default=float)))


PARTS = ("gradient", "cost", "recovery", "mrclam")
"""The study's parts, in the order they run; each writes its entry of tuning_study.json."""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="results/tuning_study")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS), help="parts to run (default: all); the JSON keeps the entries of the others, also those another run of the study writes meanwhile")
    ap.add_argument("--scales", type=float, nargs="+", default=[5.0, 0.2], help="recovery: start the fits at these multiples of the true sigmas (default 5 0.2)")
    ap.add_argument("--mrclam", default=MRCLAM_DEFAULT, help="MRCLAM data-set folder")
    ap.add_argument("--mrclam-steps", type=int, default=None, help="grid steps of each MRCLAM run (default: the whole span; --quick: 3000)")
    ap.add_argument("--mrclam-fit-steps", type=int, default=None, help="optimiser steps of the MRCLAM tuning (default: 300; --quick: 20)")
    ap.add_argument("--mrclam-gate", type=float, default=13.82, help="MRCLAM: innovation gate of the EKF (squared Mahalanobis, 2 dof; default 13.82 = 99.9 %%, turns away misread barcodes; 0: off)")
    ap.add_argument("--mrclam-fit-gate", type=float, default=0.0, help="MRCLAM: innovation gate during the fit (default 0: off, the fit sees every observation)")
    ap.add_argument("--mrclam-raw-odometry", dest="mrclam_corrections", action="store_false", help="take the MRCLAM odometry records as they are (no delay, no turn speed loss)")
    ap.add_argument("--cost-rounds", type=int, default=None, help="cost: rounds of timing (default 7; --quick: 2)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    q = args.quick
    args.runs, args.steps, args.fit_steps = (6, 100, 20) if q else (50, 500, 300)
    if args.mrclam_steps is None:
        args.mrclam_steps = 3000 if q else None
    if args.mrclam_fit_steps is None:
        args.mrclam_fit_steps = args.fit_steps
    args.cost_runs, args.cost_steps = (10, 100) if q else (100, 1000)
    args.repeats = args.cost_rounds if args.cost_rounds is not None else (2 if q else 7)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "tuning_study.json")
    earlier = {}
    if os.path.exists(path):
        with open(path) as f:
            earlier = json.load(f)
    runners = {
        "gradient": ("gradient_check_relative_error", lambda: gradient_check(args)),
        "cost": ("cost", lambda: cost(args)),
        "recovery": ("recovery", lambda: recovery(args, args.out, earlier.get("recovery"))),
        "mrclam": ("mrclam", lambda: mrclam(args, args.out)),
    }
    for part in PARTS:
        if part in args.parts:
            key, run = runners[part]
            result = run()
            if result is not None:  # None: skipped (no data), an earlier entry stays
                _write_entry(path, key, result, quick=q)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
