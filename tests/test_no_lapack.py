"""No compiled program of jaxslam holds a LAPACK (or other BLAS/solver FFI) call.

jaxlib's batched LAPACK kernels split their batch over XLA's CPU intra-op
thread pool and block until it is done; two of them running at once in one
program can take every pool thread and deadlock (a study that hangs for
ever). This guard checks every program the library runs (each registered
filter variant's `run`, and the Monte-Carlo chunk program, which vmaps a
filter's `run` and adds the metrics; the tuning objectives with their
gradients; the analysis scans and metrics that run under jit; the simulator);
deterministic, no timing involved. A LAPACK call comes from a linear-algebra
primitive (`jax.lax.linalg`: cholesky, triangular_solve, lu, eigh, ...) or a
foreign-function call in the traced program, batched or not (an unbatched
`jnp.linalg.cholesky` lowers to `lapack_dpotrf` too). So the variants' runs
and the tuning gradients are checked at their jaxprs, every sub-program
included, for these primitives (tracing alone), and the vmapped chunk program
(once per kind of filter), the analysis programs and the simulator at the
custom-call targets of their lowered modules; the guard test shows that both
checks see a LAPACK call where there is one.
"""

from __future__ import annotations

import functools
import re

import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np
import pytest

from jaxslam import mc
from jaxslam.association import linear_assignment, murty, phd_assignment_costs
from jaxslam.analysis import map_nees, nees, pose_nees
from jaxslam.filters import ekf, ekf_linearisation
from jaxslam.filters.base import run
from jaxslam.filters.registry import FILTERS, make_filter
from jaxslam.filters.rbphd import WEIGHTINGS
from jaxslam.linalg import BLOCKED_MIN, CHOLESKY_BLOCK, cho_solve, cholesky, inverse_2x2, inverse_lower_2x2, is_full_rank, log_det_chol, safe_inverse_2x2, whiten_2x2
from jaxslam.sim import get_scenario, observation_slots, simulate
from jaxslam.sim.simulate import _padded_arrays, _simulate_batch
from jaxslam.tuning import OBJECTIVES, noise_parameterisation, objective_values
from jaxslam.tuning.fit import value_and_grad_forward
from jaxslam.tuning.objectives import make_batch
from jaxslam.types import Gaussian, Observations, Truth

SOLVER_TARGET = re.compile(r"lapack|blas|potrf|getrf|geqrf|trsm|syevd|gesdd|gesvd|cusolver|hipsolver", re.IGNORECASE)
RUNS, STEPS, PARTICLES = 2, 4, 3


def custom_call_targets(lowered) -> set[str]:
    """Names of every custom call in a lowered program (StableHLO text)."""
    text = lowered.as_text()
    return set(re.findall(r"custom_call\s*@([\w.]+)", text)) | set(re.findall(r'call_target_name\s*=\s*"([^"]+)"', text))


def assert_no_solver_calls(lowered, what: str) -> None:
    found = sorted(t for t in custom_call_targets(lowered) if SOLVER_TARGET.search(t))
    assert not found, f"{what} lowers to LAPACK/solver custom calls {found}"


# every primitive of jax.lax.linalg (all lower to LAPACK/BLAS calls on CPU, or may) and foreign calls
SOLVER_PRIMITIVES = frozenset(p.name for p in vars(jax.lax.linalg).values() if isinstance(p, jax.extend.core.Primitive)) | {"ffi_call"}


