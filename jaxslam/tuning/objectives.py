"""Tuning objectives: pure functions of (natural noise params, batch of runs).

Each objective `f(filt, params, natural, batch, initial_cov)` runs a filter
(`jaxslam.filters.base.Filter` and its params) over a batch of runs (vmapped)
with the noise covariances built from the natural parameters and reduces its
outputs to a scalar:
- `nll`: negative log marginal likelihood of the observations, the sum over
  steps of the filter's innovation log-likelihoods, averaged over runs. Exact
  for linear-Gaussian models; for EKF-SLAM it is the EKF's approximation,
  conditional on the first sighting of each landmark (whose initialisation
  carries no likelihood). For particle filters the filter's log_likelihood is
  the log of the particle estimate of p(z_t | z_1:t-1); with stop-gradient
  resampling its gradient is the Fisher-identity score estimate.
- `nis`: (filters with an `NormalisedInnovation`) calibration of the normalised innovation squared,
  log(sum NIS / sum dof)^2 (zero when the NIS matches its degrees of freedom;
  needs no ground truth);
- `nees`: log(ANEES / 3)^2 of the pose (needs truth);
- `rmse`: position RMSE [m] (needs truth).
`objective_values` gives several of them from one pass of the filter.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray, PyTree

from jaxslam.analysis import pose_error, pose_nees
from jaxslam.linalg import is_full_rank
from jaxslam.tuning.parameters import noise_covariances
from jaxslam.filters.base import Filter, run
from jaxslam.types import Gaussian, NormalisedInnovation, Observations, SimData


class Batch(NamedTuple):
    """A batch of B runs as jnp arrays (see jaxslam.datafile for the fields)."""

    controls: jax.Array
    observations: Observations
    initial_pose: jax.Array
    truth_pose: jax.Array | None
    keys: jax.Array


def make_batch(data: SimData, runs: Int[ArrayLike, " B"], key: PRNGKeyArray) -> Batch:
    """The runs `runs` (indices) of `data`, with one PRNG key each (for particle filters)."""
    idx = np.asarray(runs)
    sel = data.select(idx)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.asarray(idx))
    obs = Observations(jnp.asarray(sel.z), jnp.asarray(sel.valid), jnp.asarray(sel.label, dtype=jnp.int32))
    truth = None if sel.truth_pose is None else jnp.asarray(sel.truth_pose)
    return Batch(jnp.asarray(sel.controls), obs, jnp.asarray(sel.initial_pose), truth, keys)


def filter_outputs(filt: Filter, params: PyTree, natural: dict, batch: Batch, initial_cov: Float[ArrayLike, "D D"]) -> PyTree:
    """Per-step outputs of the filter on every run of the batch (leading axis B), with its
    params' noise covariances replaced by those of the natural values."""
    q, r = noise_covariances(natural)
    params = params._replace(control_cov=q, meas_cov=r)
    p0 = jnp.asarray(initial_cov, float)

    def one(x0, u, obs, key):
        return run(filt, params, Gaussian(x0, p0), u, obs, key if filt.uses_key else None)[1]

    return jax.vmap(one)(batch.initial_pose, batch.controls, batch.observations, batch.keys)


def _nll(out: PyTree, batch: Batch) -> Float[Array, ""]:
    return -jnp.mean(jnp.sum(out.core.log_likelihood, axis=-1))


def _innovation(out: PyTree) -> NormalisedInnovation | None:
    return next((extra for extra in out[1:] if type(extra) is NormalisedInnovation), None)


def _nis(out: PyTree, batch: Batch) -> Float[Array, ""]:
    innovation = _innovation(out)
    return jnp.log(jnp.sum(innovation.nis) / jnp.maximum(jnp.sum(innovation.nis_dof), 1.0)) ** 2


