"""Input checks at the API boundary: clear errors before anything is compiled."""

from __future__ import annotations

import math

import numpy as np
from jaxtyping import ArrayLike, Bool, Float

from jaxslam.types import Gaussian, Observations


def where_first(mask: Bool[ArrayLike, "..."], axes: tuple[str, ...]) -> str:
    """Where the first True of `mask` lies along its leading axes, named by `axes` (e.g. "run 0, step 5")."""
    first = np.argwhere(np.asarray(mask))[0]
    return ", ".join(f"{axis} {i}" for axis, i in zip(axes, first))


def as_finite_array(
    name: str, x: Float[ArrayLike, "..."], shape: tuple | None = None, ndim: int | None = None, axes: tuple[str, ...] | None = None
) -> Float[np.ndarray, "..."]:
    """Return `x` as a NumPy array after checking shape (None = any size) and
    finiteness; `axes` names the leading axes, to say where a NaN is (e.g. ("run", "step"))."""
    a = np.asarray(x)
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {a.shape}")
    if shape is not None:
        if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
            want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        where = f" (first at {where_first(~np.isfinite(a), axes)})" if axes else ""
        raise ValueError(f"{name} contains {bad} NaN or infinite values{where}")
    return a


def check_covariance(name: str, cov: Float[ArrayLike, "*batch d d"], dim: int | None = None, allow_semidefinite: bool = False) -> Float[np.ndarray, "*batch d d"]:
    """Check that `cov` (..., d, d) is a finite, symmetric, positive-(semi)definite matrix."""
    c = as_finite_array(name, cov)
    if c.ndim < 2 or c.shape[-1] != c.shape[-2]:
        raise ValueError(f"{name} must be a square matrix, got shape {c.shape}")
    if dim is not None and c.shape[-1] != dim:
        raise ValueError(f"{name} must be {dim}x{dim}, got {c.shape[-2]}x{c.shape[-1]}")
    scale = max(1.0, float(np.max(np.abs(c)))) if c.size else 1.0
    if not np.allclose(c, np.swapaxes(c, -1, -2), atol=1e-9 * scale):
        raise ValueError(f"{name} is not symmetric")
    eig = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, -1, -2)))
    tol = -1e-12 * scale
    if allow_semidefinite:
        if np.any(eig < tol):
            raise ValueError(f"{name} is not positive semi-definite (min eigenvalue {eig.min():.3g})")
    elif np.any(eig <= 0.0):
        raise ValueError(f"{name} is not positive definite (min eigenvalue {eig.min():.3g})")
    return c


def is_concrete(x: object) -> bool:
    """True when `x` holds values (not a tracer inside jit/vmap/grad)."""
    import jax

    return not isinstance(x, jax.core.Tracer)


def check_filter_inputs(
    *, state_dim: int, control_dim: int, covariances: dict, prior: Gaussian, controls: Float[ArrayLike, "T m"], observations: Observations
) -> None:
    """Shape checks (always) and value checks (when the inputs are concrete) for a
    filter's `run`: controls (T, m), observations with leading axis T and K
    slots, prior mean (D,) and cov (D, D), named noise covariances."""
    t_steps = np.shape(controls)[0] if np.ndim(controls) == 2 else None
    if np.ndim(controls) != 2 or np.shape(controls)[1] != control_dim:
        raise ValueError(f"controls must have shape (T, {control_dim}), got {np.shape(controls)}")
    z, valid, label = observations
    if np.ndim(z) != 3 or np.shape(z)[0] != t_steps or np.shape(z)[2] != 2:
        raise ValueError(f"observations.z must have shape ({t_steps}, K, 2), got {np.shape(z)}")
    k = np.shape(z)[1]
    for name, a in (("valid", valid), ("label", label)):
        if np.shape(a) != (t_steps, k):
            raise ValueError(f"observations.{name} must have shape ({t_steps}, {k}), got {np.shape(a)}")
    if np.shape(prior.mean) != (state_dim,) or np.shape(prior.cov) != (state_dim, state_dim):
        raise ValueError(f"prior must have mean ({state_dim},) and cov ({state_dim}, {state_dim}), got {np.shape(prior.mean)} and {np.shape(prior.cov)}")
    for name, (cov, dim) in covariances.items():
        if np.shape(cov) != (dim, dim):
            raise ValueError(f"{name} must be {dim}x{dim}, got shape {np.shape(cov)}")
    if is_concrete(controls):
        as_finite_array("controls", controls)
    if is_concrete(z) and is_concrete(valid):
        zz, vv = np.asarray(z), np.asarray(valid, bool)
        if not np.all(np.isfinite(zz[vv])):
            raise ValueError("observations.z contains NaN or infinite values in valid slots")
    if is_concrete(prior.mean):
        as_finite_array("prior mean", prior.mean)
    if is_concrete(prior.cov):
        check_covariance("prior cov", prior.cov, allow_semidefinite=True)
    for name, (cov, _) in covariances.items():
        if is_concrete(cov):
            check_covariance(name, cov, allow_semidefinite=name == "control_cov")


def is_number(value: object) -> bool:
    """True for a finite Python int or float (a bool is not a number here)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_int(name: str, value: object, *, allow_zero: bool = False) -> None:
    """`value` must be a Python int (not a bool), positive, or non-negative with `allow_zero`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < (0 if allow_zero else 1):
        raise ValueError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} int, got {value!r}")


def check_positive_number(name: str, value: object, unit: str = "") -> None:
    """`value` must be a finite positive number (`unit` is named in the message, e.g. "s")."""
    if not (is_number(value) and value > 0):
        raise ValueError(f"{name} must be a positive number{f' [{unit}]' if unit else ''}, got {value!r}")


def check_noise_covariances(
    control_cov: Float[ArrayLike, "m m"], meas_cov: Float[ArrayLike, "2 2"], control_dim: int
) -> tuple[Float[np.ndarray, "m m"], Float[np.ndarray, "2 2"]]:
    """(control_cov (m, m), meas_cov (2, 2)) as NumPy arrays: control_cov positive semi-definite, meas_cov positive definite."""
    q = check_covariance("control_cov", control_cov, dim=control_dim, allow_semidefinite=True)
    return q, check_covariance("meas_cov", meas_cov, dim=2)
