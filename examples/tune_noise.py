"""Tuning a filter's noise on your own data with jax.grad and optax.

"Your own data" here are arrays made by a few lines of NumPy (a robot driving
an arc among 8 landmarks, range-bearing scans), in the layout every jaxslam
filter reads (`jaxslam.types.SimData`, R runs, T steps, K slots):

    controls (R, T, 2)      the odometry (v [m/s], w [rad/s]) the robot reported at each step
    z (R, T, K, 2)          the scan after the step: range [m], bearing [rad], in padded slots
    valid (R, T, K) bool    which slots hold a measurement
    label (R, T, K) int     which landmark each measurement is of (-1: unknown)
    initial_pose (R, 3)     x [m], y [m], heading [rad] at the start
    truth_pose (R, T, 3)    the true poses, where known (not needed for tuning)

It is written to an `.npz` data file and read back (`jaxslam.datafile`, the
format `jaxslam run` and `jaxslam tune` read). The four noise standard
deviations are then fitted by Adam on their logarithms, minimising EKF-SLAM's
negative log-likelihood of the scans, with gradients from jax.grad through
the whole filter. (`jaxslam.tuning.fit` and `jaxslam tune` do the same with
mini-batches of runs and early stopping.)

    python examples/tune_noise.py [OUT]    # data file and figure go to OUT (default jaxslam_examples/tuning)
"""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxslam import plotting
from jaxslam.datafile import DataMeta, load_data, save_data
from jaxslam.filters.registry import make_filter
from jaxslam.models import RangeBearing, Unicycle
from jaxslam.tuning import get_objective, make_batch, noise_covariances
from jaxslam.types import SimData

jax.config.update("jax_enable_x64", True)
out = sys.argv[1] if len(sys.argv) > 1 else "jaxslam_examples/tuning"
os.makedirs(out, exist_ok=True)

# --- your data: 10 runs of 60 steps (30 s), made with noise you would not know in practice
true = {"sigma_v": 0.1, "sigma_w": 0.05, "sigma_r": 0.2, "sigma_b": 0.03}
runs, steps, dt, max_range = 10, 60, 0.5, 6.0
rng = np.random.default_rng(0)
angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
landmarks = np.stack([np.cos(angles), np.sin(angles)], 1) * [7.0, 5.0] + [0.0, 5.0]
pose = np.zeros((runs, 3))
controls, z, truth = np.zeros((runs, steps, 2)), np.zeros((runs, steps, 8, 2)), np.zeros((runs, steps, 3))
for t in range(steps):
    v, w = 1.0, 0.2  # a circle of radius 5 m
    pose = pose + dt * np.stack([v * np.cos(pose[:, 2]), v * np.sin(pose[:, 2]), np.full(runs, w)], 1)
    controls[:, t] = [v, w] + rng.normal(size=(runs, 2)) * [true["sigma_v"], true["sigma_w"]]
    d = landmarks[None] - pose[:, None, :2]
    bearing = np.arctan2(d[..., 1], d[..., 0]) - pose[:, None, 2]
    z[:, t] = np.stack([np.hypot(d[..., 0], d[..., 1]), bearing], -1) + rng.normal(size=(runs, 8, 2)) * [true["sigma_r"], true["sigma_b"]]
    z[:, t, :, 1] = np.angle(np.exp(1j * z[:, t, :, 1]))  # bearings in (-pi, pi]
    truth[:, t] = pose
valid = z[..., 0] <= max_range
label = np.where(valid, np.arange(8), -1)
data = SimData(controls, np.where(valid[..., None], z, 0.0), valid, label, np.zeros((runs, 3)), truth, np.repeat(landmarks[None], runs, 0), dt)

# the models that describe it (Euler unicycle, as simulated) and a first guess of the noise: rather too
# large than too small (noise set too small makes the EKF overconfident and its likelihood rugged)
guess = {"sigma_v": 0.2, "sigma_w": 0.1, "sigma_r": 0.1, "sigma_b": 0.06}
path = os.path.join(out, "my_data.npz")
save_data(path, data, DataMeta(Unicycle(exact=False), RangeBearing(max_range=max_range), guess, np.zeros((3, 3))))
data, meta = load_data(path)  # checked: shapes, NaNs, repeated labels ... each a one-line error

# --- the filter and the loss: EKF-SLAM's negative log-likelihood, a function of the sigmas
ekf = make_filter("ekf", meta.motion, meta.sensor, data.landmarks.shape[1], data.dt, *noise_covariances(meta.noise))
nll = get_objective("nll")
batch = make_batch(data, np.arange(data.runs), jax.random.PRNGKey(0))


def loss(log_sigmas):
    return nll(ekf.filter, ekf.params, jax.tree.map(jnp.exp, log_sigmas), batch, meta.initial_cov)


# Adam on the log-sigmas, step sizes decaying from 0.2 over 20 steps, with less momentum than its
# default (b1 = 0.9), which would overshoot on this smooth loss and take twice the steps
adam_steps = 20
optimizer = optax.adam(optax.cosine_decay_schedule(0.2, adam_steps), b1=0.5)


@jax.jit
def update(log_sigmas, state):
    value, grads = jax.value_and_grad(loss)(log_sigmas)
    changes, state = optimizer.update(grads, state)
    return optax.apply_updates(log_sigmas, changes), state, value


log_sigmas = {k: jnp.log(jnp.asarray(v, float)) for k, v in meta.noise.items()}
state = optimizer.init(log_sigmas)
history, trajectory = [], []
for _ in range(adam_steps):
    log_sigmas, state, value = update(log_sigmas, state)
    history.append(float(value))
    trajectory.append({k: float(np.exp(v)) for k, v in log_sigmas.items()})
tuned = trajectory[-1]
print(f"negative log-likelihood per run: {history[0]:.1f} at the guess, {history[-1]:.1f} at Adam step {len(history)}")
for k in true:
    print(f"{k}: true {true[k]:.4f}, guess {guess[k]:.4f}, tuned {tuned[k]:.4f} ({100 * (tuned[k] / true[k] - 1):+.1f} %)")
print("wrote", plotting.plot_tuning(os.path.join(out, "tuning.png"), history, trajectory, truth=true, title="EKF-SLAM nll, 10 runs of your data"))
