"""EKF-SLAM with unknown data association: known labels, nearest neighbour and
JCBB (Neira and Tardos 2001) on simulated and real data.

1. `webmap` (Bailey's world, clutter-free, Bailey's gates 4 / 25), R runs:
   position RMSE, pose ANEES, the fraction of observations given the right
   landmark (a first sighting declared new counts as right), the fraction
   paired with a wrong one, the fraction of true-landmark detections labelled
   right and of clutter points paired with a landmark, landmarks created,
   wall time.
2. `webmap_clutter` (P_D = 0.9, Poisson clutter of 5 per scan): the same,
   with tentative landmarks (deleted at their first miss until matched twice).
3. Victoria Park, the whole run, NN and JCBB (tentative landmarks, confirmed
   after two matches, 700 map slots): trajectory and map over the GPS fixes, the RMSE of the positions at the GPS times after the best-fit rigid
   transform, landmarks mapped, wall time.

Writes into --out: association_<scenario>.json per part, victoria_park.png,
victoria_park.json; finished chunks of runs are kept under --out/runs (an
interrupted study run again resumes).

    python experiments/association_study.py --quick --out results/association
    python experiments/association_study.py --out results/association
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

from jaxslam import files, mc
from jaxslam.analysis import rigid_alignment
from jaxslam.datasets.victoria_park import load_victoria_park
from jaxslam.filters.ekf_association import AssociationConfig
from jaxslam.filters.registry import make_filter
from jaxslam.plotting import legend_outside, new_figure, save_png
from jaxslam.sim import get_scenario

METHODS = ("known", "nn", "jcbb")


def association_for(method: str, scenario, tentative: bool):
    """The filter's `association` option: "known" or a config with the scenario's gates."""
    if method == "known":
        return "known"
    accept, new = scenario.gates if scenario.gates is not None else (None, None)
    gates = {k: v for k, v in (("gate_accept", accept), ("gate_new", new)) if v is not None}
    return AssociationConfig(method=method, confirm_after=2 if tentative else 0, **gates)


def simulated_study(scenario, runs, *, seed, chunk, out, tentative, progress):
    """Table row per method on `scenario`."""
    table = {}
    for method in METHODS:
        capacity = len(scenario.landmarks) * (1 if method == "known" else 3)
        association = association_for(method, scenario, tentative)
        filt, params = make_filter("ekf", scenario.motion, scenario.sensor, capacity, scenario.dt, scenario.control_cov, scenario.meas_cov, association=association)
        fingerprint = {"scenario": scenario.name, "steps": scenario.steps, "runs": runs, "seed": seed, "association": str(association), "capacity": capacity}
        t0 = time.perf_counter()
        result = mc.run_monte_carlo(
            filt,
            params,
            mc.scenario_source(scenario, jax.random.PRNGKey(seed)),
            runs,
            initial_cov=scenario.initial_cov,
            chunk=chunk,
            out_dir=os.path.join(out, "runs", scenario.name, method),
            fingerprint=fingerprint,
            progress=progress,
            num_landmarks=capacity,
        )
        wall = time.perf_counter() - t0
        s = mc.summarize(result, filter_name="ekf", scenario=scenario.name, wall_s=wall)
        row = {k: s[k] for k in ("pos_rmse_m", "heading_rmse_deg", "anees_pose", "anees_pose_bounds", "frac_inside_pose", "anis", "overflow_observations")}
        row["association_accuracy"] = s.get("association_accuracy", 1.0)
        row["association_mispaired"] = s.get("association_mispaired", 0.0)
        row["association_accuracy_detections"] = s.get("association_accuracy_detections", 1.0)
        row["clutter_paired"] = s.get("clutter_paired", 0.0)
        row["landmarks_created"] = s.get("landmarks_created", s["landmarks_active_final_mean"])
        row["landmarks_final"] = s["landmarks_active_final_mean"]
        row["truncated_scans"] = s.get("association_truncated_scans", 0)
        row["wall_s"] = wall
        table[method] = row
        print(f"  {scenario.name} {method}: done in {wall:.1f} s", flush=True)
    print(f"{scenario.name}: {runs} runs x {scenario.steps} steps (P_D {scenario.detection_prob}, clutter {scenario.clutter_rate}/scan)")
    print(f"  {'assoc':<6}{'pos RMSE':>10}{'ANEES':>8}{'right':>9}{'mispaired':>11}{'det. right':>12}{'clutter paired':>16}{'created':>9}{'final':>7}{'time [s]':>10}")
    for method, r in table.items():
        print(
            f"  {method:<6}{r['pos_rmse_m']:>10.3f}{r['anees_pose']:>8.2f}{100 * r['association_accuracy']:>8.2f}%"
            f"{100 * r['association_mispaired']:>10.2f}%{100 * r['association_accuracy_detections']:>11.2f}%{100 * r['clutter_paired']:>15.2f}%"
            f"{r['landmarks_created']:>9.1f}{r['landmarks_final']:>7.1f}{r['wall_s']:>10.1f}"
        )
    return table


def victoria_park(methods, *, capacity, steps, confirm_after, out):
    """Whole-run NN / JCBB EKF-SLAM on Victoria Park against GPS; landmarks are
    tentative until matched `confirm_after` times (0: no tentative stage)."""
    data, meta, gps = load_victoria_park(steps=steps)
    results = {}
    fig, (ax,) = new_figure(10.0, 8.0)
    for i, method in enumerate(methods):
        acfg = AssociationConfig(method=method, confirm_after=confirm_after)
        filt, params = make_filter("ekf", meta.motion, meta.sensor, capacity, data.dt, np.diag(np.square([meta.noise["sigma_v"], meta.noise["sigma_w"]])), np.diag(np.square([meta.noise["sigma_r"], meta.noise["sigma_b"]])), association=acfg)
        t0 = time.perf_counter()
        result = mc.run_monte_carlo(filt, params, mc.data_source(data), 1, initial_cov=meta.initial_cov, progress=False, num_landmarks=capacity)
        wall = time.perf_counter() - t0
        pos = result.pose_mean[0, :, :2]
        at = gps.step
        gps_local = rigid_alignment(gps.xy, pos[at]).aligned  # GPS into the vehicle's start frame
        err = np.linalg.norm(pos[at] - gps_local, axis=1)
        lm = result.map_means[0][result.map_active[0]]
        results[method] = {
            "gps_rmse_m": float(np.sqrt(np.mean(err**2))),
            "gps_max_error_m": float(err.max()),
            "landmarks_mapped": int(result.map_active[0].sum()),
            "landmarks_created": int(result.landmarks_created[0]),
            "overflow_observations": int(result.overflow[0]),
            "association": str(acfg),
            "truncated_scans": int(result.association_truncated[0]),
            "wall_s": wall,
        }
        print(f"  victoria park {method}: GPS RMSE {results[method]['gps_rmse_m']:.2f} m, {results[method]['landmarks_mapped']} landmarks, {wall:.1f} s", flush=True)
        if i == 0:
            ax.plot(gps_local[:, 0], gps_local[:, 1], ".", ms=1.5, color="0.5", label="GPS (rigidly aligned)")
        ax.plot(pos[:, 0], pos[:, 1], lw=0.8, label=f"EKF-SLAM {method} trajectory")
        ax.plot(lm[:, 0], lm[:, 1], "+", ms=4, label=f"{method} landmarks ({len(lm)})")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"EKF-SLAM {' / '.join(methods)} on Victoria Park, one run: {data.steps} steps, {meta.extra['scans_kept']} scans")
    legend_outside(ax, fontsize=8)
    path = save_png(fig, os.path.join(out, "victoria_park.png"), dpi=150)
    info = {"steps": data.steps, "scans": meta.extra["scans_kept"], "capacity": capacity, "noise": meta.noise, "gps_fixes": int(gps.step.size), "results": results, "figure": path}
    files.write_json(os.path.join(out, "victoria_park.json"), info)
    return info


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=None, help="Monte-Carlo runs per simulated study (default 50, quick 4)")
    p.add_argument("--steps", type=int, default=None, help="steps per simulated run (default: the whole loop; quick 2000)")
    p.add_argument("--vp-steps", type=int, default=None, help="Victoria Park steps (default: the whole run; quick 8000)")
    p.add_argument("--vp-capacity", type=int, default=700, help="Victoria Park map slots")
    p.add_argument("--vp-confirm-after", type=int, default=2, help="Victoria Park: a landmark is tentative (deleted at its first miss) until matched this many times (0: off)")
    p.add_argument("--parts", default="webmap,webmap_clutter,victoria_park", help="comma-separated parts to run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=25)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="results/association")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    os.makedirs(args.out, exist_ok=True)
    runs = args.runs or (4 if args.quick else 50)
    steps = args.steps or (2000 if args.quick else None)
    parts = args.parts.split(",")
    unknown = set(parts) - {"webmap", "webmap_clutter", "victoria_park"}
    if unknown:
        raise SystemExit(f"unknown parts {sorted(unknown)}")
    for name in ("webmap", "webmap_clutter"):
        if name in parts:
            scenario = get_scenario(name, steps=steps)
            table = simulated_study(scenario, runs, seed=args.seed, chunk=args.chunk, out=args.out, tentative=scenario.clutter_rate > 0, progress=not args.no_progress)
            files.write_json(os.path.join(args.out, f"association_{name}.json"), {"scenario": name, "runs": runs, "steps": scenario.steps, "noise": scenario.noise(), "gates": scenario.gates, "table": table})
    if "victoria_park" in parts:
        vp_steps = args.vp_steps or (8000 if args.quick else None)
        victoria_park(("nn", "jcbb"), capacity=args.vp_capacity, steps=vp_steps, confirm_after=args.vp_confirm_after, out=args.out)


if __name__ == "__main__":
    main()
