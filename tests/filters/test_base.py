"""The filter protocol: the generic `run` against a loop over `step`, keys, truth, remat; every
registry filter implements the protocol, with a StepOutput core and typed extras."""

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxslam.types as types
from jaxslam.filters.base import Filter, run
from jaxslam.filters.registry import FILTERS, make_filter
from jaxslam.sim import bench_scenario, observation_slots, simulate
from jaxslam.types import Gaussian, MapEstimate, Observations, StepOutput, Truth
from compiled import run_jit


class ToyOutput(NamedTuple):
    core: StepOutput


@dataclasses.dataclass(frozen=True)
class RandomWalk:
    """A 1-D random walk observed directly, with a random perturbation per step (to test the keys)."""

    name: str = "toy"
    config: None = None
    uses_key: bool = True
    needs_truth: bool = False
    labelled_map: ClassVar[bool] = False
    remat: bool = False

    def check(self, params, prior, controls, observations):
        if controls.ndim != 2:
            raise ValueError("controls must be (T, 1)")

    def init(self, params, prior, key):
        jitter = 0.0 if key is None else 1e-3 * jax.random.normal(key, ())
        return (prior.mean[0] + jitter, prior.cov[0, 0])

    def step(self, params, state, control, observations, key, truth=None):
        mean, var = state
        mean, var = mean + control[0] + (0.0 if key is None else 1e-3 * jax.random.normal(key, ())), var + params
        if truth is not None:
            mean = mean + 0.0 * truth.pose[0]
        z, valid = observations.z[0, 0], observations.valid[0]
        gain = jnp.where(valid, var / (var + 1.0), 0.0)
        mean, var = mean + gain * (z - mean), (1 - gain) * var
        core = StepOutput(jnp.stack([mean]), jnp.reshape(var, (1, 1)), jnp.zeros(()), jnp.zeros((), jnp.int32))
        return (mean, var), ToyOutput(core)

    def final_map(self, state):
        return MapEstimate(jnp.zeros((1, 2)), jnp.zeros((1, 2, 2)), jnp.zeros(1, bool))


def toy_inputs(steps=6):
    controls = jnp.linspace(0.1, 0.6, steps)[:, None]
    obs = Observations(jnp.arange(2.0 * steps).reshape(steps, 1, 2), (jnp.arange(steps) % 2 == 0)[:, None], jnp.zeros((steps, 1), jnp.int32))
    return Gaussian(jnp.zeros(1), jnp.eye(1)), controls, obs


def test_run_is_a_loop_over_step_with_the_keys_split_once():
    filt, (prior, controls, obs), key = RandomWalk(), toy_inputs(), jax.random.PRNGKey(3)
    final, outs = run(filt, 0.5, prior, controls, obs, key)
    k_init, rest = jax.random.split(key)
    state, means = filt.init(0.5, prior, k_init), []
    for t, k in enumerate(jax.random.split(rest, controls.shape[0])):
        state, out = filt.step(0.5, state, controls[t], jax.tree.map(lambda a: a[t], obs), k)
        means.append(out.core.pose_mean)
    np.testing.assert_allclose(final[0], state[0], rtol=1e-12)
    np.testing.assert_allclose(outs.core.pose_mean, np.stack(means), rtol=1e-12)


def test_jit_equals_eager():
    filt, (prior, controls, obs), key = RandomWalk(), toy_inputs(), jax.random.PRNGKey(4)
    eager = run(filt, 0.5, prior, controls, obs, key)[1].core.pose_mean
    jitted = run_jit(filt, 0.5, prior, controls, obs, key)[1].core.pose_mean
    np.testing.assert_allclose(jitted, eager, rtol=1e-12)


def test_a_filter_that_draws_needs_a_key_and_one_that_does_not_takes_none():
    prior, controls, obs = toy_inputs()
    with pytest.raises(ValueError, match="'toy' draws random numbers: give it a key"):
        run(RandomWalk(), 0.5, prior, controls, obs)
    deterministic = RandomWalk(uses_key=False)
    _, outs = run(deterministic, 0.5, prior, controls, obs)
    assert outs.core.pose_mean.shape == (controls.shape[0], 1)


