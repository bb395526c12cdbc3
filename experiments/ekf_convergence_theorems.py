"""Convergence and consistency of EKF-SLAM: the theorems of Wang, Huang and
Dissanayake (sec. 1.3.2-1.3.3, Theorems 1.4-1.10, Figs. 1.6-1.9), reproduced with
the library's EKF (`jacobians="ideal"` for Jacobians at the true states,
`"ekf"` for Jacobians at the estimates) against the closed forms of
jaxslam.analysis.bounds.

Set-up: unicycle robot, range-bearing sensor at the vehicle origin, every feature
observed at every step, sensor noise sigma_r = 0.1 m, sigma_b = 1 deg (the
book does not restate its values), the robot at A = (0, 0, 0) with pose
covariance P0 = diag(1 m^2, 1 m^2, p_phi) and its estimate starting at the truth;
features m = (10, 10) m and m' = (25, 5) m. Ellipses are 2-sigma.

  1 (Thm 1.5, Cor 1.1)  stationary robot, one new feature, n updates: the
    feature covariance tends to T P0 T^T (P0 = diag(1, 1, 0.03) and diag(1, 1, 0.001));
  2 (Thm 1.6, Cor 1.2)  two features: their limits differ for p_phi > 0, coincide
    (= robot position covariance) for p_phi = 0;
  3 (Thms 1.7, 1.8)     after the limit at A the robot moves to B and keeps observing:
    the covariance never falls below the bound of Eq. 1.102; one step with control
    noise followed by l observations matches the closed form;
  4 (Thms 1.9, 1.10)    Jacobians at the estimates: the covariance falls below the
    bound (1000 updates at A; and 10^4 at A followed by 500 steps to B);
  5 (Thm 1.4)           every update decreases the covariance, prediction leaves the
    map block unchanged; the map log-determinant never grows on a `bench` run.

Writes fig_1_6.png ... fig_1_9.png, fig_monotonicity.png and theorems.json into --out.

    python experiments/ekf_convergence_theorems.py --quick --out results/theorems
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam import files
from jaxslam.analysis import bounds
from jaxslam.filters import ekf, ekf_linearisation
from jaxslam.models import RangeBearing, Unicycle
from jaxslam.plotting import covariance_ellipse, legend_outside, new_figure, save_png
from jaxslam.sim import get_scenario, simulate
from jaxslam.sim.builders import integrate
from jaxslam.types import Gaussian, Scenario

SIGMA_R, SIGMA_B = 0.1, math.radians(1.0)
POSE_A = np.zeros(3)
FEATURE = np.array([10.0, 10.0])
FEATURE_2 = np.array([25.0, 5.0])
P0_LARGE = np.diag([1.0, 1.0, 0.03])
P0_SMALL = np.diag([1.0, 1.0, 0.001])
N_SIGMA = 2.0


def make_scenario(controls, landmarks, p0):
    """A theorem set-up as a Scenario (noise-free controls): every feature seen at every step."""
    motion = Unicycle()
    controls = np.asarray(controls, float)
    return Scenario(
        name="theorem",
        motion=motion,
        sensor=RangeBearing(),
        landmarks=np.atleast_2d(landmarks),
        controls=controls,
        truth_pose=integrate(motion, POSE_A, controls, 1.0),
        initial_pose=POSE_A,
        initial_cov=np.asarray(p0, float),
        dt=1.0,
        sigma_v=0.0,
        sigma_w=0.0,
        sigma_r=SIGMA_R,
        sigma_b=SIGMA_B,
        max_obs=len(np.atleast_2d(landmarks)),
        truncate_nearest=False,
    )


def filter_runs(scenario, jacobians, runs=1, seed=0, control_std=(0.0, 0.0)):
    """Simulate `runs` runs of `scenario` and filter them with the library's EKF.

    The robot's odometry is noisy (std control_std = (speed [m/s], turn rate
    [rad/s])) only on the steps where it moves; the filter's control covariance
    follows the same schedule, so a stationary robot gains no uncertainty.
    Returns the `EKFRuns` after every step.
    """
    data = simulate(scenario, runs, jax.random.PRNGKey(seed))
    moving = np.any(scenario.controls != 0, axis=1).astype(float)
    std = jnp.asarray(control_std, float)
    noise = jax.random.normal(jax.random.PRNGKey(seed + 1000), data.controls.shape) * std * moving[:, None]
    config = ekf.EKFConfig(scenario.motion, scenario.sensor, len(scenario.landmarks), scenario.dt, jacobians=jacobians)
    params = ekf.EKFParams(jnp.diag(std**2), jnp.asarray(scenario.meas_cov))
    prior = Gaussian(jnp.asarray(scenario.initial_pose), jnp.asarray(scenario.initial_cov))
    truth = {"truth_pose": scenario.truth_pose, "landmarks": scenario.landmarks} if jacobians == "ideal" else {}
    return ekf_linearisation.covariance_runs(params, prior, jnp.asarray(data.controls) + noise, data.observations, config, control_scale=moving, **truth)


def relative_error(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def ellipse(ax, mean, cov, style, label=None, lw=1.0):
    pts = covariance_ellipse(mean, cov, N_SIGMA)
    ax.plot(pts[:, 0], pts[:, 1], style, lw=lw, label=label)


def figure(ncols, nrows, size=(13.0, 9.0)):
    return new_figure(*size, rows=nrows, cols=ncols)


def finish(fig, axes, path):
    for ax in axes:
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        legend_outside(ax, fontsize="x-small")
    return save_png(fig, path, dpi=110)


def estimated_jacobians(out, run=0):
    """A_j used by the EKF's n observations of a stationary robot (n, k, 2, 2): the first
    initialises each feature at the prior pose, observation j >= 2 is linearised at the
    estimate after step j - 2."""
    poses = np.asarray(out.pose_mean[run])
    lms = np.asarray(out.landmark_means[run])
    points = [0] + list(range(poses.shape[0] - 1))
    return np.array([[bounds.feature_jacobian(poses[t], m) for m in lms[t]] for t in points])


def part_stationary(n, seeds, out_dir):
    """Theorems 1.5, 1.6, 1.9 and Corollaries 1.1, 1.2 (Figs. 1.6, 1.7)."""
    r = np.diag([SIGMA_R**2, SIGMA_B**2])
    res = {"one_feature": {}, "two_features": {}, "estimated_jacobians": {}}
    fig6, ax6 = figure(2, 2)
    fig7, ax7 = figure(2, 2)
    n_est = 1000
    for col, (label, p0) in enumerate((("p_phi=0.03", P0_LARGE), ("p_phi=0.001", P0_SMALL))):
        # 1: one feature, Jacobians at the truth
        s = make_scenario(np.zeros((n, 2)), FEATURE, p0)
        out = filter_runs(s, "ideal")
        p_m = out.landmark_covs[0, -1, 0]
        limit = bounds.stationary_covariance(p0, POSE_A, FEATURE)[3:, 3:]
        finite = bounds.stationary_covariance(p0, POSE_A, FEATURE, r, n)[3:, 3:]
        res["one_feature"][label] = {
            "n": n,
            "filter_cov": p_m.tolist(),
            "analytic_limit": limit.tolist(),
            "rel_error_vs_limit": relative_error(p_m, limit),
            "rel_error_vs_closed_form_n": relative_error(p_m, finite),
            "robot_cov_change": float(np.abs(out.pose_cov[0, -1] - p0).max()),
            "position_cov": p0[:2, :2].tolist(),
        }
        # 4: one feature, Jacobians at the estimates (1000 updates), several noise draws
        s_est = make_scenario(np.zeros((n_est, 2)), FEATURE, p0)
        out_e = filter_runs(s_est, "ekf", runs=seeds, seed=1)
        final_cov = out_e.cov[:, -1]
        factors = [bounds.overconfidence(np.asarray(out_e.landmark_covs[i, -1, 0]), limit) for i in range(seeds)]
        heading_ratio = np.sqrt(p0[2, 2] / final_cov[:, 2, 2])
        theory = bounds.stationary_posterior(p0, estimated_jacobians(out_e), r)
        w = bounds.heading_information(estimated_jacobians(out_e)[:, 0], r)
        res["estimated_jacobians"][label] = {
            "updates": n_est,
            "runs": seeds,
            "feature_std_factor_median": float(np.median([f["std_factor"] for f in factors])),
            "feature_std_factor_max": float(np.max([f["std_factor"] for f in factors])),
            "feature_area_ratio_median": float(np.median([f["det_ratio"] for f in factors])),
            "heading_std_factor_median": float(np.median(heading_ratio)),
            "heading_std_deg_prior": math.degrees(math.sqrt(p0[2, 2])),
            "heading_std_deg_after_median": float(np.median(np.degrees(np.sqrt(final_cov[:, 2, 2])))),
            "run0_spurious_heading_information": w,
            "run0_information_sum_rel_error": relative_error(final_cov[0], theory),
        }
        ax = ax6[col]
        ellipse(ax, POSE_A[:2], p0[:2, :2], "k-", "robot position")
        ellipse(ax, FEATURE, limit, "C1--", "limit T P0 T^T", lw=2.0)
        ellipse(ax, np.asarray(out.landmark_means[0, -1, 0]), p_m, "C0-", f"filter, true Jacobians, n={n}")
        ax.plot(*FEATURE, "k+", ms=10)
        ax.set_title(f"({'ab'[col]}) P0 = diag(1, 1, {p0[2, 2]:g}): true-state Jacobians", fontsize="small")
        ax = ax6[2 + col]
        ellipse(ax, POSE_A[:2], p0[:2, :2], "k-", "robot position")
        ellipse(ax, FEATURE, limit, "C1--", "lower bound (limit)", lw=2.0)
        ellipse(ax, np.asarray(out_e.landmark_means[0, -1, 0]), np.asarray(out_e.landmark_covs[0, -1, 0]), "C3-", f"filter, estimated Jacobians, n={n_est}", lw=2.0)
        ax.plot(*FEATURE, "k+", ms=10)
        ax.set_title(f"({'cd'[col]}) P0 = diag(1, 1, {p0[2, 2]:g}): Jacobians at the estimates", fontsize="small")

    # 2: two features, heading variance 0.03 and 0
    for col, (label, p0) in enumerate((("p_phi=0.03", P0_LARGE), ("p_phi=0", np.diag([1.0, 1.0, 0.0])))):
        s = make_scenario(np.zeros((n, 2)), np.stack([FEATURE, FEATURE_2]), p0)
        out = filter_runs(s, "ideal")
        covs = np.asarray(out.landmark_covs[0, -1])
        limit = bounds.stationary_covariance(p0, POSE_A, np.stack([FEATURE, FEATURE_2]))
        lim_1, lim_2 = limit[3:5, 3:5], limit[5:7, 5:7]
        res["two_features"][label] = {
            "n": n,
            "filter_covs": covs.tolist(),
            "analytic_limits": [lim_1.tolist(), lim_2.tolist()],
            "rel_error_vs_limit": [relative_error(covs[0], lim_1), relative_error(covs[1], lim_2)],
            "limits_rel_difference": relative_error(lim_1, lim_2),
            "limit_minus_position_cov": float(np.abs(lim_1 - p0[:2, :2]).max() + np.abs(lim_2 - p0[:2, :2]).max()),
        }
        ax = ax7[col]
        ellipse(ax, POSE_A[:2], p0[:2, :2], "k-", "robot position")
        for i, (m, lim, style) in enumerate(((FEATURE, lim_1, "C1--"), (FEATURE_2, lim_2, "C2--"))):
            ellipse(ax, m, lim, style, f"limit, feature {i + 1}", lw=2.0)
            ellipse(ax, np.asarray(out.landmark_means[0, -1, i]), covs[i], "C0-", "filter (true Jacobians)" if i == 0 else None)
            ax.plot(*m, "k+", ms=10)
        ax.set_title(f"({'ab'[col]}) two features, P0 = diag(1, 1, {p0[2, 2]:g})", fontsize="small")
    for col, p0 in enumerate((P0_LARGE, P0_SMALL)):
        lms = np.stack([FEATURE, FEATURE_2])
        s = make_scenario(np.zeros((n_est, 2)), lms, p0)
        out_e = filter_runs(s, "ekf", seed=2)
        limit = bounds.stationary_covariance(p0, POSE_A, lms)
        ax = ax7[2 + col]
        ellipse(ax, POSE_A[:2], p0[:2, :2], "k-", "robot position")
        for i, m in enumerate(lms):
            lim = limit[3 + 2 * i : 5 + 2 * i, 3 + 2 * i : 5 + 2 * i]
            ellipse(ax, m, lim, "C1--", "lower bound" if i == 0 else None, lw=2.0)
            ellipse(ax, np.asarray(out_e.landmark_means[0, -1, i]), np.asarray(out_e.landmark_covs[0, -1, i]), "C3-", f"estimated Jacobians, n={n_est}" if i == 0 else None, lw=2.0)
            ax.plot(*m, "k+", ms=10)
        res["two_features"][f"estimated_jacobians_p_phi={p0[2, 2]:g}_feature_std_factor"] = [
            bounds.overconfidence(np.asarray(out_e.landmark_covs[0, -1, i]), limit[3 + 2 * i : 5 + 2 * i, 3 + 2 * i : 5 + 2 * i])["std_factor"] for i in range(2)
        ]
        ax.set_title(f"({'cd'[col]}) two features, Jacobians at the estimates, P0 = diag(1, 1, {p0[2, 2]:g})", fontsize="small")
    return res, [finish(fig6, ax6, os.path.join(out_dir, "fig_1_6.png")), finish(fig7, ax7, os.path.join(out_dir, "fig_1_7.png"))]


def part_moving_one_step(n, out_dir):
    """Theorem 1.7 (Fig. 1.8): limit at A, one step to B, l observations at B."""
    control = np.array([10.0, 0.3])  # one step of 10 m
    sigma_v, sigma_w = 1.0, math.radians(5.0)  # enlarged, as in the book's figure
    r = np.diag([SIGMA_R**2, SIGMA_B**2])
    ls = [1, 10, 100, 1000]
    res = {"control": control.tolist(), "sigma_v": sigma_v, "sigma_w_deg": math.degrees(sigma_w), "cases": {}}
    fig, axes = figure(2, 2)
    for row, (label, sv, sw) in enumerate((("no control noise", 0.0, 0.0), ("control noise", sigma_v, sigma_w))):
        controls = np.concatenate([np.zeros((n, 2)), control[None], np.zeros((ls[-1], 2))])
        s = make_scenario(controls, FEATURE, P0_LARGE)
        out = filter_runs(s, "ideal", control_std=(sv, sw))
        pose_b = s.truth_pose[n]
        g = np.asarray(Unicycle().jacobians(jnp.asarray(POSE_A), jnp.asarray(control), 1.0)[1])
        bound = bounds.moving_lower_bound(P0_LARGE, POSE_A, pose_b, FEATURE)
        case = {"pose_b": pose_b.tolist(), "l": ls, "rel_error_pose_cov": [], "rel_error_feature_cov": [], "feature_cov_minus_limit_min_eig": []}
        for l in ls:
            t = n + l - 1  # the output of step n + l - 1 follows the l-th update at B
            pc, mc = np.asarray(out.pose_cov[0, t]), np.asarray(out.landmark_covs[0, t, 0])
            if sv > 0:
                want = bounds.moving_covariance(P0_LARGE, POSE_A, pose_b, FEATURE, g, np.diag([sv**2, sw**2]), r, l)
            else:
                want = bounds.moving_lower_bound(P0_LARGE, POSE_A, pose_b, FEATURE)
            case["rel_error_pose_cov"].append(relative_error(pc, want[:3, :3]))
            case["rel_error_feature_cov"].append(relative_error(mc, want[3:, 3:]))
            case["feature_cov_minus_limit_min_eig"].append(float(np.linalg.eigvalsh(mc - bound[3:, 3:]).min()))
        res["cases"][label] = case
        for col, (t, what) in enumerate(((n, "after the first update at B"), (n + ls[-1] - 1, f"after {ls[-1]} updates at B"))):
            ax = axes[2 * row + col]
            ellipse(ax, POSE_A[:2], P0_LARGE[:2, :2], "k-", "robot at A")
            ellipse(ax, FEATURE, bound[3:, 3:], "C1--", "feature limit at A", lw=2.0)
            ellipse(ax, pose_b[:2], bound[:2, :2], "C2--", "robot bound at B", lw=2.0)
            if sv > 0:
                predicted = bounds.moving_covariance(P0_LARGE, POSE_A, pose_b, FEATURE, g, np.diag([sv**2, sw**2]), r, 0)
                ellipse(ax, pose_b[:2], predicted[:2, :2], "C2:", "robot after the prediction (closed form)")
            ellipse(ax, np.asarray(out.pose_mean[0, t, :2]), np.asarray(out.pose_cov[0, t, :2, :2]), "C0-", "robot (filter)")
            ellipse(ax, np.asarray(out.landmark_means[0, t, 0]), np.asarray(out.landmark_covs[0, t, 0]), "C3-", "feature (filter)")
            ax.plot(*FEATURE, "k+", ms=10)
            ax.set_title(f"{label}: {what}", fontsize="small")
    return res, finish(fig, axes, os.path.join(out_dir, "fig_1_8.png"))


def part_moving_path(n, steps, seeds, out_dir):
    """Theorems 1.8-1.10 (Fig. 1.9): n observations at A, then `steps` steps to B
    while observing, true-state vs estimated Jacobians, with and without control noise."""
    v, w = 30.0 / steps, 0.5 / steps  # 30 m, turning by 0.5 rad
    controls = np.concatenate([np.zeros((n, 2)), np.tile([v, w], (steps, 1))])
    sigma_v, sigma_w = 0.1 * v, math.radians(0.5)
    res = {"n_at_a": n, "steps": steps, "speed": v, "turn_rate": w, "sigma_v": sigma_v, "sigma_w_deg": math.degrees(sigma_w), "runs": seeds, "cases": {}}
    fig, axes = figure(2, 2)
    limit = bounds.stationary_covariance(P0_LARGE, POSE_A, FEATURE)[3:, 3:]
    for row, (label, sv, sw) in enumerate((("no control noise", 0.0, 0.0), ("control noise", sigma_v, sigma_w))):
        s = make_scenario(controls, FEATURE, P0_LARGE)
        for col, jac in enumerate(("ekf", "ideal")):
            out = filter_runs(s, jac, runs=seeds, seed=3, control_std=(sv, sw))
            covs = np.asarray(out.landmark_covs[:, n - 1 :, 0])  # from the end of the stay at A
            min_eig = np.linalg.eigvalsh(covs - limit).min(axis=-1)  # (runs, steps + 1)
            pose_b = s.truth_pose[-1]
            bound = bounds.moving_lower_bound(P0_LARGE, POSE_A, pose_b, FEATURE)
            joint = out.cov[:, -1]
            res["cases"][f"{label}, {jac}"] = {
                "feature_cov_minus_limit_min_eig_worst": float(min_eig.min()),
                "feature_std_factor_final_median": float(np.median([bounds.overconfidence(c[-1], limit)["std_factor"] for c in covs])),
                "joint_std_factor_final_median": float(np.median([bounds.overconfidence(j + 1e-12 * np.eye(5), bound + 1e-12 * np.eye(5))["std_factor"] for j in joint])),
                "heading_std_deg_final_median": float(np.median(np.degrees(np.sqrt(joint[:, 2, 2])))),
            }
            ax = axes[2 * row + col]
            ellipse(ax, FEATURE, limit, "C1--", "limit at A (lower bound)", lw=2.0)
            ellipse(ax, np.asarray(out.landmark_means[0, n - 1, 0]), covs[0, 0], "k-", "feature after the stay at A", lw=0.8)
            for k in range(steps // 5, steps, steps // 5):
                t = n - 1 + k
                ellipse(ax, np.asarray(out.pose_mean[0, t, :2]), np.asarray(out.pose_cov[0, t, :2, :2]), "C0:", "robot every %d steps" % (steps // 5) if k == steps // 5 else None)
                ellipse(ax, np.asarray(out.landmark_means[0, t, 0]), covs[0, k], "C3:", None)
            ellipse(ax, np.asarray(out.pose_mean[0, -1, :2]), np.asarray(out.pose_cov[0, -1, :2, :2]), "C0-", "robot at B", lw=2.0)
            ellipse(ax, np.asarray(out.landmark_means[0, -1, 0]), covs[0, -1], "C3-", "feature at B", lw=2.0)
            ax.plot(s.truth_pose[n - 1 :, 0], s.truth_pose[n - 1 :, 1], "k-", lw=0.5)
            ax.plot(*FEATURE, "k+", ms=10)
            ax.set_title(f"{label}: {'Jacobians at the estimates' if jac == 'ekf' else 'true Jacobians'}", fontsize="small")
    return res, finish(fig, axes, os.path.join(out_dir, "fig_1_9.png"))


def part_monotonicity(n, steps, bench_steps, out_dir):
    """Theorem 1.4 along whole runs: the moving run of Fig. 1.9 (both Jacobian choices) and `bench`."""
    res = {}
    v, w = 30.0 / steps, 0.5 / steps
    s = dataclasses.replace(make_scenario(np.concatenate([np.zeros((n, 2)), np.tile([v, w], (steps, 1))]), np.stack([FEATURE, FEATURE_2]), P0_LARGE), sigma_v=0.1 * v, sigma_w=math.radians(0.5))
    data = simulate(s, 1, jax.random.PRNGKey(4))
    obs = jax.tree.map(lambda a: jnp.asarray(a[0]), data.observations)
    for jac in ("ekf", "ideal"):
        config = ekf.EKFConfig(s.motion, s.sensor, 2, s.dt, jacobians=jac)
        params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))
        truth = {"truth_pose": s.truth_pose, "landmarks": s.landmarks} if jac == "ideal" else {}
        mono = ekf_linearisation.covariance_monotonicity(params, Gaussian(jnp.asarray(POSE_A), jnp.asarray(P0_LARGE)), jnp.asarray(data.controls[0]), obs, config, **truth)
        res[f"theorem_run_{jac}"] = _monotonicity_summary(mono)
    b = get_scenario("bench", steps=bench_steps)
    b = dataclasses.replace(b, initial_cov=np.diag([0.01, 0.01, 1e-4]))
    data = simulate(b, 1, jax.random.PRNGKey(5))
    obs = jax.tree.map(lambda a: jnp.asarray(a[0]), data.observations)
    config = ekf.EKFConfig(b.motion, b.sensor, len(b.landmarks), b.dt)
    params = ekf.EKFParams(jnp.asarray(b.control_cov), jnp.asarray(b.meas_cov))
    mono = ekf_linearisation.covariance_monotonicity(params, Gaussian(jnp.asarray(b.initial_pose), jnp.asarray(b.initial_cov)), jnp.asarray(data.controls[0]), obs, config)
    res["bench_ekf"] = _monotonicity_summary(mono)
    fig, (ax,) = new_figure(8.5, 4.0)
    t = np.arange(1, bench_steps + 1)
    ax.plot(t, mono.map_logdet_before, "C0-", lw=1.0, label="before the step")
    ax.plot(t, mono.map_logdet_after, "C3--", lw=1.0, label="after predict + update")
    ax.set_xlabel("step")
    ax.set_ylabel("log det of the map covariance\n(landmarks mapped before the step)")
    ax.set_title("EKF on bench, one run: prediction keeps and updates shrink the map covariance", fontsize="small")
    legend_outside(ax)
    return res, save_png(fig, os.path.join(out_dir, "fig_monotonicity.png"), dpi=110)


def _monotonicity_summary(mono):
    grow = mono.map_logdet_after - mono.map_logdet_before
    return {
        "update_min_eig_worst": float(np.min(mono.update_min_eig)),
        "predict_map_change_max": float(np.max(mono.predict_map_change)),
        "map_logdet_increase_max": float(np.nanmax(grow)) if np.any(np.isfinite(grow)) else None,
        "steps": int(mono.update_min_eig.shape[0]),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="10^3 observations at A, 100 steps, few noise draws")
    p.add_argument("--out", default="results/theorems")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    os.makedirs(args.out, exist_ok=True)
    n, steps, seeds, bench_steps = (1000, 100, 10, 300) if args.quick else (10_000, 500, 50, 1000)

    results = {"sensor": {"sigma_r_m": SIGMA_R, "sigma_b_deg": math.degrees(SIGMA_B)}, "pose_a": POSE_A.tolist(), "features": [FEATURE.tolist(), FEATURE_2.tolist()], "ellipses_sigma": N_SIGMA}
    figures = []
    results["stationary"], figs = part_stationary(n, seeds, args.out)
    figures += figs
    results["moving_one_step"], fig = part_moving_one_step(n, args.out)
    figures.append(fig)
    results["moving_path"], fig = part_moving_path(n, steps, seeds, args.out)
    figures.append(fig)
    results["monotonicity"], fig = part_monotonicity(n, steps, bench_steps, args.out)
    figures.append(fig)
    results["figures"] = figures
    path = os.path.join(args.out, "theorems.json")
    files.write_json(path, results)
    _report(results)
    print(f"wrote {path} and {len(figures)} figures")
    return results


def _report(r):
    st = r["stationary"]
    print("1. stationary robot, one feature, true-state Jacobians: filter vs closed-form limit T P0 T^T")
    for k, v in st["one_feature"].items():
        print(f"   {k}: n={v['n']}, relative error {v['rel_error_vs_limit']:.1e} (vs the closed form at n: {v['rel_error_vs_closed_form_n']:.1e}); robot cov change {v['robot_cov_change']:.1e}")
    print("2. two features: relative difference of the two limits, filter error")
    for k, v in st["two_features"].items():
        if isinstance(v, dict):
            print(f"   {k}: limits differ by {100 * v['limits_rel_difference']:.1f} %, filter relative error {max(v['rel_error_vs_limit']):.1e}, |limit - robot position cov| {v['limit_minus_position_cov']:.2e}")
    mo = r["moving_one_step"]["cases"]
    print("3. limit at A, one step to B, l updates at B: filter vs Theorem 1.7 (relative errors); feature cov - limit (min eig)")
    for k, v in mo.items():
        print(f"   {k}: pose {max(v['rel_error_pose_cov']):.1e}, feature {max(v['rel_error_feature_cov']):.1e}, min eig {min(v['feature_cov_minus_limit_min_eig']):.2e}")
    print("4. Jacobians at the estimates (stationary, 1000 updates): bound std / filter std (median over runs)")
    for k, v in st["estimated_jacobians"].items():
        print(f"   {k} (heading std {v['heading_std_deg_prior']:.1f} deg): feature {v['feature_std_factor_median']:.3f} (max {v['feature_std_factor_max']:.3f}), heading {v['heading_std_factor_median']:.3f} ({v['heading_std_deg_after_median']:.2f} deg left)")
    print("   moving: 10^4 (quick: 10^3) at A then steps to B; feature cov - limit (worst min eig), bound std / filter std at B")
    for k, v in r["moving_path"]["cases"].items():
        print(f"   {k}: min eig {v['feature_cov_minus_limit_min_eig_worst']:.2e}, feature factor {v['feature_std_factor_final_median']:.3f}, joint factor {v['joint_std_factor_final_median']:.3f}")
    print("5. monotonicity: worst min eig(P_prior - P_post), max map change in prediction, max map log det increase")
    for k, v in r["monotonicity"].items():
        print(f"   {k}: {v['update_min_eig_worst']:.2e}, {v['predict_map_change_max']:.1e}, {v['map_logdet_increase_max']:.2e}")


if __name__ == "__main__":
    main()
