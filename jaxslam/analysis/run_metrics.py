"""Metrics of a filter's outputs, chosen by the types of the output's extras.

A filter's step output is a NamedTuple: a `StepOutput` core, then typed
extras (`jaxslam.types`). Each extra type with a metric has one `Metric`
in `METRICS`: `per_run` computes per-run arrays from the stacked outputs
(in the compiled program, `run_metrics`), `summary` reduces a study's
arrays over runs on the host (into summary.json), `rows` formats them for
the command line. Extras without a metric (ParticleDiagnostics,
LandmarkMarginals) add nothing. A new extra type gets its metric here, one
entry; the Monte-Carlo runner and the command line need no edit.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

import jax
import jax.numpy as jnp

from jaxslam.analysis.association import association_accuracy
from jaxslam.analysis.consistency import chi2_average_test
from jaxslam.types import AssociationDecisions, GateCount, InformationSparsity, LandmarkCount, MixtureUse, NormalisedInnovation, Observations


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
    """The run's association counts (`association_accuracy`, summed over T) as `association_<count>`,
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


def mixture_metrics(x: MixtureUse, truth: RunTruth) -> dict:
    """mixture_capped (): the steps at which the capacity cap dropped a component;
    mixture_components (): the most components a particle held."""
    return {"mixture_capped": jnp.sum(x.capped).astype(jnp.int32), "mixture_components": jnp.max(x.components)}


def sparsity_metrics(x: InformationSparsity, truth: RunTruth) -> dict:
    """info_nonzeros, info_entries (T,): the information matrix's non-zero and total entries per step."""
    return {"info_nonzeros": x.nonzeros, "info_entries": x.entries}


def innovation_summary(r: dict, confidence: float) -> dict:
    """anis: time average of the dof-normalised ANIS (about 1); frac_inside_nis: fraction of the
    steps with observations inside its chi-square bounds (`jaxslam.analysis.consistency_summary`)."""
    test = chi2_average_test(np.asarray(r["nis"], float), r["nis_dof"], confidence)
    return {"anis": float(np.mean(test.normalised[test.valid])) if np.any(test.valid) else float("nan"), "frac_inside_nis": test.fraction_inside}


def innovation_rows(s: dict) -> list:
    if "anis" not in s:
        return []
    return [("ANIS / dof", f"{s['anis']:.3f}"), ("NIS steps inside bounds", f"{100 * s['frac_inside_nis']:.1f} %")]


def association_summary(r: dict, confidence: float) -> dict:
    """landmarks_created (mean per run), association_truncated_scans; with labelled truth the
    fractions association_accuracy, association_mispaired (of all valid observations),
    association_accuracy_detections (of the observations of true landmarks), clutter_paired
    (of the clutter points)."""
    out = {"landmarks_created": float(r["landmarks_created"].mean()), "association_truncated_scans": int(r["association_truncated"].sum())}
    if r.get("landmarks") is not None:
        total = max(int(r["association_observations"].sum()), 1)
        out.update(
            association_accuracy=float(r["association_right"].sum() / total),
            association_mispaired=float(r["association_mispaired"].sum() / total),
            association_accuracy_detections=float(r["association_detections_right"].sum() / max(int(r["association_detections"].sum()), 1)),
            clutter_paired=float(r["association_clutter_paired"].sum() / max(int(r["association_clutter"].sum()), 1)),
        )
    return out


def association_rows(s: dict) -> list:
    if "landmarks_created" not in s:
        return []
    rows = [("landmarks created / run", f"{s['landmarks_created']:.1f}")]
    if "association_accuracy" in s:
        rows.append(("association accuracy", f"{100 * s['association_accuracy']:.2f} % ({100 * s['association_mispaired']:.2f} % mispaired)"))
        rows.append(("detections labelled right", f"{100 * s['association_accuracy_detections']:.2f} % (clutter paired {100 * s['clutter_paired']:.2f} %)"))
    return rows


def gate_summary(r: dict, confidence: float) -> dict:
    return {"observations_gated": int(r["observations_gated"].sum())}


def gate_rows(s: dict) -> list:
    if "observations_gated" not in s:
        return []
    return [("observations gated out", str(s["observations_gated"]))]