def test_truth_is_required_checked_and_passed_per_step():
    prior, controls, obs = toy_inputs()
    filt = RandomWalk(name="needs", config=type("C", (), {"num_landmarks": 2})(), needs_truth=True)
    with pytest.raises(ValueError, match="filter 'needs' linearises at the true states"):
        run(filt, 0.5, prior, controls, obs, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"truth.pose must have shape \(6, 3\)"):
        run(filt, 0.5, prior, controls, obs, jax.random.PRNGKey(0), Truth(jnp.zeros((5, 3)), jnp.zeros((2, 2))))
    with pytest.raises(ValueError, match=r"truth.landmarks must have shape \(2, 2\)"):
        run(filt, 0.5, prior, controls, obs, jax.random.PRNGKey(0), Truth(jnp.zeros((6, 3)), jnp.zeros((3, 2))))
    with pytest.raises(ValueError, match="truth.pose"):
        run(filt, 0.5, prior, controls, obs, jax.random.PRNGKey(0), Truth(jnp.full((6, 3), jnp.nan), jnp.zeros((2, 2))))
    _, outs = run(filt, 0.5, prior, controls, obs, jax.random.PRNGKey(0), Truth(jnp.zeros((6, 3)), jnp.zeros((2, 2))))
    assert np.all(np.isfinite(outs.core.pose_mean))


def test_remat_gives_the_same_gradient():
    prior, controls, obs = toy_inputs()

    def loss(q, filt):
        return jnp.sum(run(filt, q, prior, controls, obs, jax.random.PRNGKey(1))[1].core.pose_cov)

    plain = jax.grad(loss)(0.5, RandomWalk())
    np.testing.assert_allclose(jax.grad(loss)(0.5, RandomWalk(remat=True)), plain, rtol=1e-12)
    eps = 1e-6
    np.testing.assert_allclose(plain, (loss(0.5 + eps, RandomWalk()) - loss(0.5 - eps, RandomWalk())) / (2 * eps), rtol=1e-6)


EXTRA_TYPES = {getattr(types, name) for name in ("NormalisedInnovation", "ParticleDiagnostics", "LandmarkMarginals", "AssociationDecisions", "GateCount", "LandmarkCount", "InformationSparsity", "MixtureUse")}


@pytest.mark.parametrize("name", list(FILTERS))
def test_every_registry_filter_implements_the_protocol(name):
    scenario = bench_scenario(steps=4, landmarks=3)
    data = simulate(scenario, 1, jax.random.PRNGKey(0))
    particles = {"particles": 2} if FILTERS[name].option("particles") is not None else {}
    filt, params = make_filter(name, scenario.motion, scenario.sensor, 3, scenario.dt, scenario.control_cov, scenario.meas_cov, slots=observation_slots(scenario), **particles)
    assert isinstance(filt, Filter) and filt.name == name
    assert hash(filt) == hash(dataclasses.replace(filt)) and filt == dataclasses.replace(filt)  # a static jit argument
    obs = Observations(data.z[0], data.valid[0], data.label[0])
    truth = Truth(data.truth_pose[0], data.landmarks[0]) if filt.needs_truth else None
    key = jax.random.PRNGKey(0) if filt.uses_key else None
    final, outs = jax.eval_shape(lambda: run(filt, params, Gaussian(data.initial_pose[0], scenario.initial_cov), data.controls[0], obs, key, truth))
    assert type(outs.core) is StepOutput and outs.core.pose_mean.shape == (4, 3) and outs.core.overflow.dtype == jnp.int32
    assert all(extra is None or type(extra) in EXTRA_TYPES for extra in outs[1:])
    estimate = jax.eval_shape(filt.final_map, final)
    assert type(estimate) is MapEstimate and estimate.means.shape[1:] == (2,)
