"""Adding a motion model of your own: a differential-drive robot driven by its wheel speeds.

A motion model is a frozen dataclass subclassing `jaxslam.models.MotionModel`
with `dim` and `control_dim` and a pure `__call__(x, u, dt) -> x'` in
jax.numpy; the Jacobians F = df/dx and G = df/du come from autodiff unless it
overrides `jacobians`. Any filter takes it through its config, and a scenario
takes it to simulate data. Here the controls are the left and right wheel
speeds; 100 runs of 100 steps of the `bench` landmarks, filtered by EKF-SLAM.

    python examples/custom_motion_model.py [OUT]    # the figure goes to OUT (default jaxslam_examples/custom_motion)
"""

import dataclasses
import os
import sys
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam import plotting
from jaxslam.analysis import consistency_summary, pose_nees, rmse_overall
from jaxslam.filters import ekf
from jaxslam.filters.base import run
from jaxslam.models import MotionModel
from jaxslam.sim import get_scenario, integrate, simulate
from jaxslam.types import Gaussian

jax.config.update("jax_enable_x64", True)
out = sys.argv[1] if len(sys.argv) > 1 else "jaxslam_examples/custom_motion"
os.makedirs(out, exist_ok=True)


@dataclasses.dataclass(frozen=True)
class DifferentialDrive(MotionModel):
    """u = (left, right) wheel speed [m/s]; track: distance between the wheels [m].

    v = (left + right) / 2, w = (right - left) / track; the pose moves along
    the heading at the middle of the step (second order in w dt).
    """

    track: float = 0.5
    name: ClassVar[str] = "differential_drive"

    def __call__(self, x, u, dt):
        v, w = 0.5 * (u[0] + u[1]), (u[1] - u[0]) / self.track
        heading = x[2] + 0.5 * w * dt
        return x + dt * jnp.stack([v * jnp.cos(heading), v * jnp.sin(heading), w])


robot = DifferentialDrive(track=0.5)
# the bench circle (v = 2 m/s, w = 0.1 rad/s) as wheel speeds, and the true trajectory they drive
bench = get_scenario("bench", steps=100)
wheels = np.tile([2.0 - 0.1 * robot.track / 2, 2.0 + 0.1 * robot.track / 2], (bench.steps, 1))
# the scenario's two control noises are now those of the wheels: 0.05 m/s each
scenario = dataclasses.replace(
    bench, name="bench, differential drive", motion=robot, controls=wheels,
    truth_pose=integrate(robot, bench.initial_pose, wheels, bench.dt), sigma_v=0.05, sigma_w=0.05,
)  # fmt: skip
data = simulate(scenario, runs=100, key=jax.random.PRNGKey(0))

# EKF-SLAM with the new model: the config is static, the noise covariances are its params
config = ekf.EKFConfig(robot, scenario.sensor, num_landmarks=len(scenario.landmarks), dt=scenario.dt)
filt = ekf.build(config)
params = ekf.EKFParams(jnp.asarray(scenario.control_cov), jnp.asarray(scenario.meas_cov))
prior_cov = jnp.asarray(scenario.initial_cov)


@jax.jit
@jax.vmap
def filter_runs(x0, controls, observations):
    """One run's outputs and final map; vmapped over the runs and compiled as one program."""
    final, outputs = run(filt, params, Gaussian(x0, prior_cov), controls, observations)
    return outputs, filt.final_map(final)


outputs, maps = filter_runs(jnp.asarray(data.initial_pose), jnp.asarray(data.controls), jax.tree.map(jnp.asarray, data.observations))

pose = outputs.core
accuracy = rmse_overall(pose.pose_mean, data.truth_pose)
# the NEES from the second step on (the first pose is known exactly: its covariance is singular)
nees = pose_nees(pose.pose_mean, pose.pose_cov, data.truth_pose)[:, 1:]
consistency = consistency_summary(np.asarray(nees), np.asarray(outputs.innovation.nis[:, 1:]), np.asarray(outputs.innovation.nis_dof[:, 1:]))
lo, hi = consistency["anees_pose_bounds"]
print(f"runs {data.runs}, steps {data.steps}, model {robot}")
print(f"position RMSE {float(accuracy['pos_rmse_m']):.3f} m, heading RMSE {float(accuracy['heading_rmse_deg']):.3f} deg")
print(f"pose ANEES {consistency['anees_pose']:.3f} (95 % bounds [{lo:.3f}, {hi:.3f}]), NIS per dof {consistency['anis']:.3f}")
estimate = jax.tree.map(lambda a: np.asarray(a[0]), maps)  # run 0's map
path = plotting.plot_trajectory_map(
    os.path.join(out, "custom_motion.png"), data.truth_pose[0], np.asarray(pose.pose_mean[0]), scenario.landmarks,
    estimate.means, estimate.covs, estimate.active, pose_covs=np.asarray(pose.pose_cov[0]),
    title="EKF-SLAM with a differential-drive model: run 0",
)  # fmt: skip
print("wrote", path)
