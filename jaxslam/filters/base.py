"""The filter protocol: what every SLAM filter is, the one generic `run`, and option declarations.

A filter is built from its static config (`ekf.build(config)`, `rbphd.build(config)`,
...) into an object with pure functions over pytrees:

    state          = filt.init(params, prior, key)
    state, output  = filt.step(params, state, control, observations, key)
    estimate       = filt.final_map(state)                  # a MapEstimate
    final, outputs = run(filt, params, prior, controls, observations, key)

`output` is a NamedTuple whose first field `core` is a `StepOutput` (pose
mean and covariance, log-likelihood, overflow); its other fields are the
family's typed extras (`jaxslam.types`: `NormalisedInnovation`, `ParticleDiagnostics`,
...) or None where a configuration does not produce them. A filter without a
quantity does not invent it; the metrics of `jaxslam.analysis.run_metrics`
are chosen by the types of the extras present.

A filter module also declares its `Family`: the filter names it builds, how
to build one from models and noise (`make`), and its `Option`s. The
registry, the command line, `bench` and the Monte-Carlo runner read those
declarations, so no other module lists filter names.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple, Protocol, TypeVar, runtime_checkable

import jax
from jaxtyping import Array, Float, PRNGKeyArray

from jaxslam.types import Gaussian, MapEstimate, Observations, Truth
from jaxslam.validation import as_finite_array, is_concrete

Params = TypeVar("Params")
State = TypeVar("State")
Output = TypeVar("Output")


@runtime_checkable
class Filter(Protocol[Params, State, Output]):
    """A SLAM filter with its static config bound (hashable: usable as a static jit argument).

    name: the registry name; config: the frozen config it was built from;
    uses_key: whether init/step draw random numbers (particle filters);
    needs_truth: whether step needs the true states (`Truth`; the EKF's
    "ideal" variant), ignored by the others; labelled_map: whether map slot
    i holds the landmark the scans label i (known association), so that
    the map can be compared with the truth slot by slot; remat: whether
    `run` recomputes each step in the backward pass (jax.checkpoint).
    """

    name: str
    config: Any
    uses_key: bool
    needs_truth: bool
    labelled_map: bool
    remat: bool

    def check(self, params: Params, prior: Gaussian, controls: Float[Array, "T m"], observations: Observations) -> None:
        """ValueError for inputs the filter cannot take (shapes always; values when concrete)."""

    def init(self, params: Params, prior: Gaussian, key: PRNGKeyArray | None) -> State:
        """The state before the first step; prior: the vehicle's Gaussian, mean (D,), cov (D, D)."""

    def step(
        self, params: Params, state: State, control: Float[Array, " m"], observations: Observations, key: PRNGKeyArray | None, truth: Truth | None = None
    ) -> tuple[State, Output]:
        """One control and one scan (z (K, 2), valid (K,), label (K,)); truth: (3,) pose and (L, 2) landmarks, or None."""

    def final_map(self, state: State) -> MapEstimate:
        """The map estimate of a state."""


def run(
    filt: Filter[Params, State, Output],
    params: Params,
    prior: Gaussian,
    controls: Float[Array, "T m"],
    observations: Observations,
    key: PRNGKeyArray | None = None,
    truth: Truth | None = None,
) -> tuple[State, Output]:
    """Filter a whole sequence with one `lax.scan` of `filt.step`.

    controls (T, m); observations with leading axis T; key: split into the
    key of `init` and T step keys (None for a filter that draws nothing);
    truth: pose (T, 3), the true pose after each control, and landmarks
    (L, 2), for a filter with `needs_truth` (ignored otherwise). Inputs are
    checked by `filt.check` (shapes always, values when concrete). Returns
    (final state, outputs stacked over T).
    """
    filt.check(params, prior, controls, observations)
    steps = jax.numpy.shape(controls)[0]
    if filt.needs_truth:
        truth = check_truth(truth, steps, filt.config.num_landmarks, filt.name)
    else:
        truth = None
    if key is None:
        if filt.uses_key:
            raise ValueError(f"filter {filt.name!r} draws random numbers: give it a key")
        init_key = step_keys = None
    else:
        init_key, rest = jax.random.split(key)
        step_keys = jax.random.split(rest, steps)
    landmarks = None if truth is None else truth.landmarks

    def body(state, inputs):
        control, obs, k, pose = inputs
        return filt.step(params, state, control, obs, k, None if pose is None else Truth(pose, landmarks))

    if filt.remat:
        body = jax.checkpoint(body, prevent_cse=False)
    poses = None if truth is None else truth.pose
    return jax.lax.scan(body, filt.init(params, prior, init_key), (controls, observations, step_keys, poses))


