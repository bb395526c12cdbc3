"""Per-run metrics of a filter's outputs, chosen by the types of the output's extras.

A filter's step output is a NamedTuple: a `StepOutput` core, then typed
extras (`jaxslam.types`). `run_metrics(outputs, truth)` looks every extra
up in `METRICS` by its type and returns the per-run arrays its metric
computes (in a compiled program, before the host reduces them over runs).
Extras without a metric (ParticleDiagnostics, LandmarkMarginals) add
nothing. A new extra type gets its metric here, one entry.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxslam.analysis.association import association_accuracy
from jaxslam.types import AssociationDecisions, GateCount, NormalisedInnovation, LandmarkCount, Observations


class RunTruth(NamedTuple):
    """What a run's metrics compare with: observations (leading axis T), the true landmark
    count L_true (static) and the filter's map capacity (static)."""

    observations: Observations
    true_landmarks: int
    capacity: int


def innovation_metrics(x: NormalisedInnovation, truth: RunTruth) -> dict:
    """nis, nis_dof (T,): the NIS sequence and its degrees of freedom."""
    return {"nis": x.nis, "nis_dof": x.nis_dof}


def association_metrics(x: AssociationDecisions, truth: RunTruth) -> dict:
    """The run's association counts (`association_accuracy`, summed over T) as association_<count>,
    landmarks_created and association_truncated (scans whose search stopped at its bound)."""
    obs = truth.observations
    counts = association_accuracy(obs.label, obs.valid, x.labels, x.created, truth.true_landmarks, truth.capacity)
    return dict(
        {f"association_{name}": jnp.sum(count) for name, count in counts._asdict().items()},
        landmarks_created=jnp.sum(x.created & obs.valid).astype(jnp.int32),
        association_truncated=jnp.sum(x.truncated).astype(jnp.int32),
    )


def gate_metrics(x: GateCount, truth: RunTruth) -> dict:
    """observations_gated (): the observations the innovation gate left out of the run."""
    return {"observations_gated": jnp.sum(x.gated).astype(jnp.int32)}


def count_metrics(x: LandmarkCount, truth: RunTruth) -> dict:
    """landmark_count (T,): the estimated number of landmarks at every step."""
    return {"landmark_count": x.count}


METRICS: dict[type, Callable[[NamedTuple, RunTruth], dict]] = {
    NormalisedInnovation: innovation_metrics,
    AssociationDecisions: association_metrics,
    GateCount: gate_metrics,
    LandmarkCount: count_metrics,
}
"""The metric of each extra type."""


def run_metrics(outputs: NamedTuple, truth: RunTruth) -> dict[str, jax.Array]:
    """The per-run metrics of a run's stacked outputs (core first, then the extras)."""
    found: dict[str, jax.Array] = {}
    for extra in outputs[1:]:
        metric = METRICS.get(type(extra))
        if metric is not None:
            found.update(metric(extra, truth))
    return found
