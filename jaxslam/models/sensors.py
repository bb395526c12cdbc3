"""Landmark sensors: measurement z = h(pose, m), its inverse and Jacobians,
field of view, detection probability and clutter.

Each sensor is a frozen dataclass (hashable, static config) with
- `h(pose (>=3,), m (2,)) -> z (2,)` and `jacobians(pose, m) -> (Hx (2, D), Hm (2, 2))`;
- `inverse(pose, z) -> m (2,)` and `inverse_jacobians(pose, z) -> (Gx (2, D), Gz (2, 2))`
  for landmark initialisation;
- `residual(z, zhat) -> (2,)` (wraps bearings);
- `in_view(pose, m) -> bool` from the range limits and field-of-view half-angle.
Only the first three pose entries (x, y, heading) are used; Jacobians w.r.t.
any further state entries (e.g. velocities) are zero.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Sequence
from typing import ClassVar

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, PRNGKeyArray

from jaxslam.linalg import wrap_angle


def _rot(th: Float[ArrayLike, ""]) -> Float[Array, "2 2"]:
    c, s = jnp.cos(th), jnp.sin(th)
    return jnp.array([[c, -s], [s, c]])


def _pad_pose_jacobian(j3: Float[Array, "2 3"], pose: Float[ArrayLike, " D"]) -> Float[Array, "2 D"]:
    """Embed a (2, 3) Jacobian w.r.t. (x, y, th) into (2, D) for a D-dim pose."""
    extra = pose.shape[-1] - 3
    return j3 if extra == 0 else jnp.concatenate([j3, jnp.zeros((2, extra), j3.dtype)], axis=1)


class SensorModel(abc.ABC):
    """Common machinery; subclasses define `h`, `inverse`, `in_view`, `residual`."""

    name: ClassVar[str]
    max_range: float
    min_range: float

    @abc.abstractmethod
    def h(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]: ...

    @abc.abstractmethod
    def inverse(self, pose: Float[ArrayLike, " D"], z: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]: ...

    @abc.abstractmethod
    def in_view(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> Bool[Array, ""]: ...

    @abc.abstractmethod
    def residual(self, z: Float[ArrayLike, " 2"], zhat: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]: ...

    def jacobians(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> tuple[Float[Array, "2 D"], Float[Array, "2 2"]]:
        """(Hx, Hm) = (dh/dpose (2, D), dh/dm (2, 2)) by autodiff."""
        return jax.jacfwd(self.h, argnums=(0, 1))(pose, m)

    def inverse_jacobians(self, pose: Float[ArrayLike, " D"], z: Float[ArrayLike, " 2"]) -> tuple[Float[Array, "2 D"], Float[Array, "2 2"]]:
        """(Gx, Gz) = (d inverse/dpose (2, D), d inverse/dz (2, 2)) by autodiff."""
        return jax.jacfwd(self.inverse, argnums=(0, 1))(pose, z)

    def to_dict(self) -> dict:
        return {"sensor_model": self.name, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class RangeBearing(SensorModel):
    """Range [m] and bearing [rad] to a point landmark from a sensor mounted at
    `offset` = (forward, left) [m] in the vehicle frame, looking forward.

    Visible when min_range <= r <= max_range and |bearing| <= fov_half_angle.
    Bearings lie in (-pi, pi]; the residual wraps the bearing difference.
    """

    max_range: float = math.inf
    min_range: float = 0.0
    fov_half_angle: float = math.pi
    offset: tuple[float, float] = (0.0, 0.0)
    name: ClassVar[str] = "range_bearing"

    def _sensor_position(self, pose: Float[ArrayLike, " D"]) -> Float[Array, " 2"]:
        off = jnp.asarray(self.offset, dtype=pose.dtype)
        return pose[:2] + _rot(pose[2]) @ off

    def h(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]:
        d = m - self._sensor_position(pose)
        q = jnp.sum(d * d)
        safe_q = jnp.where(q > 0, q, 1.0)
        r = jnp.where(q > 0, jnp.sqrt(safe_q), 0.0)
        b = wrap_angle(jnp.arctan2(d[1], jnp.where(q > 0, d[0], 1.0)) - pose[2])
        return jnp.stack([r, b])

    def jacobians(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> tuple[Float[Array, "2 D"], Float[Array, "2 2"]]:
        """Analytic Jacobians (finite at r = 0, where they are set to zero)."""
        th = pose[2]
        off = jnp.asarray(self.offset, dtype=pose.dtype)
        d = m - pose[:2] - _rot(th) @ off
        q = jnp.sum(d * d)
        ok = q > 0
        q_safe = jnp.where(ok, q, 1.0)
        r = jnp.sqrt(q_safe)
        hm = jnp.where(ok, jnp.array([[d[0] / r, d[1] / r], [-d[1] / q_safe, d[0] / q_safe]]), 0.0)
        ds_dth = jnp.array([-jnp.sin(th) * off[0] - jnp.cos(th) * off[1], jnp.cos(th) * off[0] - jnp.sin(th) * off[1]])
        dth = -hm @ ds_dth - jnp.array([0.0, 1.0], dtype=pose.dtype)
        hx = jnp.concatenate([-hm, dth[:, None]], axis=1)
        return _pad_pose_jacobian(hx, pose), hm

    def inverse(self, pose: Float[ArrayLike, " D"], z: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]:
        a = pose[2] + z[1]
        return self._sensor_position(pose) + z[0] * jnp.stack([jnp.cos(a), jnp.sin(a)])

    def inverse_jacobians(self, pose: Float[ArrayLike, " D"], z: Float[ArrayLike, " 2"]) -> tuple[Float[Array, "2 D"], Float[Array, "2 2"]]:
        th = pose[2]
        a = th + z[1]
        off = jnp.asarray(self.offset, dtype=pose.dtype)
        ca, sa = jnp.cos(a), jnp.sin(a)
        ds_dth = jnp.array([-jnp.sin(th) * off[0] - jnp.cos(th) * off[1], jnp.cos(th) * off[0] - jnp.sin(th) * off[1]])
        dth = ds_dth + z[0] * jnp.stack([-sa, ca])
        eye = jnp.eye(2, dtype=pose.dtype)
        gx = jnp.concatenate([eye, dth[:, None]], axis=1)
        gz = jnp.array([[ca, -z[0] * sa], [sa, z[0] * ca]])
        return _pad_pose_jacobian(gx, pose), gz

    def in_view(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> Bool[Array, ""]:
        z = self.h(pose, m)
        return (z[0] >= self.min_range) & (z[0] <= self.max_range) & (jnp.abs(z[1]) <= self.fov_half_angle)

    def residual(self, z: Float[ArrayLike, " 2"], zhat: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]:
        dz = z - zhat
        return jnp.stack([dz[0], wrap_angle(dz[1])])

    def measurement_space_volume(self) -> float:
        """Measure of the field of view in (range, bearing) coordinates [m rad]."""
        if not math.isfinite(self.max_range):
            raise ValueError("clutter needs a finite max_range")
        return (self.max_range - self.min_range) * 2.0 * min(self.fov_half_angle, math.pi)

    def sample_in_view(self, key: PRNGKeyArray, shape: tuple[int, ...]) -> Float[Array, "*shape 2"]:
        """Points uniform in the field of view's (range, bearing) box: shape + (2,)."""
        kr, kb = jax.random.split(key)
        r = jax.random.uniform(kr, shape, minval=self.min_range, maxval=self.max_range)
        half = min(self.fov_half_angle, math.pi)
        b = jax.random.uniform(kb, shape, minval=-half, maxval=half)
        return jnp.stack([r, b], axis=-1)


