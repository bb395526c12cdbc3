"""RB-PHD-SLAM on a cluttered car park: no data association, the map as a Gaussian-mixture PHD.

The `clutter_carpark` scenario's radar misses 20 % of the posts and sees 5
false points per scan. RB-PHD-SLAM models both (detection probability and
Poisson clutter) instead of deciding which measurement is which post. One
run of the first 240 steps (60 scans, 36 m of the loop) with 10 trajectory
particles; the figure shows the true and estimated trajectory, the true posts
and the map of the best particle (its GM-PHD components, with 3-sigma
ellipses).

    python examples/rbphd_cluttered.py [OUT]    # the figure goes to OUT (default jaxslam_examples/rbphd)
"""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxslam import plotting
from jaxslam.analysis import gospa, rmse_overall
from jaxslam.filters.base import run
from jaxslam.filters.registry import make_filter
from jaxslam.sim import get_scenario, simulate
from jaxslam.types import Gaussian

jax.config.update("jax_enable_x64", True)
out = sys.argv[1] if len(sys.argv) > 1 else "jaxslam_examples/rbphd"
os.makedirs(out, exist_ok=True)

scenario = get_scenario("clutter_carpark", steps=240)  # P_D = 0.8, 5 clutter points per scan
data = simulate(scenario, runs=1, key=jax.random.PRNGKey(1))
# the filter knows P_D and the clutter rate; its mixture holds up to 60 components per particle
phd = make_filter(
    "rbphd", scenario.motion, scenario.sensor, 30, scenario.dt, scenario.control_cov, scenario.meas_cov,
    slots=data.z.shape[2], particles=10, detection_prob=scenario.detection_prob, clutter_rate=scenario.clutter_rate,
)  # fmt: skip
prior = Gaussian(jnp.asarray(data.initial_pose[0]), jnp.asarray(scenario.initial_cov))
observations = jax.tree.map(lambda a: jnp.asarray(a[0]), data.observations)


@jax.jit
def slam(key):
    """The run (one lax.scan over the steps; the key draws the particles' motion and resampling) and its final map."""
    final, outputs = run(phd.filter, phd.params, prior, jnp.asarray(data.controls[0]), observations, key)
    return phd.filter.final_map(final), outputs


# the map of the best particle: its GM-PHD components, their weights and `active`, the round(PHD mass) heaviest
estimate, outputs = slam(jax.random.PRNGKey(2))

# the posts seen in the run, against the estimated map
seen = np.isin(np.arange(len(scenario.landmarks)), data.label[0][data.valid[0]])
cut_off = 5.0  # [m]; GOSPA with p = 2 charges cut_off^2 / 2 per missed or false post
error = gospa(scenario.landmarks[seen], np.ones(seen.sum(), bool), np.asarray(estimate.means), np.asarray(estimate.active), c=cut_off, p=2)
accuracy = rmse_overall(outputs.core.pose_mean[None], data.truth_pose)
print(f"clutter points {int((data.label[0] < 0)[data.valid[0]].sum())} of {int(data.valid[0].sum())} measurements")
print(f"posts seen {int(seen.sum())}, estimated {int(estimate.active.sum())} (PHD mass {float(estimate.weights.sum()):.1f})")
print(f"final-map GOSPA {error.distance:.2f} m (cut-off {cut_off:g} m): {error.missed / (cut_off**2 / 2):.0f} missed, {error.false / (cut_off**2 / 2):.0f} false posts")
print(f"position RMSE {float(accuracy['pos_rmse_m']):.3f} m, heading RMSE {float(accuracy['heading_rmse_deg']):.2f} deg")
path = plotting.plot_trajectory_map(
    os.path.join(out, "rbphd_map.png"), data.truth_pose[0], np.asarray(outputs.core.pose_mean), scenario.landmarks,
    np.asarray(estimate.means), np.asarray(estimate.covs), np.asarray(estimate.active), title="RB-PHD-SLAM on clutter_carpark, 240 steps",
)  # fmt: skip
print("wrote", path)