def check_truth(truth: Truth | None, steps: int, num_landmarks: int, name: str) -> Truth:
    """The truth of filter `name`, which needs it, as arrays: pose (T, 3), landmarks (L, 2).

    A ValueError when it is missing or misshapen, or (when concrete) not finite.
    """
    if truth is None or truth.pose is None or truth.landmarks is None:
        raise ValueError(f"filter {name!r} linearises at the true states and needs the true poses and landmarks: give truth=Truth(pose (T, 3), landmarks (L, 2))")
    if jax.numpy.shape(truth.pose) != (steps, 3):
        raise ValueError(f"truth.pose must have shape ({steps}, 3), got {jax.numpy.shape(truth.pose)}")
    if jax.numpy.shape(truth.landmarks) != (num_landmarks, 2):
        raise ValueError(f"truth.landmarks must have shape ({num_landmarks}, 2), got {jax.numpy.shape(truth.landmarks)}")
    for name, a in (("truth.pose", truth.pose), ("truth.landmarks", truth.landmarks)):
        if is_concrete(a):
            as_finite_array(name, a)
    return Truth(jax.numpy.asarray(truth.pose), jax.numpy.asarray(truth.landmarks))


@dataclasses.dataclass(frozen=True)
class Option:
    """One option of a filter family, declared once.

    name: keyword of the family's `make` (and --name-with-dashes on the
    command line); type: int, float, str or bool (a flag); default: the
    value when not given (None: the family's own rule, said in `help`);
    help: one line for users; choices: the legal values of a str option
    (None: any; the config checks the rest); variants: the filter names it
    applies to (None: every name of the family); from_scenario: the default
    taken from a simulated scenario, a function of its sensing
    {"detection_prob", "clutter_rate", "gates"} returning a value or None;
    flag: the command-line name when it is not the name with dashes.
    """

    name: str
    type: type
    default: Any
    help: str
    choices: tuple | None = None
    variants: tuple[str, ...] | None = None
    from_scenario: Callable[[dict], Any] | None = None
    flag: str | None = None

    @property
    def cli_flag(self) -> str:
        """The command-line option, e.g. "--innovation-gate"."""
        return "--" + (self.flag or self.name.replace("_", "-"))

    def applies_to(self, name: str) -> bool:
        return self.variants is None or name in self.variants


def _true_count_capacity(true_count: int, options: dict) -> int:
    """The default map capacity L of a family: the number of true landmarks."""
    return true_count


def _landmarks_capacity(landmarks: int) -> int:
    """The default bench map capacity L: the number of landmarks simulated."""
    return landmarks


class Built(NamedTuple):
    """A filter and the params it was made with (what `Family.make` returns)."""

    filter: Filter
    params: Any


@dataclasses.dataclass(frozen=True)
class Family:
    """A filter module's declaration.

    names: the filter names it builds, each with a one-line description;
    make(name, motion, sensor, num_landmarks, dt, control_cov, meas_cov,
    *, slots, **options) -> Built: the named filter for the models, map
    capacity L, step dt [s], noise covariances and K = `slots` observation
    slots per scan; options: its `Option`s; default_capacity(true_count,
    options) -> int: the map capacity L for a data set with that many true
    landmarks; bench: how `jaxslam bench` times it (None: not benchmarked).
    """

    names: dict[str, str]
    make: Callable[..., Built]
    options: tuple[Option, ...]
    default_capacity: Callable[[int, dict], int] = _true_count_capacity
    bench: BenchSetup | None = None

    def option(self, name: str) -> Option | None:
        return next((o for o in self.options if o.name == name), None)


@dataclasses.dataclass(frozen=True)
class BenchSetup:
    """How `jaxslam bench` times a family.

    scenario(steps, landmarks) -> Scenario: the simulated data;
    options(particles, landmarks) -> dict: the options `make` gets;
    capacity(landmarks) -> int: the map capacity L given to `make`;
    reference(filter, params, data, initial_cov, runs, seed) -> None: the
    independent NumPy version, one run at a time, on the first `runs` runs
    of `data`; numpy_runs: its default run count (at most R).
    """

    scenario: Callable
    options: Callable[[int, int], dict]
    reference: Callable
    numpy_runs: int
    capacity: Callable[[int], int] = _landmarks_capacity