def primitive_names(jaxpr) -> set[str]:
    """Names of every primitive in a (closed) jaxpr and in all its sub-jaxprs (scan and while
    bodies, cond branches, inner jits, custom derivatives' primal programs)."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for param in eqn.params.values():
            for sub in param if isinstance(param, (tuple, list)) else (param,):
                if isinstance(sub, (jax.extend.core.Jaxpr, jax.extend.core.ClosedJaxpr)):
                    names |= primitive_names(sub)
    return names


def assert_no_solver_primitives(closed_jaxpr, what: str) -> None:
    found = sorted(primitive_names(closed_jaxpr) & SOLVER_PRIMITIVES)
    assert not found, f"{what} holds linear-algebra primitives {found}, which lower to LAPACK calls"


def test_the_guard_sees_a_lapack_call():
    """The checks are not vacuous: jnp.linalg.cholesky, under vmap or not, lowers to lapack potrf on
    CPU, and its primitive is found in the jaxpr, also inside a scan; a solve is found too."""
    batched, single = jnp.eye(3)[None].repeat(4, 0), jnp.eye(3)
    for lowered in (jax.jit(jax.vmap(jnp.linalg.cholesky)).lower(batched), jax.jit(jnp.linalg.cholesky).lower(single)):
        assert any(SOLVER_TARGET.search(t) for t in custom_call_targets(lowered))
    in_scan = lambda a: jax.lax.scan(lambda c, x: (c, jnp.linalg.cholesky(x)), 0.0, a)  # noqa: E731
    assert "cholesky" in primitive_names(jax.make_jaxpr(in_scan)(batched))
    assert "cholesky" in primitive_names(jax.make_jaxpr(jax.vmap(jnp.linalg.cholesky))(batched))
    assert primitive_names(jax.make_jaxpr(jnp.linalg.solve)(single, single)) & SOLVER_PRIMITIVES
    assert not primitive_names(jax.make_jaxpr(cholesky)(single)) & SOLVER_PRIMITIVES  # the library's kernel


@pytest.fixture(scope="module")
def bench():
    s = get_scenario("bench", steps=STEPS)
    return s, simulate(s, RUNS, jax.random.PRNGKey(0))


FILTER_VARIANTS = {
    "ekf": [{}, {"joseph": True}, {"association": "nn"}, {"association": "jcbb"}, {"innovation_gate": 13.8}, {"derivative": "any"}],
    "fej": [{}],
    "ideal": [{}],
    "iekf": [{}, {"joseph": True}],
    "eif": [{}, {"association": "nn"}, {"association": "jcbb", "candidates": 4}, {"mean_recovery": "cg"}],
    "fastslam1": [{"particles": PARTICLES}, {"particles": PARTICLES, "association": "ml"}],
    "fastslam2": [{"particles": PARTICLES}, {"particles": PARTICLES, "association": "ml"}],
    "mhfastslam": [{"particles": PARTICLES}],
    "rbphd": [{"particles": PARTICLES, "weighting": w} for w in WEIGHTINGS] + [{"particles": PARTICLES, "proposal": "measurement"}],
    "dslam": [{}, {"ci_criterion": "trace"}, {"coordinates": "polar"}],
    "relmap": [{}],
    "dualmap": [{}],
}
CASES = [(name, options) for name, variants in FILTER_VARIANTS.items() for options in variants]


def test_every_registered_filter_is_checked():
    assert set(FILTER_VARIANTS) == set(FILTERS)


def _built(s, name, options):
    capacity = 2 * len(s.landmarks) if options.get("association") in ("nn", "jcbb") else len(s.landmarks)
    return make_filter(name, s.motion, s.sensor, capacity, s.dt, s.control_cov, s.meas_cov, slots=observation_slots(s), **options)


def _observations(data, index=None):
    """The simulated observations, of every run or of run `index`."""
    pick = (lambda a: a) if index is None else (lambda a: a[index])  # noqa: E731
    return Observations(jnp.asarray(pick(data.z)), jnp.asarray(pick(data.valid)), jnp.asarray(pick(data.label), dtype=jnp.int32))


@pytest.mark.parametrize("name, options", CASES, ids=[f"{n}-{'-'.join(f'{k}={v}' for k, v in o.items() if k != 'particles') or 'default'}" for n, o in CASES])
def test_filter_run_has_no_lapack_call(bench, name, options):
    """One run of each filter variant: its `init` and the scan of its `step`."""
    s, data = bench
    filt, params = _built(s, name, options)
    truth = Truth(jnp.asarray(data.truth_pose[0]), jnp.asarray(data.landmarks[0])) if filt.needs_truth else None
    key = jax.random.PRNGKey(1) if filt.uses_key else None
    prior = Gaussian(jnp.asarray(data.initial_pose[0]), jnp.asarray(s.initial_cov))
    traced = jax.make_jaxpr(run, static_argnums=0)(filt, params, prior, jnp.asarray(data.controls[0]), _observations(data, 0), key, truth)
    assert_no_solver_primitives(traced, f"the run of {name} {options}")


@pytest.mark.parametrize("name, options", [("ekf", {}), ("fastslam2", {"particles": PARTICLES}), ("rbphd", {"particles": PARTICLES})])
def test_monte_carlo_chunk_program_has_no_lapack_call(bench, name, options):
    """The chunk program: the filter's `run` vmapped over runs, with the pose and map NEES."""
    s, data = bench
    filt, params = _built(s, name, options)
    keys = jax.random.split(jax.random.PRNGKey(1), RUNS)
    lowered = mc._filter_runs.lower(
        filt, False, params, jnp.asarray(s.initial_cov), jnp.asarray(data.initial_pose), jnp.asarray(data.controls), _observations(data), keys, jnp.asarray(data.truth_pose), jnp.asarray(data.landmarks), True
    )
    assert_no_solver_calls(lowered, f"the chunk program of {name} {options}")


