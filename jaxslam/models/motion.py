"""Vehicle motion models x' = f(x, u, dt).

Each model is a small frozen dataclass (hashable, so it can sit in a filter's
static config) with
- `dim`, `control_dim`: sizes of the state x and the control u;
- `__call__(x, u, dt) -> x'`: the noise-free transition;
- `jacobians(x, u, dt) -> (F, G)` with F = df/dx (dim, dim) and
  G = df/du (dim, control_dim); autodiff by default, analytic where cheaper.
Control noise enters the filter through G: Q_x = G Q_u G^T.
The first three state entries are always the pose (x [m], y [m], heading [rad]).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def _sinc(x: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
    """sin(x)/x, finite with finite derivatives at x = 0."""
    return jnp.sinc(x / jnp.pi)


class MotionModel(abc.ABC):
    """Base of the motion models: subclasses define `dim`, `control_dim`, `__call__`."""

    name: ClassVar[str]
    dim: ClassVar[int] = 3
    control_dim: ClassVar[int] = 2

    @abc.abstractmethod
    def __call__(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> Float[Array, " D"]:
        """x' (dim,) from x (dim,), u (control_dim,), dt [s]."""

    def jacobians(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> tuple[Float[Array, "D D"], Float[Array, "D m"]]:
        """(F, G) = (df/dx, df/du) by forward-mode autodiff."""
        return jax.jacfwd(self, argnums=(0, 1))(x, u, dt)

    def to_dict(self) -> dict:
        """Name and parameters, as stored in data files (`make_motion_model` inverts it)."""
        return {"motion_model": self.name, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True)
class Unicycle(MotionModel):
    """Speed / turn-rate model, u = (v [m/s], w [rad/s]).

    exact=True integrates the constant-turn arc exactly,
        x' = x + v dt cos(th + w dt / 2) sinc(w dt / 2)   (and y with sin),
        th' = th + w dt,
    which equals x + v/w (sin(th + w dt) - sin th) and stays finite, with
    finite gradients, as w -> 0. exact=False is the first-order Euler form
    x' = x + v dt cos th.
    """

    exact: bool = True
    name: ClassVar[str] = "unicycle"

    def __call__(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> Float[Array, " D"]:
        v, w = u[0], u[1]
        th = x[2]
        if self.exact:
            half = 0.5 * w * dt
            s = v * dt * _sinc(half)
            dx, dy = s * jnp.cos(th + half), s * jnp.sin(th + half)
        else:
            dx, dy = v * dt * jnp.cos(th), v * dt * jnp.sin(th)
        return x + jnp.stack([dx, dy, w * dt])

    def jacobians(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> tuple[Float[Array, "D D"], Float[Array, "D m"]]:
        if self.exact:
            return super().jacobians(x, u, dt)
        v, th = u[0], x[2]
        c, s = jnp.cos(th), jnp.sin(th)
        one, zero = jnp.ones_like(th), jnp.zeros_like(th)
        f = jnp.array([[one, zero, -v * dt * s], [zero, one, v * dt * c], [zero, zero, one]])
        g = jnp.array([[dt * c, zero], [dt * s, zero], [zero, dt * one]])
        return f, g


@dataclasses.dataclass(frozen=True)
class Bicycle(MotionModel):
    """Bailey's simulator vehicle, u = (V [m/s], G [rad] steering angle):

        x' = x + V dt cos(th + G),  y' = y + V dt sin(th + G),
        th' = th + V dt sin(G) / wheelbase.
    """

    wheelbase: float = 4.0
    name: ClassVar[str] = "bicycle"

    def __call__(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> Float[Array, " D"]:
        v, g = u[0], u[1]
        a = x[2] + g
        return x + jnp.stack([v * dt * jnp.cos(a), v * dt * jnp.sin(a), v * dt * jnp.sin(g) / self.wheelbase])

    def jacobians(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> tuple[Float[Array, "D D"], Float[Array, "D m"]]:
        v, g = u[0], u[1]
        a = x[2] + g
        ca, sa = jnp.cos(a), jnp.sin(a)
        one, zero = jnp.ones_like(a), jnp.zeros_like(a)
        f = jnp.array([[one, zero, -v * dt * sa], [zero, one, v * dt * ca], [zero, zero, one]])
        g_ = jnp.array(
            [
                [dt * ca, -v * dt * sa],
                [dt * sa, v * dt * ca],
                [dt * jnp.sin(g) / self.wheelbase, v * dt * jnp.cos(g) / self.wheelbase],
            ]
        )
        return f, g_


@dataclasses.dataclass(frozen=True)
class Ackermann(MotionModel):
    """Vehicle of the RFS-SLAM tutorial (Adams et al., Eq. 12), origin at the rear axle.

    u = (V [m/s] measured by the wheel encoder, steering angle [rad]). The
    encoder sits `encoder_offset` [m] left of the centre line, so the centre
    speed is Vc = V / (1 - tan(steer) encoder_offset / wheelbase) (Guivant and
    Nebot's Victoria Park car; encoder_offset = 0 gives the tutorial's model):

        x' = x + dt Vc cos th,  y' = y + dt Vc sin th,
        th' = th + dt Vc tan(steer) / wheelbase.
    The laser's offset from the rear axle belongs to the sensor model.
    """

    wheelbase: float = 2.83
    encoder_offset: float = 0.0
    name: ClassVar[str] = "ackermann"

    def __call__(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> Float[Array, " D"]:
        t = jnp.tan(u[1])
        vc = u[0] / (1.0 - t * self.encoder_offset / self.wheelbase)
        th = x[2]
        return x + dt * jnp.stack([vc * jnp.cos(th), vc * jnp.sin(th), vc * t / self.wheelbase])


@dataclasses.dataclass(frozen=True)
class ConstantVelocity(MotionModel):
    """Constant-velocity model with the velocity in the state (lecture notes, visual SLAM).

    State (x, y, th, v [m/s], w [rad/s]); u = (dv, dw) velocity impulses over
    the step (zero-mean, their covariance is the process noise):
        (v', w') = (v + dv, w + dw), pose advanced by the exact turn-rate arc with (v', w').
    """

    name: ClassVar[str] = "constant_velocity"
    dim: ClassVar[int] = 5

    def __call__(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> Float[Array, " D"]:
        vel = x[3:5] + u
        pose = Unicycle(exact=True)(x[:3], vel, dt)
        return jnp.concatenate([pose, vel])


@dataclasses.dataclass(frozen=True)
class RandomWalk(MotionModel):
    """Random walk x' = x + u on the pose (u = displacement [m, m, rad], zero-mean
    noise); F = I and G = I, so with a linear sensor the EKF is the Kalman filter."""

    name: ClassVar[str] = "random_walk"
    control_dim: ClassVar[int] = 3

    def __call__(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> Float[Array, " D"]:
        return x + u

    def jacobians(self, x: Float[ArrayLike, " D"], u: Float[ArrayLike, " m"], dt: Float[ArrayLike, ""]) -> tuple[Float[Array, "D D"], Float[Array, "D m"]]:
        eye = jnp.eye(3, dtype=jnp.result_type(x, u))
        return eye, eye


MOTION_MODELS: dict[str, type[MotionModel]] = {
    cls.name: cls for cls in (Unicycle, Bicycle, Ackermann, ConstantVelocity, RandomWalk)
}


def make_motion_model(name: str, **params: float | bool) -> MotionModel:
    """Build a motion model from its name and parameters (as written by `to_dict`)."""
    if name not in MOTION_MODELS:
        raise ValueError(f"unknown motion model {name!r}; known: {sorted(MOTION_MODELS)}")
    cls = MOTION_MODELS[name]
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(params) - fields
    if unknown:
        raise ValueError(f"motion model {name!r} takes {sorted(fields) or 'no parameters'}, got {sorted(unknown)}")
    return cls(**params)
