"""Robot-frame maps: the arithmetic that the relative-map EKF (`jaxslam.filters.relmap`) and the
dual-map filter (`jaxslam.filters.dualmap`) share.

A. Mourikis and S. Roumeliotis, the analytic upper bounds on SLAM covariance
(Sec. III-A, Eqs. 1-10 and 14-16). A landmark's position p_i in the robot
frame moves, when the robot turns by dth and moves by d (its pose after the
step in its frame before it), to

    p_i' = C(-dth) (p_i - d),      (Eq. 4)

so its error propagates with Phi_i = C(-dth) (Eq. 8) and the control noise
enters through G_i = -C(-dth) dd/du - K p_i' dth/du (Eq. 9 for the Euler
unicycle, d = (v dt, 0), dth = w dt: dt [-C(-w dt) e1, J p_i'] with the
paper's J = -K), where C(a) = [[cos a, -sin a], [sin a, cos a]] and
K = [[0, -1], [1, 0]] (dC(a)/da = C(a) K). Any motion model whose
displacement turns with the heading gives d and dth at the zero pose.

The robot observes the landmarks' robot-frame positions directly (Eq. 14,
H = [I 0]): a robot-frame `RelativePosition` sensor gives them, a
`RangeBearing` scan is turned into them by its inverse model at the zero pose
with the covariance Gz R Gz^T at the measurement (the time-varying blocks R_i
of Eq. 15).

The state layouts keep the points that move as leading 2-blocks, so that
the prediction rotates those rows and columns of the covariance block by
block (O(n^2), never a dense Phi).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxslam.filters.ekf_update import touched_update
from jaxslam.linalg import symmetrize
from jaxslam.models.motion import MotionModel
from jaxslam.models.sensors import RangeBearing, RelativePosition, SensorModel

K_ROT = np.array([[0.0, -1.0], [1.0, 0.0]])
"""d C(a) / da = C(a) K_ROT for the rotation C(a) (a NumPy constant: importing jaxslam starts no JAX backend)."""


def rotation(angle: Float[ArrayLike, ""]) -> Float[Array, "2 2"]:
    """C(angle) (2, 2) = [[cos, -sin], [sin, cos]]."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])


@functools.lru_cache(maxsize=None)
def _turns_with_heading(motion: MotionModel) -> bool:
    """Whether the model's displacement is a robot-frame one turned by the heading (probed once)."""
    with jax.ensure_compile_time_eval():
        x = jnp.array([0.3, -0.2, 0.7])
        u = jnp.linspace(0.8, 1.1, motion.control_dim)
        moved = motion(x, u, 0.5) - x
        local = motion(jnp.zeros(3), u, 0.5)
        return bool(jnp.allclose(moved[:2], rotation(x[2]) @ local[:2], rtol=1e-6, atol=1e-9) and jnp.allclose(moved[2], local[2]))


def check_models(motion: MotionModel, sensor: SensorModel, what: str) -> None:
    """ValueError unless filter `what` can keep a robot-frame map with these models: a pose-only
    vehicle (dim 3) whose displacement turns with its heading, and a sensor of robot-frame geometry
    (RelativePosition with frame="robot", or RangeBearing)."""
    if motion.dim != 3 or not _turns_with_heading(motion):
        raise ValueError(f"{what} moves its robot-frame map by the robot's own displacement: it needs a pose-only vehicle whose motion turns with its heading (unicycle, bicycle, ackermann), got {motion!r}")
    if not (isinstance(sensor, RangeBearing) or (isinstance(sensor, RelativePosition) and sensor.frame == "robot")):
        raise ValueError(f"{what} observes landmarks in the robot frame: it needs a robot-frame RelativePosition or a RangeBearing sensor, got {sensor!r}")


def scan_points(sensor: SensorModel, z: Float[ArrayLike, "K 2"], meas_cov: Float[ArrayLike, "2 2"]) -> tuple[Float[Array, "K 2"], Float[Array, "K 2 2"]]:
    """(points (K, 2), covariances (K, 2, 2)): the landmarks of a scan z (K, 2) in the robot frame [m]
    and their noise Gz R Gz^T [m^2] (R for a robot-frame RelativePosition)."""
    z = jnp.asarray(z)
    origin = jnp.zeros(3, z.dtype)
    points = jax.vmap(lambda zk: sensor.inverse(origin, zk))(z)
    gz = jax.vmap(lambda zk: sensor.inverse_jacobians(origin, zk)[1])(z)
    return points, jnp.einsum("kab,bc,kdc->kad", gz, jnp.asarray(meas_cov, z.dtype), gz)