@pytest.mark.parametrize("name, options, objectives, mode", [
    ("ekf", {}, tuple(OBJECTIVES), "reverse"),
    ("ekf", {"joseph": True}, ("nll",), "reverse"),
    ("ekf", {"derivative": "any"}, ("nll",), "forward"),
    ("fastslam2", {"particles": PARTICLES, "stop_gradient": True}, ("nll",), "reverse"),
])
def test_tuning_objective_and_gradient_have_no_lapack_call(bench, name, options, objectives, mode):
    """The value and gradient of the objectives (their sum: one program with every objective's
    forward and backward pass)."""
    s, data = bench
    filt, params = _built(s, name, options)
    parameterisation = noise_parameterisation()
    free, frozen = parameterisation.unconstrain(s.noise())
    loss = lambda free, batch: sum(objective_values(filt, params, parameterisation.constrain(free, frozen), batch, s.initial_cov, objectives).values())  # noqa: E731
    value_and_grad = value_and_grad_forward if mode == "forward" else jax.value_and_grad
    traced = jax.make_jaxpr(value_and_grad(loss))(free, make_batch(data, np.arange(RUNS), jax.random.PRNGKey(2)))
    assert_no_solver_primitives(traced, f"value and gradient of {'+'.join(objectives)} for {name} {options} ({mode} mode)")


def test_analysis_programs_have_no_lapack_call(bench):
    s, data = bench
    L = len(s.landmarks)
    rng = np.random.default_rng(0)
    cov = jnp.asarray(np.eye(2 * L) + 0.01 * np.ones((2 * L, 2 * L)))[None].repeat(RUNS, 0)
    means, active = jnp.asarray(rng.normal(size=(RUNS, L, 2))), jnp.ones((RUNS, L), bool)
    pose, pose_cov = jnp.zeros((RUNS, 3)), jnp.eye(3)[None].repeat(RUNS, 0)
    checks = {
        "pose_nees": jax.jit(pose_nees).lower(pose, pose_cov, pose),
        "nees": jax.jit(nees).lower(means.reshape(RUNS, -1), cov),
        "map_nees": jax.jit(map_nees).lower(means, cov, means, active),
        "is_full_rank": jax.jit(is_full_rank).lower(cov),
        "cholesky, cho_solve, log det": jax.jit(lambda a: (cho_solve(cholesky(a), a), log_det_chol(cholesky(a)))).lower(cov),
        "their gradients": jax.jit(jax.grad(lambda a: jnp.sum(cho_solve(cholesky(a), a)) + jnp.sum(log_det_chol(cholesky(a))))).lower(cov),
        "simulate": _simulate_batch.lower(jax.random.split(jax.random.PRNGKey(0), RUNS), _padded_arrays(s), s.sensor, s.max_obs, 0, s.obs_every),
    }
    config = ekf.EKFConfig(s.motion, s.sensor, L, s.dt)
    params = ekf.EKFParams(jnp.asarray(s.control_cov), jnp.asarray(s.meas_cov))
    state = ekf.init(params, Gaussian(jnp.zeros(3), jnp.asarray(s.initial_cov)), config)
    obs = Observations(jnp.asarray(data.z[0]), jnp.asarray(data.valid[0]), jnp.asarray(data.label[0], dtype=jnp.int32))
    scan_args = (params, state, jnp.asarray(data.controls[0]), obs, None, None)
    checks["covariance_monotonicity"] = ekf_linearisation.monotonicity_scan.lower(*scan_args, config=config)
    checks["linearised_system"] = ekf_linearisation.linearisation_scan.lower(*scan_args, config=config)
    runs_args = (params, state, scan_args[2][None], jax.tree.map(lambda a: a[None], obs), jnp.ones(scan_args[2].shape[0]), None, None)
    checks["covariance_runs"] = ekf_linearisation.covariance_scan.lower(*runs_args, config=config)
    for what, lowered in checks.items():
        assert_no_solver_calls(lowered, what)


