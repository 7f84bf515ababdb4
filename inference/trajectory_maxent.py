"""MaxEnt IRL on continuous trajectories, `p(u) ∝ exp(w . Phi(u))` over control sequences,
with the partition function by the Laplace approximation around each demonstration (Levine &
Koltun 2012; `bcirl.models.trajectory_likelihood`), fitted by optax L-BFGS.

Written to the algorithm protocol of `base`: `trajectory_maxent(config)` returns an
`Algorithm` over a `TrajectoryProblem` pytree, which the shared driver `base.run` scans in
jitted chunks (the driver only passes the problem through to `init` and `step`). The
problem holds each demonstration's feature expansion (values, Jacobian, Hessians; computed
once by `make_trajectory_problem`), so an objective evaluation costs batched Choleskies of
`(N, d, d)` (no inner optimisation), and a second fit of the same (bucketed) shapes compiles
nothing.

What is approximate: the Laplace partition function is exact only when the reward is
quadratic in the controls (linear dynamics, quadratic features); where `-H` at a
demonstration is not positive definite the likelihood is `-inf` (the objective `+inf`), and a
fit that starts or ends there reports `converged=False`.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcirl.models import InputError
from bcirl.models import _validation as v
from bcirl.models.trajectory import (
    Scene,
    TrajectoryModel,
    check_controls,
    check_scenes,
    trajectory_features,
)
from bcirl.models.trajectory_likelihood import Expansion, expand, laplace_log_likelihood

from ._trajectory_checks import check_expansion, check_laplace_informative, diverged
from .base import Algorithm, bucket_size, run, static_partial
from .results import IRLResult

__all__ = ["TrajectoryProblem", "make_trajectory_problem", "TrajectoryMaxEntConfig",
           "TrajectoryMaxEntState", "TrajectoryMaxEntInfo", "trajectory_objective", "init",
           "step", "trajectory_maxent", "fit_trajectory_maxent", "per_demo_log_likelihood",
           "select_features", "live_step_mask"]


class TrajectoryProblem(NamedTuple):
    """The data of a trajectory fit, as one pytree (leading axis N_b, bucketed).

    Attributes:
        scenes: `Scene` batch; padding repeats the first scene.
        controls: `(N_b, T, 2)` demonstrated controls.
        expansion: `Expansion` of the features around each demonstration: `features
            (N_b, D)`, `jacobian (N_b, D, d)`, `hessians (N_b, D, d, d)`.
        mask: `(N_b,)` float, 1 for a demonstration and 0 for padding.
    """

    scenes: Scene
    controls: jax.Array
    expansion: Expansion
    mask: jax.Array

    @property
    def num_demos(self) -> jax.Array:
        return jnp.sum(self.mask)


@functools.partial(jax.jit, static_argnames=("model", "derivatives"))
def _expand_all(scenes, controls, *, model, derivatives):
    if derivatives:
        return jax.vmap(functools.partial(expand, model))(scenes, controls)
    phi = jax.vmap(functools.partial(trajectory_features, model))(scenes, controls)
    n, d = phi.shape
    return Expansion(phi, jnp.zeros((n, d, 0), phi.dtype), jnp.zeros((n, d, 0, 0), phi.dtype))


def live_step_mask(scenes: Scene) -> np.ndarray:
    """`(N, T)` float, 1 for the steps before each scene's length (`Scene.length`), 0 for
    padding; all 1 where the scenes carry no lengths (NumPy: for checks and summaries)."""
    n, t = np.shape(scenes.start)[0], scenes.horizon
    if scenes.length is None:
        return np.ones((n, t))
    return (np.arange(t)[None] < np.asarray(scenes.length)[:, None]).astype(float)


def make_trajectory_problem(model: TrajectoryModel, scenes: Scene, controls, *,
                            bucket: bool = True, derivatives: bool = True) -> TrajectoryProblem:
    """Validate scenes and demonstrations, pad N to a bucketed size and expand the features.

    Args:
        model: features and dynamics.
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` one demonstration per scene.
        bucket: pad N up to `base.bucket_size(N)` (padding has mask 0).
        derivatives: compute the features' Jacobian and Hessians (the Laplace likelihood
            needs them); False keeps only the features (`jacobian (N, D, 0)`, `hessians
            (N, D, 0, 0)`), which is all the model-free `relent` reads.

    Returns:
        `TrajectoryProblem`.

    Raises:
        InputError: bad scenes or controls (shape, NaN, no scene, values beyond float32), or
            scales (`dt`, `radius`, coordinates, controls) that make a feature, its gradient
            or curvature overflow float32 or a feature exceed 1e6 at some demonstration.
    """
    if not isinstance(model, TrajectoryModel):
        raise InputError(f"model must be a TrajectoryModel, got {type(model).__name__}")
    scenes = check_scenes(scenes)
    n, t = scenes.start.shape[0], scenes.horizon
    controls = check_controls("controls", controls, n, t)
    if scenes.length is not None:  # padding past a scene's length is stored as 0
        controls = jax.device_put(np.asarray(controls) * live_step_mask(scenes)[..., None])
    n_b = bucket_size(n) if bucket else n
    mask = np.zeros(n_b, np.float32)
    mask[:n] = 1.0
    if n_b != n:
        def pad(x):
            x = np.asarray(x)
            return jax.device_put(np.concatenate([x, np.repeat(x[:1], n_b - n, axis=0)]))

        scenes, controls = jax.tree.map(pad, scenes), pad(controls)
    expansion = _expand_all(scenes, controls, model=model, derivatives=bool(derivatives))
    check_expansion(model, scenes, controls, expansion, n)  # float32 overflow, named
    return TrajectoryProblem(scenes, controls, expansion,
                             jax.device_put(mask.astype(jnp.result_type(float))))


@dataclasses.dataclass(frozen=True)
class TrajectoryMaxEntConfig:
    """Hyperparameters (hashable: static under `jit`).

    Attributes:
        l2: precision of a Gaussian prior `w ~ N(0, I / l2)` (0: maximum likelihood).
        gtol: stop when the gradient's infinity norm is at most this.
        ftol: or when the objective changes by at most `ftol * max(1, |objective|)`.
    """

    l2: float = 0.0
    gtol: float = 1e-5
    ftol: float = 1e-9


class TrajectoryMaxEntState(NamedTuple):
    """`weights (D,)`, the optax `opt_state`, `objective` (mean NLL per demonstration plus
    the prior term), `grad_norm`, `iteration` (int) and `converged` (bool), scalars."""

    weights: jax.Array
    opt_state: optax.OptState
    objective: jax.Array
    grad_norm: jax.Array
    iteration: jax.Array
    converged: jax.Array


class TrajectoryMaxEntInfo(NamedTuple):
    """Per step: `objective`, `grad_norm` (scalars) and `weights (D,)` (the histories)."""

    objective: jax.Array
    grad_norm: jax.Array
    weights: jax.Array


def per_demo_log_likelihood(weights: jax.Array, expansion: Expansion) -> jax.Array:
    """`(N,)` Laplace log-likelihood of each demonstration (approximate; `-inf` where `-H` is
    not positive definite)."""
    return jax.vmap(laplace_log_likelihood, in_axes=(None, 0))(weights, expansion)


def trajectory_objective(weights: jax.Array, problem: TrajectoryProblem, *,
                         l2: float = 0.0) -> jax.Array:
    """Mean negative Laplace log-likelihood per demonstration plus `l2 / 2 |w|^2 / N`
    (`+inf` where some demonstration's `-H` is not positive definite)."""
    ll = per_demo_log_likelihood(weights, problem.expansion)
    n = problem.num_demos
    total = jnp.sum(jnp.where(problem.mask > 0, ll, 0.0))
    return -total / n + 0.5 * l2 * jnp.sum(weights**2) / n


def init(key: jax.Array, problem: TrajectoryProblem, *,
         config: TrajectoryMaxEntConfig = TrajectoryMaxEntConfig(),
         weights: jax.Array | None = None) -> TrajectoryMaxEntState:
    """Start at `weights (D,)`; by default `ones(D) + c * concave`, where `concave_k` is 1 for
    the features whose Hessian is negative semi-definite at every demonstration (e.g. the
    control effort) and c the first of 0, 1, 2, 4, ..., 2^10 that makes the objective finite
    (the definiteness of `-H` does not change with the scale of w, only with its direction;
    at w = 0 the Laplace partition function is infinite). `key` is unused."""
    del key
    if weights is None:
        hess = problem.expansion.hessians  # (N, D, d, d)
        eig = jnp.linalg.eigvalsh(-0.5 * (hess + jnp.swapaxes(hess, -1, -2)))
        tol = 1e-6 * jnp.maximum(jnp.max(jnp.abs(eig)), 1.0)
        concave = jnp.all((eig[..., 0] >= -tol) | (problem.mask[:, None] == 0), axis=0)
        scales = jnp.concatenate([jnp.zeros(1), 2.0 ** jnp.arange(11.0)])
        candidates = 1.0 + scales[:, None] * concave[None].astype(scales.dtype)
        values = jax.vmap(lambda w: trajectory_objective(w, problem, l2=config.l2))(candidates)
        finite = jnp.isfinite(values)
        weights = candidates[jnp.where(jnp.any(finite), jnp.argmax(finite), 0)]
    weights = jnp.asarray(weights, jnp.result_type(float))
    inf = jnp.array(jnp.inf, weights.dtype)
    return TrajectoryMaxEntState(weights, optax.lbfgs().init(weights), inf, inf, jnp.array(0),
                                 jnp.array(False))


def step(key: jax.Array, state: TrajectoryMaxEntState, problem: TrajectoryProblem, *,
         config: TrajectoryMaxEntConfig = TrajectoryMaxEntConfig()
         ) -> tuple[TrajectoryMaxEntState, TrajectoryMaxEntInfo]:
    """One L-BFGS step (zoom line search, so the objective never increases); a converged
    state is returned unchanged."""
    del key
    optimizer = optax.lbfgs()

    def fun(w):
        return trajectory_objective(w, problem, l2=config.l2)

    value, grad = optax.value_and_grad_from_state(fun)(state.weights, state=state.opt_state)
    updates, opt_state = optimizer.update(grad, state.opt_state, state.weights, value=value,
                                          grad=grad, value_fn=fun)
    weights = optax.apply_updates(state.weights, updates)
    grad_norm = jnp.max(jnp.abs(grad))
    change = jnp.abs(state.objective - value)
    converged = jnp.isfinite(value) & ((grad_norm <= config.gtol) | (
        change <= config.ftol * jnp.maximum(1.0, jnp.abs(value))))
    new = TrajectoryMaxEntState(weights, opt_state, value, grad_norm, state.iteration + 1,
                                converged)
    new = jax.tree.map(lambda old, nxt: jnp.where(state.converged, old, nxt), state, new)
    # The info reports the point the objective was evaluated at (the history's weights).
    return new, TrajectoryMaxEntInfo(value, grad_norm, state.weights)


def _done(state: TrajectoryMaxEntState) -> jax.Array:
    # An infinite objective at the current weights (the line search only accepts decreases,
    # so it started there: no weights tried make every -H positive definite) cannot improve.
    return state.converged | (state.iteration > 0) & ~jnp.isfinite(state.objective)


def trajectory_maxent(config: TrajectoryMaxEntConfig = TrajectoryMaxEntConfig()) -> Algorithm:
    """Trajectory MaxEnt IRL as an `Algorithm` (hashable: equal configs share programs)."""
    return Algorithm(static_partial(init, config=config), static_partial(step, config=config),
                     _done)


_log_likelihoods = jax.jit(per_demo_log_likelihood)


def fit_trajectory_maxent(model: TrajectoryModel, scenes: Scene, controls, *,
                          l2: float = 0.0, max_iterations: int = 100, gtol: float = 1e-5,
                          ftol: float = 1e-9, init_weights=None,
                          progress: bool | None = None) -> IRLResult:
    """Fit `w` of `p(u) ∝ exp(w . Phi(u))` to one demonstration per scene.

    Args:
        model: features and dynamics.
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` demonstrated controls.
        l2: prior precision (0: maximum likelihood).
        max_iterations: cap on L-BFGS steps.
        gtol, ftol: convergence tolerances (see `step`).
        init_weights: `(D,)` start (default: see `init`).
        progress: progress bar (default: when stderr is a terminal).

    Returns:
        `IRLResult` (method `"trajectory_maxent"`, K = 1): `weights (1, D)`, the Laplace
        per-demonstration log-likelihood, `history` = the objective (mean NLL) per step, and
        `extras["weight_history"]` `(steps, D)`, `iterations`, `grad_norm`, `features`,
        `status`: `"converged"`, `"max_iterations"`, `"improper"` or `"diverged"`;
        `converged` is True for the first only. `"improper"`: the fit stops after one step
        where the objective is infinite: `-H` is not positive definite at some
        demonstration for any start tried, i.e. `exp(w . Phi)` has no finite integral along
        some control direction (e.g. a control channel no feature penalises).
        `"diverged"`: the likelihood has no maximum and the weights ran off (a weight
        beyond 1e6, or the weight norm still growing over 1.5x in the last 5 steps, above
        100), however small the last gradient was.

    Raises:
        InputError: bad inputs or hyperparameters, or features whose gradient and curvature
            are exactly zero at every demonstration (e.g. proximity with no agent near):
            the Laplace likelihood does not depend on their weights, so they are refused
            (named) rather than reported at their start values; drop them.
    """
    start = time.perf_counter()
    config, max_iterations = _config(l2, max_iterations, gtol, ftol)
    problem = make_trajectory_problem(model, scenes, controls)
    return _fit(model, problem, int(np.asarray(scenes.start).shape[0]), start, config,
                max_iterations=max_iterations, init_weights=init_weights, progress=progress)


def _config(l2, max_iterations, gtol, ftol) -> tuple[TrajectoryMaxEntConfig, int]:
    l2 = v.real_scalar("l2", l2, low=0.0, open_interval=False,
                       expected="be a finite number >= 0 (the prior precision)")
    max_iterations = v.integer_in("max_iterations", max_iterations, 1)
    return TrajectoryMaxEntConfig(l2=l2, gtol=float(gtol), ftol=float(ftol)), max_iterations


def select_features(problem: TrajectoryProblem, full: TrajectoryModel,
                    model: TrajectoryModel) -> TrajectoryProblem:
    """The problem of `model` from that of `full` (same dynamics, dt and radius, features a
    superset): the expansion's rows of `model.features`. Each feature and its derivatives are
    computed on their own, so this is the problem `make_trajectory_problem(model, ...)` builds,
    without compiling and running another expansion."""
    if (full.dynamics, full.dt, full.radius) != (model.dynamics, model.dt, model.radius):
        raise InputError(f"select_features: {model} and {full} differ in more than features")
    missing = [f for f in model.features if f not in full.features]
    if missing:
        raise InputError(f"select_features: {full.features} lacks {missing}")
    rows = np.array([full.features.index(f) for f in model.features])
    # Sliced in NumPy: indexing a jax array eagerly compiles a gather per shape.
    e = problem.expansion
    features, jacobian, hessians = (jax.device_put(np.asarray(x)[:, rows])
                                    for x in (e.features, e.jacobian, e.hessians))
    return problem._replace(expansion=e._replace(features=features, jacobian=jacobian,
                                                 hessians=hessians))


def _fit(model: TrajectoryModel, problem: TrajectoryProblem, n: int, start: float,
         config: TrajectoryMaxEntConfig, *, max_iterations: int, init_weights,
         progress) -> IRLResult:
    """`fit_trajectory_maxent` on a built problem of `n` scenes (`start`: its perf_counter)."""
    # unidentified weights are refused, not returned at their start values
    check_laplace_informative(model.features, problem.expansion)
    state = None
    if init_weights is not None:
        w0 = v.real_array("init_weights", init_weights)
        if w0.shape != (model.num_features,):
            raise InputError(f"init_weights must have shape ({model.num_features},), got "
                             f"{w0.shape}")
        state = init(None, problem, config=config, weights=jnp.asarray(w0))
    out = run(trajectory_maxent(config), jax.random.key(0), problem,
              max_iterations=max_iterations, state=state, progress=progress,
              description="trajectory maxent", metric=lambda i: float(i.objective))
    final = out.state
    steps = int(final.iteration)
    ll = np.asarray(_log_likelihoods(final.weights, problem.expansion))[:n]
    objective = float(final.objective)
    weight_history = np.asarray(out.info.weights)[:steps]
    status = "converged" if bool(final.converged) else (
        "improper" if not np.isfinite(objective) else "max_iterations")
    if np.isfinite(objective) and diverged(final.weights, weight_history):
        status = "diverged"  # L-BFGS's tolerance stops part of the way to infinity
    return IRLResult(
        method="trajectory_maxent",
        weights=np.asarray(final.weights)[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=ll,
        feature_names=model.features,
        history=np.asarray(out.info.objective)[:steps],
        converged=status == "converged",
        runtime_s=time.perf_counter() - start,
        extras={"iterations": steps, "grad_norm": float(final.grad_norm),
                "weight_history": weight_history.tolist(),
                "features": list(model.features), "dynamics": model.dynamics,
                "partition": "laplace_at_demonstration", "l2": config.l2,
                "status": status},
    )