def displacement(motion: MotionModel, control: Float[ArrayLike, " m"], dt: float) -> tuple[Float[Array, " 3"], Float[Array, "3 m"]]:
    """(the robot's pose after the step in its frame before it (3,) = (d, dth), its Jacobian with respect to the control (3, m))."""
    control = jnp.asarray(control)
    origin = jnp.zeros(3, control.dtype)
    return motion(origin, control, dt), motion.jacobians(origin, control, dt)[1]


def move_points(points: Float[Array, "M 2"], moved: Float[Array, " 3"], g: Float[Array, "3 m"]) -> tuple[Float[Array, "M 2"], Float[Array, "M 2 m"]]:
    """(robot-frame points (M, 2) in the robot's frame after the step, their control Jacobians G_i (M, 2, m)) (Eqs. 4, 9)."""
    c = rotation(-moved[2])
    new = (points - moved[:2]) @ c.T
    turn = jnp.einsum("ab,mb->ma", K_ROT.astype(new.dtype), new)
    return new, -(c @ g[:2])[None] - turn[:, :, None] * g[2][None, None, :]


def rotate_leading_blocks(a: Float[Array, "n m"], count: int, c: Float[Array, "2 2"]) -> Float[Array, "n m"]:
    """a (n, m) with its first `count` 2-row blocks multiplied by c (2, 2): (I_count kron c, I) a (elementwise, one pass)."""
    head = a[: 2 * count].reshape(count, 2, -1)
    x, y = head[:, 0], head[:, 1]
    turned = jnp.stack([c[0, 0] * x + c[0, 1] * y, c[1, 0] * x + c[1, 1] * y], axis=1).reshape(2 * count, -1)
    return jnp.concatenate([turned, a[2 * count :]])


def predict_covariance(cov: Float[Array, "n n"], count: int, c: Float[Array, "2 2"], g: Float[Array, "n m"], control_cov: Float[Array, "m m"]) -> Float[Array, "n n"]:
    """Phi P Phi^T + G Q G^T (Eq. 10) for Phi = (I_count kron c, I): cov (n, n), g (n, m), control_cov Q (m, m)."""
    rotated = rotate_leading_blocks(rotate_leading_blocks(cov, count, c).T, count, c).T
    return symmetrize(rotated + g @ control_cov @ g.T)


def direct_update(
    mean: Float[Array, " n"], cov: Float[Array, "n n"], index: Int[Array, "K 2"], points: Float[Array, "K 2"], noise: Float[Array, "K 2 2"], updating: Bool[Array, " K"]
) -> tuple[Float[Array, " n"], Float[Array, "n n"], Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """The Kalman update with the state entries `index` (K, 2) observed directly (Eqs. 14-16): H selects them.

    points (K, 2) the measured values, noise (K, 2, 2) their covariances;
    slots with `updating` False are no-ops. EKF-SLAM's batch update on the
    touched rows (`jaxslam.filters.ekf_update.touched_update`, no vehicle
    rows, each slot's Jacobian the identity). Returns (mean, cov, nis,
    nis_dof, log_likelihood).
    """
    k, n = points.shape[0], mean.shape[0]
    w = updating.astype(mean.dtype)
    eye = jnp.eye(2, dtype=mean.dtype)
    residual = (points - mean[index]) * w[:, None]
    blocks = jnp.where(updating[:, None, None], noise, eye)
    cov, _, change, nis, log_det = touched_update(cov, jnp.zeros((0, n), mean.dtype), jnp.zeros((k, 2, 0), mean.dtype), eye * w[:, None, None], residual, blocks, index.reshape(-1))
    dof = 2.0 * jnp.sum(w)
    return mean + change, cov, nis, dof, -0.5 * (nis + log_det + dof * jnp.log(2.0 * jnp.pi))