def _nees(out: PyTree, batch: Batch) -> Float[Array, ""]:
    cov = out.core.pose_cov[..., :3, :3]
    usable = jax.lax.stop_gradient(is_full_rank(cov))  # NEES undefined for a singular covariance
    safe_cov = jnp.where(usable[..., None, None], cov, jnp.eye(3))
    e = pose_nees(out.core.pose_mean[..., :3], safe_cov, batch.truth_pose)
    anees = jnp.sum(jnp.where(usable, e, 0.0)) / jnp.maximum(jnp.sum(usable), 1)
    return jnp.log(anees / 3.0) ** 2


def _rmse(out: PyTree, batch: Batch) -> Float[Array, ""]:
    err = pose_error(out.core.pose_mean[..., :3], batch.truth_pose)
    return jnp.sqrt(jnp.mean(jnp.sum(err[..., :2] ** 2, axis=-1)))


_REDUCTIONS = {"nll": _nll, "nis": _nis, "nees": _nees, "rmse": _rmse}
_NEED_TRUTH = ("nees", "rmse")


def objective_values(
    filt: Filter, params: PyTree, natural: dict, batch: Batch, initial_cov: Float[ArrayLike, "D D"], names: tuple[str, ...]
) -> dict[str, Float[Array, ""]]:
    """The objectives `names` (keys of OBJECTIVES) of one pass of the filter over the batch:
    {name: scalar}. Cheaper than calling each objective, which runs the filter every time."""
    for name in names:
        if name not in _REDUCTIONS:
            raise ValueError(f"unknown objective {name!r}; known: {', '.join(_REDUCTIONS)}")
        if name in _NEED_TRUTH and batch.truth_pose is None:
            raise ValueError(f"the {name} objective needs ground truth (truth_pose) in the data")
    out = filter_outputs(filt, params, natural, batch, initial_cov)
    if "nis" in names and _innovation(out) is None:
        raise ValueError(f"the nis objective needs a filter with an innovation; {filt.name} has none")
    return {name: _REDUCTIONS[name](out, batch) for name in names}


def nll(filt: Filter, params: PyTree, natural: dict, batch: Batch, initial_cov: Float[ArrayLike, "D D"]) -> Float[Array, ""]:
    """Negative log marginal likelihood: minus the sum over steps of the filter's log-likelihoods, averaged over the B runs."""
    return objective_values(filt, params, natural, batch, initial_cov, ("nll",))["nll"]


def nis(filt: Filter, params: PyTree, natural: dict, batch: Batch, initial_cov: Float[ArrayLike, "D D"]) -> Float[Array, ""]:
    """NIS calibration log(sum NIS / sum dof)^2 over the batch (zero when the NIS matches its dof); needs a `NormalisedInnovation`."""
    return objective_values(filt, params, natural, batch, initial_cov, ("nis",))["nis"]


def nees(filt: Filter, params: PyTree, natural: dict, batch: Batch, initial_cov: Float[ArrayLike, "D D"]) -> Float[Array, ""]:
    """Pose consistency log(ANEES / 3)^2 over the batch's steps with a full-rank pose covariance; needs truth_pose."""
    return objective_values(filt, params, natural, batch, initial_cov, ("nees",))["nees"]


def rmse(filt: Filter, params: PyTree, natural: dict, batch: Batch, initial_cov: Float[ArrayLike, "D D"]) -> Float[Array, ""]:
    """Position RMSE [m] over the batch's runs and steps; needs truth_pose."""
    return objective_values(filt, params, natural, batch, initial_cov, ("rmse",))["rmse"]


OBJECTIVES = {"nll": nll, "nis": nis, "nees": nees, "rmse": rmse}


def get_objective(name: str) -> Callable[[Filter, PyTree, dict, Batch, Float[ArrayLike, "D D"]], Float[Array, ""]]:
    """The objective `name` of `OBJECTIVES` (nll, nis, nees, rmse); a ValueError naming them otherwise."""
    if name not in OBJECTIVES:
        raise ValueError(f"unknown objective {name!r}; known: {', '.join(OBJECTIVES)}")
    return OBJECTIVES[name]
