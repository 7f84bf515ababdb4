"""Relative-entropy IRL (Boularias, Kober & Peters 2011), the model-free importance-sampled
variant, on continuous trajectories.

The learned distribution minimises the relative entropy to a baseline `Q` subject to matching
the demonstrations' features (within epsilon), which gives `P(u) ∝ Q(u) exp(w . Phi(u))`;
with `Q` the uniform (Lebesgue) measure over control sequences this is the MaxEnt model of
`trajectory_maxent`. The dual is fitted from sampled trajectories only: per scene, K control
sequences drawn once (at `init`) from a sampling policy `pi = N(u_demo, scale^2 I)` around the
demonstration, whose features are the only thing the fit sees (no gradient or Hessian of the
dynamics), and

    dual(w) = mean_s [ log Z_s(w) - w . Phi(u_demo_s) ] + l1 |w|_1 (+ l2 |w|^2 / (2 N)),
    log Z_s(w) ≈ log (1/K) sum_k exp(w . Phi(u_sk)) / pi_s(u_sk)       (importance sampling)

whose gradient is `E_w[Phi] - Phi(u_demo)` with the self-normalised importance weights
`softmax_k(w . Phi(u_sk) - log pi_s(u_sk))`. `optimizer="lbfgs"` minimises the smooth dual
(l1 = 0); `"subgradient"` takes Boularias' sub-gradient steps `w -= lr / sqrt(t + 1) * g` with
the L1 term's sub-gradient `l1 sign(w)`.

Approximate: the importance-sampling estimate of log Z is biased for finite K and degenerates
when the proposal is far from `P` in high dimension; the fit reports the effective sample size
of every scene at its weights (`extras["ess"]`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcirl.models import InputError
from bcirl.models import _validation as v
from bcirl.models.trajectory import Scene, TrajectoryModel, live_controls, trajectory_features

from ._trajectory_checks import (
    check_proposal_scale,
    check_samples_informative,
    check_samples_move,
    diverged,
)
from .base import Algorithm, run, static_partial
from .results import IRLResult
from .trajectory_maxent import TrajectoryProblem, live_step_mask, make_trajectory_problem

__all__ = ["RelEntConfig", "RelEntState", "RelEntInfo", "relent_dual", "init", "step",
           "relent", "fit_relent"]


@dataclasses.dataclass(frozen=True)
class RelEntConfig:
    """Hyperparameters (hashable: static under `jit`).

    Attributes:
        model: the features (and dynamics used to roll the sampled controls out).
        num_samples: K sampled trajectories per scene.
        scale: standard deviation of the sampling policy around each demonstration's controls.
        optimizer: `"lbfgs"` (smooth dual, needs l1 = 0) or `"subgradient"`.
        learning_rate: the sub-gradient step scale.
        l1: the feature-matching slack (L1 penalty on w).
        l2: precision of a Gaussian prior on w.
        gtol, ftol: stop when the gradient's infinity norm or the relative change of the
            dual is at most this.
    """

    model: TrajectoryModel = TrajectoryModel()
    num_samples: int = 1000
    scale: float = 1.0
    optimizer: str = "lbfgs"
    learning_rate: float = 0.1
    l1: float = 0.0
    l2: float = 0.0
    gtol: float = 1e-5
    ftol: float = 1e-9


class RelEntState(NamedTuple):
    """`weights (D,)`, `opt_state`, the samples' `features (N, K, D)` and log sampling
    densities `log_q (N, K)`, `objective` (the dual), `grad_norm`, `iteration`, `converged`."""

    weights: jax.Array
    opt_state: optax.OptState
    features: jax.Array
    log_q: jax.Array
    objective: jax.Array
    grad_norm: jax.Array
    iteration: jax.Array
    converged: jax.Array


class RelEntInfo(NamedTuple):
    """Per step: `objective`, `grad_norm` and `weights (D,)`."""

    objective: jax.Array
    grad_norm: jax.Array
    weights: jax.Array


def relent_dual(weights: jax.Array, demo_features: jax.Array, features: jax.Array,
                log_q: jax.Array, mask: jax.Array, *, l2: float = 0.0) -> jax.Array:
    """The smooth part of the dual: `mean_s [log Z_s(w) - w . Phi_s] + l2 |w|^2 / (2 N)`.

    Args:
        weights: `(D,)`.
        demo_features: `(N, D)` the demonstrations' features.
        features: `(N, K, D)` the sampled trajectories' features.
        log_q: `(N, K)` their log densities under the sampling policy.
        mask: `(N,)` 1 for a scene, 0 for padding.
        l2: prior precision.
    """
    k = features.shape[1]
    log_z = jax.scipy.special.logsumexp(features @ weights - log_q, axis=1) - math.log(k)
    n = jnp.sum(mask)
    per = jnp.where(mask > 0, log_z - demo_features @ weights, 0.0)
    return jnp.sum(per) / n + 0.5 * l2 * jnp.sum(weights**2) / n


def init(key: jax.Array, problem: TrajectoryProblem, *, config: RelEntConfig = RelEntConfig(),
         weights: jax.Array | None = None) -> RelEntState:
    """Draw K perturbations of every demonstration and record their features; start at
    `weights` (default: ones)."""
    model, k = config.model, config.num_samples
    n, t, c = problem.controls.shape
    # Only the live steps are perturbed and counted in the density: the padding past a
    # scene's length changes no feature, and its dimensions would only add noise to log q.
    live = jax.vmap(live_controls)(problem.scenes).reshape(n, 1, t, c)
    eps = jax.random.normal(key, (n, k, t, c), problem.controls.dtype) * live
    samples = problem.controls[:, None] + config.scale * eps
    dim = jnp.sum(live, axis=(1, 2, 3))[:, None]  # (N, 1): 2 L per scene
    log_q = (-0.5 * jnp.sum(eps**2, axis=(2, 3))
             - dim * (math.log(config.scale) + 0.5 * math.log(2 * math.pi)))
    features = jax.vmap(lambda scene, us: jax.vmap(
        lambda u: trajectory_features(model, scene, u))(us))(problem.scenes, samples)
    d = model.num_features
    if weights is None:
        weights = jnp.ones(d, problem.controls.dtype)
    opt_state = optax.lbfgs().init(weights) if config.optimizer == "lbfgs" else ()
    inf = jnp.array(jnp.inf, weights.dtype)
    return RelEntState(weights, opt_state, features, log_q, inf, inf, jnp.array(0),
                       jnp.array(False))


def step(key: jax.Array, state: RelEntState, problem: TrajectoryProblem, *,
         config: RelEntConfig = RelEntConfig()) -> tuple[RelEntState, RelEntInfo]:
    """One L-BFGS or sub-gradient step on the dual; a converged state is unchanged."""
    del key
    demo = problem.expansion.features

    def fun(w):
        return relent_dual(w, demo, state.features, state.log_q, problem.mask, l2=config.l2)

    if config.optimizer == "lbfgs":
        optimizer = optax.lbfgs()
        value, grad = optax.value_and_grad_from_state(fun)(state.weights,
                                                           state=state.opt_state)
        updates, opt_state = optimizer.update(grad, state.opt_state, state.weights,
                                              value=value, grad=grad, value_fn=fun)
        weights = optax.apply_updates(state.weights, updates)
    else:
        value, grad = jax.value_and_grad(fun)(state.weights)
        value = value + config.l1 * jnp.sum(jnp.abs(state.weights))
        grad = grad + config.l1 * jnp.sign(state.weights)
        rate = config.learning_rate / jnp.sqrt(state.iteration + 1.0)
        weights, opt_state = state.weights - rate * grad, state.opt_state
    grad_norm = jnp.max(jnp.abs(grad))
    change = jnp.abs(state.objective - value)
    converged = jnp.isfinite(value) & ((grad_norm <= config.gtol) | (
        change <= config.ftol * jnp.maximum(1.0, jnp.abs(value))))
    new = state._replace(weights=weights, opt_state=opt_state, objective=value,
                         grad_norm=grad_norm, iteration=state.iteration + 1,
                         converged=converged)
    new = jax.tree.map(lambda old, nxt: jnp.where(state.converged, old, nxt), state, new)
    return new, RelEntInfo(value, grad_norm, state.weights)


def _done(state: RelEntState) -> jax.Array:
    return state.converged


def relent(config: RelEntConfig = RelEntConfig()) -> Algorithm:
    """Relative-entropy IRL as an `Algorithm` (hashable: equal configs share programs)."""
    return Algorithm(static_partial(init, config=config), static_partial(step, config=config),
                     _done)


@jax.jit
def _diagnostics(weights, features, log_q):
    log_a = features @ weights - log_q  # (N, K)
    w = jax.nn.softmax(log_a, axis=1)
    k = features.shape[1]
    log_z = jax.scipy.special.logsumexp(log_a, axis=1) - math.log(k)
    return log_z, 1.0 / jnp.sum(w**2, axis=1)


def fit_relent(key: jax.Array, model: TrajectoryModel, scenes: Scene, controls, *,
               num_samples: int = 1000, scale: float = 1.0, optimizer: str = "lbfgs",
               learning_rate: float = 0.1, l1: float = 0.0, l2: float = 0.0,
               max_iterations: int = 200, gtol: float = 1e-5, ftol: float = 1e-9,
               progress: bool | None = None) -> IRLResult:
    """Fit relative-entropy IRL from sampled perturbations of the demonstrations.

    Args:
        key: PRNG key of the samples.
        model: features and dynamics.
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` one demonstration per scene.
        num_samples: K samples per scene.
        scale: the sampling policy's standard deviation around each demonstration.
        optimizer: `"lbfgs"` (l1 must be 0) or `"subgradient"`.
        learning_rate: sub-gradient step scale (step t uses `learning_rate / sqrt(t + 1)`).
        l1, l2: L1 slack and Gaussian prior precision.
        max_iterations, gtol, ftol: stopping.
        progress: progress bar.

    Returns:
        `IRLResult` (method `"relent"`): `weights (1, D)`, per-demonstration log-likelihood
        with the importance-sampled log Z, `history` = the dual per step, extras
        `weight_history`, `ess (N,)` at the final weights, `iterations`, `status`:
        `"converged"`, `"max_iterations"` or `"diverged"` (`converged` True for the first
        only). `"diverged"`, as `fit_trajectory_maxent` reports it: the sampled likelihood
        has no maximum (e.g. every perturbation is worse than its demonstration in some
        feature) and the weights ran off (a weight beyond 1e6, or the norm still growing
        over 1.5x in the last 5 steps, above 100), which the dual's tolerance alone calls
        converged.

    Raises:
        InputError: bad inputs or hyperparameters; a `scale` below 1% of the demonstrations'
            control RMS (larger channel), or one whose perturbations change no feature:
            such samples never leave the demonstrations, the estimate of log Z is the
            proposal's own normaliser and the fit is meaningless, while the ESS looks as it
            does for a useful proposal (see `_trajectory_checks.check_proposal_scale`);
            features equal to their demonstration's in every sample (they cancel, so their
            weights are unidentified: drop them), named.
    """
    start = time.perf_counter()
    if optimizer not in ("lbfgs", "subgradient"):
        raise InputError(f"optimizer must be 'lbfgs' or 'subgradient', got {optimizer!r}")
    l1 = v.real_scalar("l1", l1, low=0.0, open_interval=False, expected="be a number >= 0")
    l2 = v.real_scalar("l2", l2, low=0.0, open_interval=False, expected="be a number >= 0")
    if optimizer == "lbfgs" and l1 > 0:
        raise InputError("l1 > 0 makes the dual non-smooth: use optimizer='subgradient'")
    config = RelEntConfig(
        model=model, num_samples=v.integer_in("num_samples", num_samples, 1),
        scale=v.real_scalar("scale", scale, low=0.0, expected="be a positive number"),
        optimizer=optimizer,
        learning_rate=v.real_scalar("learning_rate", learning_rate, low=0.0,
                                    expected="be a positive number"),
        l1=l1, l2=l2, gtol=float(gtol), ftol=float(ftol))
    # Model-free: only the demonstrations' features, no derivatives of the dynamics.
    problem = make_trajectory_problem(model, scenes, controls, derivatives=False)
    n = int(np.asarray(scenes.start).shape[0])
    check_proposal_scale("scale", config.scale, np.asarray(problem.controls)[:n],
                         live_step_mask(problem.scenes)[:n])
    out = run(relent(config), key, problem,
              max_iterations=v.integer_in("max_iterations", max_iterations, 1),
              progress=progress, description="relent", metric=lambda i: float(i.objective))
    final = out.state
    steps = int(final.iteration)
    demo = np.asarray(problem.expansion.features)[:n]
    check_samples_move("scale", config.scale, np.asarray(final.features)[:n], demo)
    check_samples_informative(model.features, np.asarray(final.features)[:n], demo)
    log_z, ess = (np.asarray(x)[:n] for x in _diagnostics(final.weights, final.features,
                                                          final.log_q))
    weight_history = np.asarray(out.info.weights)[:steps]
    status = "converged" if bool(final.converged) else "max_iterations"
    if diverged(final.weights, weight_history):
        # the dual's relative change is tiny far out, so its tolerance stops part of the way
        status = "diverged"
    return IRLResult(
        method="relent",
        weights=np.asarray(final.weights)[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=demo @ np.asarray(final.weights) - log_z,
        feature_names=model.features,
        history=np.asarray(out.info.objective)[:steps],
        converged=status == "converged",
        runtime_s=time.perf_counter() - start,
        extras={"iterations": steps, "ess": ess.tolist(), "status": status,
                "weight_history": weight_history.tolist(),
                "num_samples": config.num_samples, "scale": config.scale,
                "optimizer": optimizer, "l1": l1, "l2": l2},
    )