def count_summary(r: dict, confidence: float) -> dict:
    """landmark_count_final {"estimated", "true"}: means over runs of the final estimated count and of
    the true landmarks seen (with labelled truth)."""
    if r.get("landmarks") is None or r.get("true_count_seen") is None:
        return {}
    return {"landmark_count_final": {"estimated": float(r["landmark_count"][:, -1].mean()), "true": float(r["true_count_seen"][:, -1].mean())}}


def count_rows(s: dict) -> list:
    if "landmark_count_final" not in s:
        return []
    count = s["landmark_count_final"]
    return [("landmarks estimated / seen", f"{count['estimated']:.1f} / {count['true']:.1f}")]


def mixture_summary(r: dict, confidence: float) -> dict:
    """mixture_capped_fraction: the fraction of the run-steps at which the cap dropped a
    component; mixture_components_max: the most components a particle held in any run."""
    steps = r["log_likelihood"].size
    return {"mixture_capped_fraction": float(r["mixture_capped"].sum() / max(steps, 1)), "mixture_components_max": int(r["mixture_components"].max())}


def mixture_rows(s: dict) -> list:
    if "mixture_capped_fraction" not in s:
        return []
    return [("mixture cap bound", f"{100 * s['mixture_capped_fraction']:.2f} % of run-steps (most components {s['mixture_components_max']})")]


def sparsity_summary(r: dict, confidence: float) -> dict:
    """info_nonzeros, info_entries: means over runs at the final step; info_fraction: their ratio."""
    nonzeros, entries = float(np.mean(r["info_nonzeros"][:, -1])), float(np.mean(r["info_entries"][:, -1]))
    return {"info_nonzeros": nonzeros, "info_entries": entries, "info_fraction": nonzeros / max(entries, 1.0)}


def sparsity_rows(s: dict) -> list:
    if "info_nonzeros" not in s:
        return []
    return [("information non-zeros (final)", f"{s['info_nonzeros']:.0f} of {s['info_entries']:.0f} ({100 * s['info_fraction']:.1f} %)")]


class Metric(NamedTuple):
    """A metric of one extra type.

    per_run(extra stacked over T, RunTruth) -> {name: array}: in the compiled
    program, per run; key: one of its names (present in a study's results
    exactly when the filter outputs the extra); summary(results {name:
    arrays over runs, plus "landmarks" and "true_count_seen"}, confidence)
    -> summary entries; rows(summary) -> [(label, text)] for the command line.
    """

    per_run: Callable[[NamedTuple, RunTruth], dict]
    key: str
    summary: Callable[[dict, float], dict]
    rows: Callable[[dict], list]


METRICS: dict[type, Metric] = {
    NormalisedInnovation: Metric(innovation_metrics, "nis", innovation_summary, innovation_rows),
    AssociationDecisions: Metric(association_metrics, "landmarks_created", association_summary, association_rows),
    GateCount: Metric(gate_metrics, "observations_gated", gate_summary, gate_rows),
    LandmarkCount: Metric(count_metrics, "landmark_count", count_summary, count_rows),
    InformationSparsity: Metric(sparsity_metrics, "info_nonzeros", sparsity_summary, sparsity_rows),
    MixtureUse: Metric(mixture_metrics, "mixture_capped", mixture_summary, mixture_rows),
}
"""The metric of each extra type."""


def run_metrics(outputs: NamedTuple, truth: RunTruth) -> dict[str, jax.Array]:
    """The per-run metrics of a run's stacked outputs (core first, then the extras)."""
    found: dict[str, jax.Array] = {}
    for extra in outputs[1:]:
        metric = METRICS.get(type(extra))
        if metric is not None:
            found.update(metric.per_run(extra, truth))
    return found


def study_summary(results: dict, confidence: float = 0.95) -> dict:
    """The summary entries of every metric whose arrays are in a study's `results`."""
    out: dict = {}
    for metric in METRICS.values():
        if results.get(metric.key) is not None:
            out.update(metric.summary(results, confidence))
    return out


def summary_rows(summary: dict) -> list:
    """The command-line rows of every metric in a study's summary (each metric's rows are empty
    when its entries are not there)."""
    return [row for metric in METRICS.values() for row in metric.rows(summary)]
