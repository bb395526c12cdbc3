"""A Monte-Carlo consistency study of EKF-SLAM: pose ANEES and NIS against chi-square bounds.

Simulates 100 runs of the `bench` scenario (100 steps of 0.1 s, 20 landmarks), filters
them all at once (vmapped over runs, one compiled program) and tests whether
the filter's covariances match its errors: the ANEES of a consistent filter
stays inside the 95 % chi-square bounds for 100 runs at about 3 (the pose has
3 dof), the NIS per degree of freedom at about 1.

    python examples/consistency_study.py [OUT]    # figures go to OUT (default jaxslam_examples/consistency)
"""

import os
import sys

import jax

from jaxslam import mc
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario

jax.config.update("jax_enable_x64", True)
out = sys.argv[1] if len(sys.argv) > 1 else "jaxslam_examples/consistency"
os.makedirs(out, exist_ok=True)

# the scenario: models, landmarks, noise-free controls and the true trajectory
scenario = get_scenario("bench", steps=100)
# EKF-SLAM for the scenario's models and noise, with a map of 20 landmark slots
ekf = make_filter("ekf", scenario.motion, scenario.sensor, len(scenario.landmarks), scenario.dt, scenario.control_cov, scenario.meas_cov)
# 100 runs simulated from one key (run r from fold_in(key, r)) and filtered in one chunk
runs = mc.scenario_source(scenario, jax.random.PRNGKey(0))
result = mc.run_monte_carlo(ekf.filter, ekf.params, runs, 100, initial_cov=scenario.initial_cov, chunk=100, progress=False)
# accuracy and consistency over the runs (NEES left out where the pose is exactly known)
summary = mc.summarize(result, filter_name="ekf", scenario=scenario.name, wall_s=0.0)
lo, hi = summary["anees_pose_bounds"]
print(f"runs {summary['runs']}, steps {summary['steps']}")
print(f"position RMSE {summary['pos_rmse_m']:.3f} m, heading RMSE {summary['heading_rmse_deg']:.3f} deg")
print(f"pose ANEES {summary['anees_pose']:.3f} (95 % bounds [{lo:.3f}, {hi:.3f}]), inside at {100 * summary['frac_inside_pose']:.0f} % of the steps")
print(f"NIS per dof {summary['anis']:.3f} (about 1), inside its bounds at {100 * summary['frac_inside_nis']:.0f} % of the steps")
for path in mc.write_figures(result, out, dt=scenario.dt, label="ekf", scenario=scenario.name):
    print("wrote", path)
