"""Unconstrained parameterisations that keep noise valid under gradient steps.

A `Transform` maps an unconstrained real (array) to a valid natural value
and back: `Log` and `Softplus` for standard deviations (> 0), `Logit` for
probabilities (0, 1), `CholeskyLogDiag` for full covariance matrices
(lower Cholesky factor with log-diagonal). A `Parameterisation` holds named
parameters, their transforms and which are trainable; frozen parameters stay
at their value and get no gradient.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float


@dataclasses.dataclass(frozen=True)
class Log:
    """x = exp(u), for positive scalars or arrays."""

    def forward(self, u: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jnp.exp(u)

    def inverse(self, x: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        _check_positive(x)
        return jnp.log(jnp.asarray(x, float))


@dataclasses.dataclass(frozen=True)
class Softplus:
    """x = log(1 + exp(u)), for positive values (gentler than exp for large u)."""

    def forward(self, u: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jax.nn.softplus(u)

    def inverse(self, x: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        _check_positive(x)
        x = jnp.asarray(x, float)
        return x + jnp.log(-jnp.expm1(-x))


@dataclasses.dataclass(frozen=True)
class Logit:
    """x = sigmoid(u), for probabilities in (0, 1)."""

    def forward(self, u: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        return jax.nn.sigmoid(u)

    def inverse(self, x: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
        x = np.asarray(x, float)
        if np.any((x <= 0) | (x >= 1)):
            raise ValueError(f"a probability must lie in (0, 1), got {x}")
        return jnp.log(x) - jnp.log1p(-x)


@dataclasses.dataclass(frozen=True)
class CholeskyLogDiag:
    """A (d, d) covariance = L L^T, L lower with diagonal exp(u_diag); u holds the
    d (d + 1) / 2 free entries (log-diagonal first, then the strict lower part row-major)."""

    dim: int

    def forward(self, u: Float[ArrayLike, " free"]) -> Float[Array, "d d"]:
        d = self.dim
        rows, cols = np.tril_indices(d, -1)
        chol = jnp.diag(jnp.exp(u[:d])).at[rows, cols].set(u[d:])
        return chol @ chol.T

    def inverse(self, x: Float[ArrayLike, "d d"]) -> Float[Array, " free"]:
        x = np.asarray(x, float)
        if x.shape != (self.dim, self.dim):
            raise ValueError(f"expected a {self.dim}x{self.dim} covariance, got shape {x.shape}")
        try:
            chol = np.linalg.cholesky(x)
        except np.linalg.LinAlgError as err:
            raise ValueError("covariance is not positive definite") from err
        rows, cols = np.tril_indices(self.dim, -1)
        return jnp.concatenate([jnp.log(jnp.diag(chol)), jnp.asarray(chol[rows, cols])])


def _check_positive(x: Float[ArrayLike, "*batch"]) -> None:
    if np.any(np.asarray(x) <= 0) or not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"value must be positive and finite, got {x}")


@dataclasses.dataclass(frozen=True)
class Parameterisation:
    """Named parameters with transforms; `trainable` names the ones to fit."""

    transforms: dict
    trainable: tuple

    def __post_init__(self) -> None:
        unknown = set(self.trainable) - set(self.transforms)
        if unknown:
            raise ValueError(f"trainable parameters {sorted(unknown)} are not defined; known: {sorted(self.transforms)}")

    def unconstrain(self, natural: dict) -> tuple[dict, dict]:
        """(trainable unconstrained dict, frozen natural dict) from natural values."""
        missing = set(self.transforms) - set(natural)
        if missing:
            raise ValueError(f"missing values for {sorted(missing)}")
        free = {k: self.transforms[k].inverse(natural[k]) for k in self.trainable}
        frozen = {k: jnp.asarray(v, float) for k, v in natural.items() if k not in self.trainable}
        return free, frozen

    def constrain(self, free: dict, frozen: dict) -> dict:
        """Natural values of all parameters."""
        return {**frozen, **{k: self.transforms[k].forward(u) for k, u in free.items()}}


NOISE_NAMES = ("sigma_v", "sigma_w", "sigma_r", "sigma_b")


def noise_parameterisation(trainable: tuple[str, ...] = NOISE_NAMES, transform: Log | Softplus | Logit | CholeskyLogDiag = Log()) -> Parameterisation:
    """The four noise standard deviations of jaxslam's filters, each through `transform`."""
    return Parameterisation({k: transform for k in NOISE_NAMES}, tuple(trainable))


def noise_covariances(natural: dict) -> tuple[Float[Array, "2 2"], Float[Array, "2 2"]]:
    """(control_cov (2, 2), meas_cov (2, 2)) from sigma_v, sigma_w, sigma_r, sigma_b."""
    q = jnp.diag(jnp.stack([natural["sigma_v"], natural["sigma_w"]]) ** 2)
    r = jnp.diag(jnp.stack([natural["sigma_r"], natural["sigma_b"]]) ** 2)
    return q, r


def to_floats(natural: dict) -> dict:
    """JSON-friendly copy: scalars as floats, arrays as nested lists."""
    out = {}
    for k, v in natural.items():
        a = np.asarray(v)
        out[k] = float(a) if a.ndim == 0 else a.tolist()
    return out


__all__ = ["CholeskyLogDiag", "Log", "Logit", "NOISE_NAMES", "Parameterisation", "Softplus", "noise_covariances", "noise_parameterisation", "to_floats"]
