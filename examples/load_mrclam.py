"""Real data: EKF-SLAM on UTIAS MRCLAM, the 40 s slice of Dataset 6 that ships with jaxslam.

`load_mrclam` reads the data set's text files (odometry, barcode
measurements, Vicon ground truth) onto a uniform time grid as the arrays
every filter reads (`SimData`: here 2 runs, one per robot, known association
from the barcodes), with the models and hand-set noise (`DataMeta`). A full
data set is a folder like `jaxslam.datasets.MRCLAM6_SLICE`. The two robots are
filtered at once and compared with the Vicon truth.

    python examples/load_mrclam.py [OUT]    # the figure goes to OUT (default jaxslam_examples/mrclam)
"""

import os
import sys

import jax
import numpy as np

from jaxslam import mc, plotting
from jaxslam.analysis import rmse_overall
from jaxslam.datasets import MRCLAM6_SLICE, load_mrclam
from jaxslam.filters.registry import make_filter
from jaxslam.tuning import noise_covariances

jax.config.update("jax_enable_x64", True)
out = sys.argv[1] if len(sys.argv) > 1 else "jaxslam_examples/mrclam"
os.makedirs(out, exist_ok=True)

# robots 1 and 2 on a 0.2 s grid (the scans come at about 4 Hz); report: what was kept and dropped
data, meta, report = load_mrclam(MRCLAM6_SLICE, robot=(1, 2), dt=0.2)
print(f"{data.runs} robots, {data.steps} steps of {data.dt} s, {data.landmarks.shape[1]} landmarks, {int(data.valid.sum())} measurements")
print("models:", meta.motion, meta.sensor)
print("hand-set noise:", {k: round(v, 4) for k, v in meta.noise.items()})

ekf = make_filter("ekf", meta.motion, meta.sensor, data.landmarks.shape[1], data.dt, *noise_covariances(meta.noise))
result = mc.run_monte_carlo(ekf.filter, ekf.params, mc.data_source(data), data.runs, initial_cov=meta.initial_cov, progress=False)
for i, robot in enumerate((1, 2)):
    accuracy = rmse_overall(result.pose_mean[i : i + 1], result.truth_pose[i : i + 1])
    mapped = result.map_active[i]  # map slot j holds landmark j (known association)
    map_error = np.linalg.norm(result.map_means[i][mapped] - data.landmarks[i][mapped], axis=-1)
    print(f"robot {robot}: position RMSE {float(accuracy['pos_rmse_m']):.3f} m, heading RMSE {float(accuracy['heading_rmse_deg']):.2f} deg, "
          f"{int(mapped.sum())} landmarks mapped, mean map error {map_error.mean():.3f} m")
path = plotting.plot_trajectory_map(
    os.path.join(out, "mrclam.png"), result.truth_pose[0], result.pose_mean[0], data.landmarks[0],
    result.map_means[0], result.map_covs[0], result.map_active[0], pose_covs=result.pose_cov[0], title="EKF-SLAM on MRCLAM Dataset 6, robot 1, 40 s",
)  # fmt: skip
print("wrote", path)