def test_ranked_assignment_programs_have_no_lapack_call():
    """Murty and the linear assignment on the PHD cost matrix, vmapped as over particles, and the
    gradient of the ranked costs."""
    M, K = 3, 4
    log_lik, gate, log_w = jnp.zeros((RUNS, M, K)), jnp.ones((RUNS, M, K), bool), jnp.zeros((RUNS, M))

    def ranked_costs(log_lik, log_w):
        cost = phd_assignment_costs(log_lik, gate[0], log_w, jnp.full(M, 0.9), 0.1, jnp.ones(M, bool), jnp.ones(K, bool))
        ranked = murty(cost, 5, threshold=6.9)
        return jnp.sum(jnp.where(ranked.valid, ranked.cost, 0.0)) + linear_assignment(cost).cost

    assert_no_solver_primitives(jax.make_jaxpr(jax.vmap(ranked_costs))(log_lik, log_w), "murty and the linear assignment")
    assert_no_solver_primitives(jax.make_jaxpr(jax.vmap(jax.grad(ranked_costs, argnums=(0, 1))))(log_lik, log_w), "the gradient of the ranked costs")


@functools.lru_cache(maxsize=None)
def _spd(n: int, batch: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed + n)
    a = rng.normal(size=(batch, n, n))
    return a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 16, 40])
def test_kernels_equal_lapack_in_numpy(n):
    """The closed forms (n <= 3) and the loops (larger n) equal NumPy's LAPACK to 1e-10."""
    a = _spd(n, 6)
    b = np.random.default_rng(n).normal(size=(6, n, 2))
    ref = np.linalg.cholesky(a)
    chol = np.asarray(cholesky(a))
    scale = np.abs(ref).max()
    np.testing.assert_allclose(chol, ref, atol=1e-10 * scale)
    np.testing.assert_allclose(np.asarray(cho_solve(chol, b)), np.linalg.solve(a, b), rtol=1e-10, atol=1e-10 * np.abs(np.linalg.solve(a, b)).max())
    np.testing.assert_allclose(np.asarray(log_det_chol(chol)), np.linalg.slogdet(a)[1], rtol=1e-12, atol=1e-10)
    e = b[..., 0]
    np.testing.assert_allclose(np.asarray(nees(e, a)), np.einsum("bi,bi->b", e, np.linalg.solve(a, e[..., None])[..., 0]), rtol=1e-10)


def test_blocked_cholesky_equals_lapack_in_numpy():
    """From BLOCKED_MIN rows the factor is computed by blocks (n = 140: five blocks, the last padded)."""
    n = 140
    assert BLOCKED_MIN <= n and n % CHOLESKY_BLOCK != 0
    a = _spd(n, 2)
    ref = np.linalg.cholesky(a)
    np.testing.assert_allclose(np.asarray(jax.jit(cholesky)(a)), ref, atol=1e-10 * np.abs(ref).max())