@dataclasses.dataclass(frozen=True)
class RelativePosition(SensorModel):
    """Landmark position relative to the vehicle [m].

    frame="robot": z = R(th)^T (m - p) (what a stereo camera or a laser's
    Cartesian points give); frame="world": z = m - p, which is linear in the
    state (used to check the EKF against the Kalman filter).
    Visible within [min_range, max_range] (and |atan2(z_y, z_x)| <= fov_half_angle
    in the robot frame).
    """

    frame: str = "robot"
    max_range: float = math.inf
    min_range: float = 0.0
    fov_half_angle: float = math.pi
    name: ClassVar[str] = "relative_position"

    def __post_init__(self) -> None:
        if self.frame not in ("robot", "world"):
            raise ValueError(f"RelativePosition frame must be 'robot' or 'world', got {self.frame!r}")

    def h(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]:
        d = m - pose[:2]
        return d if self.frame == "world" else _rot(pose[2]).T @ d

    def inverse(self, pose: Float[ArrayLike, " D"], z: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]:
        return pose[:2] + (z if self.frame == "world" else _rot(pose[2]) @ z)

    def in_view(self, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"]) -> Bool[Array, ""]:
        d = m - pose[:2]
        q = jnp.sum(d * d)
        local = _rot(pose[2]).T @ d
        bearing = jnp.arctan2(local[1], jnp.where(q > 0, local[0], 1.0))
        return (q >= self.min_range**2) & (q <= self.max_range**2) & (jnp.abs(bearing) <= self.fov_half_angle)

    def residual(self, z: Float[ArrayLike, " 2"], zhat: Float[ArrayLike, " 2"]) -> Float[Array, " 2"]:
        return z - zhat


SENSOR_MODELS: dict[str, type[SensorModel]] = {cls.name: cls for cls in (RangeBearing, RelativePosition)}


def make_sensor_model(name: str, **params: float | str | Sequence[float]) -> SensorModel:
    """Build a sensor model from its name and parameters (as written by `to_dict`)."""
    if name not in SENSOR_MODELS:
        raise ValueError(f"unknown sensor model {name!r}; known: {sorted(SENSOR_MODELS)}")
    cls = SENSOR_MODELS[name]
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(params) - fields
    if unknown:
        raise ValueError(f"sensor model {name!r} takes {sorted(fields)}, got {sorted(unknown)}")
    if "offset" in params:
        params["offset"] = tuple(float(v) for v in params["offset"])
    return cls(**params)


def detection_probability(sensor: SensorModel, pose: Float[ArrayLike, " D"], m: Float[ArrayLike, " 2"], pd: Float[ArrayLike, ""]) -> Float[Array, ""]:
    """P_D(m | pose): the constant `pd` inside the field of view, 0 outside."""
    return jnp.where(sensor.in_view(pose, m), pd, 0.0)


def clutter_intensity(sensor: RangeBearing, rate: Float[ArrayLike, ""]) -> Float[ArrayLike, ""]:
    """Clutter intensity c(z) = rate / |FoV| [1 / (m rad)] for Poisson clutter with
    mean `rate` per scan, uniform over the field of view in measurement space."""
    return rate / sensor.measurement_space_volume()


def sample_clutter(key: PRNGKeyArray, sensor: RangeBearing, rate: Float[ArrayLike, ""], max_points: int) -> tuple[Float[Array, "max_points 2"], Bool[Array, " max_points"]]:
    """Poisson(rate) clutter points uniform over the field of view.

    Returns (z (max_points, 2), valid (max_points,)); the count is truncated at
    `max_points` (choose it so that the truncation probability is negligible).
    """
    kn, kz = jax.random.split(key)
    n = jax.random.poisson(kn, rate)
    return sensor.sample_in_view(kz, (max_points,)), jnp.arange(max_points) < n
