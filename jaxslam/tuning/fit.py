"""Gradient-based noise tuning with optax.

`fit` minimises an objective (`jaxslam.tuning.objectives`) over the trainable
parameters of a `Parameterisation`, in unconstrained coordinates, with
mini-batches of runs, a progress bar and early stopping on held-out runs.
Deterministic given the key.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float, PRNGKeyArray
from tqdm.auto import tqdm

from jaxslam.tuning.objectives import make_batch
from jaxslam.tuning.parameters import Parameterisation, to_floats
from jaxslam.types import SimData


class FitResult(NamedTuple):
    """params: tuned natural values (best held-out loss, or last without hold-out);
    history: training loss per step; val_history: (step, held-out loss) pairs;
    trajectory: natural values of the trainable parameters per step."""

    params: dict
    history: list
    val_history: list
    trajectory: list


def value_and_grad_forward(f: Callable[..., Float[Array, ""]]) -> Callable[..., tuple[Float[Array, ""], Any]]:
    """Like jax.value_and_grad(f) for f(params, *args) -> scalar, by forward mode:
    the Jacobian-vector products for all parameter directions, vmapped."""

    def wrapped(params, *args):
        flat, unravel = jax.flatten_util.ravel_pytree(params)
        g = lambda x: f(unravel(x), *args)  # noqa: E731
        basis = jnp.eye(flat.shape[0], dtype=flat.dtype)
        values, tangents = jax.vmap(lambda v: jax.jvp(g, (flat,), (v,)))(basis)
        return values[0], unravel(tangents)

    return wrapped


class _Loss:
    """objective(natural values, batch) of the unconstrained trainable values and the frozen
    natural ones: a static argument of the compiled update, equal for the same objective and
    parameterisation objects (so that fits with them share one compiled program)."""

    def __init__(self, objective: Callable, parameterisation: Parameterisation) -> None:
        self.objective, self.parameterisation = objective, parameterisation

    def __call__(self, free: dict, frozen: dict, batch) -> Float[Array, ""]:
        return self.objective(self.parameterisation.constrain(free, frozen), batch)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Loss) and self.objective is other.objective and self.parameterisation is other.parameterisation

    def __hash__(self) -> int:
        return hash((id(self.objective), id(self.parameterisation)))


@functools.lru_cache(maxsize=None)
def _adam(learning_rate: float) -> optax.GradientTransformation:
    """optax.adam(learning_rate), one object per rate (a static argument of the compiled update)."""
    return optax.adam(learning_rate)


@functools.partial(jax.jit, static_argnames=("loss", "opt", "value_and_grad"))
def _update(free: dict, frozen: dict, opt_state, batch, *, loss: _Loss, opt: optax.GradientTransformation, value_and_grad: Callable):
    """One optimiser step: (free, opt_state, loss value before the step)."""
    value, grads = value_and_grad(lambda free, batch: loss(free, frozen, batch))(free, batch)
    updates, opt_state = opt.update(grads, opt_state, free)
    return optax.apply_updates(free, updates), opt_state, value


@functools.partial(jax.jit, static_argnames="loss")
def _evaluate(free: dict, frozen: dict, batch, *, loss: _Loss) -> Float[Array, ""]:
    return loss(free, frozen, batch)


def fit(
    objective: Callable,
    parameterisation: Parameterisation,
    initial: dict,
    data: SimData,
    *,
    key: PRNGKeyArray,
    steps: int = 100,
    batch_runs: int | None = None,
    holdout: float = 0.0,
    optimizer: optax.GradientTransformation | None = None,
    learning_rate: float = 0.05,
    patience: int = 20,
    eval_every: int = 5,
    progress: bool = True,
    mode: str = "auto",
) -> FitResult:
    """Minimise objective(natural_params, batch) from `initial` (natural values).

    batch_runs: runs per step (None: all training runs); holdout: fraction of
    runs kept out for early stopping (0: none); patience: stop after this many
    evaluations without improvement of the held-out loss. mode: "reverse"
    (backprop through the filter's scan, which keeps what each step's
    derivative needs), "forward" (forward-mode Jacobian, one tangent per
    free number, nothing kept per step: for runs too long to store; EKF
    filters need `derivative="any"`) or "auto" (reverse). Measured for the
    four noise sigmas on 2 CPU cores in float64, value and gradient of `nll`
    against the filter alone: EKF-SLAM on `bench`, 100 runs x 1000 steps,
    4.97x in reverse mode (23 kB kept per run and step) against 11.5x in
    forward mode (its batch update has a written derivative,
    `jaxslam.filters.ekf_update`); FastSLAM 2.0, 10 runs x 100 steps, 5-7x
    against 7.5-11.6x.
    """
    if steps < 1:
        raise ValueError(f"steps must be positive, got {steps}")
    if not 0.0 <= holdout < 1.0:
        raise ValueError(f"holdout must lie in [0, 1), got {holdout}")
    free, frozen = parameterisation.unconstrain(initial)
    k_split, k_batch, k_filter = jax.random.split(key, 3)
    order = np.asarray(jax.random.permutation(k_split, data.runs))
    n_val = int(round(holdout * data.runs))
    if holdout > 0 and (n_val < 1 or n_val >= data.runs):
        raise ValueError(f"holdout {holdout} of {data.runs} runs leaves no training or no held-out runs")
    val_idx, train_idx = np.sort(order[:n_val]), np.sort(order[n_val:])
    batch_runs = len(train_idx) if batch_runs is None else min(batch_runs, len(train_idx))
    opt = optimizer if optimizer is not None else _adam(learning_rate)
    opt_state = opt.init(free)

    if mode not in ("auto", "forward", "reverse"):
        raise ValueError(f"mode must be 'auto', 'forward' or 'reverse', got {mode!r}")
    loss = _Loss(objective, parameterisation)
    value_and_grad = value_and_grad_forward if mode == "forward" else jax.value_and_grad
    update = functools.partial(_update, loss=loss, opt=opt, value_and_grad=value_and_grad)
    val_batch = make_batch(data, val_idx, k_filter) if n_val else None
    best = (np.inf, free)
    history, val_history, trajectory = [], [], []
    since_best = 0
    bar = tqdm(range(steps), desc="tune", unit="step", disable=not progress, leave=False)
    for i in bar:
        pick = train_idx if batch_runs == len(train_idx) else np.sort(np.asarray(jax.random.choice(jax.random.fold_in(k_batch, i), train_idx, (batch_runs,), replace=False)))
        free, opt_state, value = update(free, frozen, opt_state, make_batch(data, pick, k_filter))
        value = float(value)
        if not np.isfinite(value):
            raise FloatingPointError(f"the objective became {value} at step {i}; lower the learning rate")
        history.append(value)
        trajectory.append(to_floats({k: parameterisation.transforms[k].forward(u) for k, u in free.items()}))
        bar.set_postfix(loss=f"{value:.4g}")
        if val_batch is not None and (i % eval_every == eval_every - 1 or i == steps - 1):
            v = float(_evaluate(free, frozen, val_batch, loss=loss))
            val_history.append((i, v))
            if v < best[0]:
                best, since_best = (v, free), 0
            else:
                since_best += 1
                if since_best >= patience:
                    break
    final = best[1] if val_batch is not None else free
    return FitResult(to_floats(parameterisation.constrain(final, frozen)), history, val_history, trajectory)