def test_2x2_inverses_equal_numpy():
    a = _spd(2, 6)
    inv, det = inverse_2x2(a)
    np.testing.assert_allclose(np.asarray(inv), np.linalg.inv(a), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(det), np.linalg.det(a), rtol=1e-12)
    chol = np.linalg.cholesky(a)
    np.testing.assert_allclose(np.asarray(inverse_lower_2x2(chol)), np.linalg.inv(chol), rtol=1e-12, atol=1e-14)


def test_safe_2x2_inverse_and_2x2_whitening_equal_numpy():
    a = _spd(2, 6)
    for got, want in zip(safe_inverse_2x2(a), inverse_2x2(a)):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    inv, det = safe_inverse_2x2(jnp.zeros((2, 2)))  # an empty slot: the adjugate, finite gradients
    assert float(det) == 0.0 and not np.asarray(inv).any()
    assert np.isfinite(np.asarray(jax.grad(lambda s: jnp.sum(safe_inverse_2x2(s)[0]))(jnp.zeros((2, 2))))).all()
    x = np.random.default_rng(2).normal(size=(2, 3))
    for s in a:
        white, log_det = whiten_2x2(jnp.asarray(s), jnp.asarray(x))
        np.testing.assert_allclose(np.asarray(white), np.linalg.solve(np.linalg.cholesky(s), x), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(float(log_det), np.linalg.slogdet(s)[1], rtol=1e-12, atol=1e-14)


def test_kernels_flag_what_is_not_positive_definite():
    indefinite = np.array([[1.0, 2.0], [2.0, 1.0]])
    assert np.isnan(np.asarray(cholesky(indefinite))).any()
    assert not bool(is_full_rank(np.diag([1.0, 1.0, 0.0])))
    assert not bool(is_full_rank(np.zeros((3, 3))))
    big = _spd(8, 1)[0].copy()
    big[3, 3] = -1.0
    assert np.isnan(np.asarray(cholesky(big))).any()
    assert bool(is_full_rank(_spd(8, 1)[0])) and not bool(is_full_rank(np.diag([1.0] * 7 + [0.0])))


def test_a_float32_singular_covariance_is_not_full_rank():
    """Rounding leaves a rank-2 float32 G G^T with a det ratio of order 1e-8: above 1e-12, below 100 eps."""
    rng = np.random.default_rng(0)
    singular = [jnp.asarray(g @ g.T) for g in (jnp.asarray(rng.normal(size=(3, 2)), jnp.float32) for _ in range(20))]
    assert not any(bool(is_full_rank(c)) for c in singular)
    assert any(bool(is_full_rank(c, rcond=1e-12)) for c in singular)  # a fixed 1e-12 would let some through
    assert bool(is_full_rank(jnp.asarray(_spd(3, 1)[0], jnp.float32)))


@pytest.mark.parametrize("n", [3, 7])
def test_kernel_gradients_equal_lapack_gradients(n):
    """Reverse and forward mode through the kernels equal those of jnp.linalg (one matrix)."""
    a = jnp.asarray(_spd(n, 1)[0])
    b = jnp.asarray(np.random.default_rng(1).normal(size=(n, 2)))
    ours = lambda a: jnp.sum(jnp.sin(cholesky(a))) + jnp.sum(cho_solve(cholesky(a), b) ** 2) + log_det_chol(cholesky(a))  # noqa: E731

    def reference(a):
        a = 0.5 * (a + a.T)
        return jnp.sum(jnp.sin(jnp.linalg.cholesky(a))) + jnp.sum(jnp.linalg.solve(a, b) ** 2) + jnp.linalg.slogdet(a)[1]

    np.testing.assert_allclose(jax.jit(jax.grad(ours))(a), jax.jit(jax.grad(reference))(a), rtol=1e-9, atol=1e-11)
    t = jnp.asarray(np.random.default_rng(2).normal(size=(n, n)))
    tangent = lambda f: jax.jit(lambda a, t: jax.jvp(f, (a,), (t,))[1])  # noqa: E731
    np.testing.assert_allclose(tangent(ours)(a, t), tangent(reference)(a, t), rtol=1e-9)
