"""Maximum entropy IRL on linear rewards: causal (Ziebart et al. 2010, the default) and
trajectory-level (Ziebart et al. 2008).

The demonstrator is Boltzmann-rational in the soft-Bellman sense, `r = features . w`, and the
weights maximise the demonstrations' log-likelihood, optionally with a Gaussian prior
`w ~ N(0, 1 / l2)` (MAP). The gradient of the mean log-likelihood is (empirical minus expected
feature counts) / N, which `jax.grad` gives through the soft-Bellman backup.

`init` + pure `step(state, mdp, features, demos)` follow the blackjax pattern; `fit_maxent`
runs the step under `jit` in `lax.scan` chunks to convergence.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcirl.models import Demonstrations, Features, InputError, TabularMDP, log_likelihood

from ._loop import run_chunked
from .results import IRLResult

__all__ = ["MaxEntState", "MaxEntInfo", "maxent_objective", "make_optimizer", "init",
           "build_step", "fit_maxent", "check_problem"]


class MaxEntState(NamedTuple):
    """State of a MaxEnt fit.

    Attributes:
        weights: `(D,)` current reward weights.
        opt_state: the optax optimiser state.
        objective: scalar, the current objective (mean negative log-posterior per demo).
        grad_norm: scalar, infinity norm of its gradient.
        iteration: scalar int, steps taken (frozen after convergence).
        converged: scalar bool.
    """

    weights: jax.Array
    opt_state: optax.OptState
    objective: jax.Array
    grad_norm: jax.Array
    iteration: jax.Array
    converged: jax.Array


class MaxEntInfo(NamedTuple):
    """Per-step diagnostics: `objective` and `grad_norm` (scalars)."""

    objective: jax.Array
    grad_norm: jax.Array


def check_problem(mdp: TabularMDP, features: Features, demos: Demonstrations) -> None:
    """Raise `InputError` unless features and demonstrations fit the MDP."""
    features.check_mdp(mdp)
    demos.check_mdp(mdp)


def maxent_objective(
    weights: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    l2: float = 0.0,
    temperature: float = 1.0,
    causal: bool = True,
) -> jax.Array:
    """Mean negative log-likelihood per demonstration plus `l2 / 2 * |w|^2 / N`.

    The prior term is divided by N like the likelihood, so it is the MAP objective of
    `w ~ N(0, I / l2)` scaled by 1 / N.
    """
    ll = log_likelihood(mdp, features.reward(weights), demos, temperature=temperature,
                        causal=causal)
    n = demos.num_demos
    return -jnp.sum(ll) / n + 0.5 * l2 * jnp.sum(weights**2) / n


def make_optimizer(optimizer: str = "lbfgs", learning_rate: float = 0.05):
    """`optax.lbfgs()` (with zoom line search) or `optax.adam(learning_rate)`."""
    if optimizer == "lbfgs":
        return optax.lbfgs()
    if optimizer == "adam":
        return optax.adam(learning_rate)
    raise InputError(f"optimizer must be 'lbfgs' or 'adam', got {optimizer!r}")


def _has_linesearch(opt_state) -> bool:
    """Whether the (static) optimiser state structure holds a zoom line search."""
    leaves = jax.tree.leaves(opt_state,
                             is_leaf=lambda x: isinstance(x, optax.ScaleByZoomLinesearchState))
    return any(isinstance(x, optax.ScaleByZoomLinesearchState) for x in leaves)


def init(weights: jax.Array, optimizer: optax.GradientTransformation) -> MaxEntState:
    """Initial state at `weights (D,)`."""
    weights = jnp.asarray(weights, jnp.result_type(float))
    inf = jnp.array(jnp.inf, weights.dtype)
    return MaxEntState(weights, optimizer.init(weights), inf, inf, jnp.array(0),
                       jnp.array(False))


def build_step(
    optimizer: optax.GradientTransformation,
    *,
    l2: float = 0.0,
    temperature: float = 1.0,
    gtol: float = 1e-5,
    ftol: float = 1e-7,
    causal: bool = True,
):
    """A pure `step(state, mdp, features, demos) -> (state, info)`.

    Convergence: gradient infinity norm `<= gtol`, or relative objective change `<= ftol`.
    A converged state is returned unchanged.
    """

    def step(state: MaxEntState, mdp, features, demos):
        def fun(w):
            return maxent_objective(w, mdp, features, demos, l2=l2, temperature=temperature,
                                    causal=causal)

        if _has_linesearch(state.opt_state):
            # L-BFGS's line search already evaluated the objective at the new point.
            value, grad = optax.value_and_grad_from_state(fun)(state.weights,
                                                               state=state.opt_state)
        else:
            value, grad = jax.value_and_grad(fun)(state.weights)
        updates, opt_state = optimizer.update(grad, state.opt_state, state.weights, value=value,
                                              grad=grad, value_fn=fun)
        weights = optax.apply_updates(state.weights, updates)
        grad_norm = jnp.max(jnp.abs(grad))
        change = jnp.abs(state.objective - value)
        converged = (grad_norm <= gtol) | (change <= ftol * jnp.maximum(1.0, jnp.abs(value)))
        new = MaxEntState(weights, opt_state, value, grad_norm, state.iteration + 1, converged)
        new = jax.tree.map(lambda old, nxt: jnp.where(state.converged, old, nxt), state, new)
        return new, MaxEntInfo(new.objective, new.grad_norm)

    return step


def fit_maxent(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    l2: float = 0.0,
    optimizer: str = "lbfgs",
    learning_rate: float = 0.05,
    max_iterations: int = 200,
    gtol: float = 1e-5,
    ftol: float = 1e-7,
    temperature: float = 1.0,
    model: str = "causal",
    init_weights=None,
    progress: bool | None = None,
) -> IRLResult:
    """Fit maximum (causal) entropy IRL.

    Args:
        mdp: finite-horizon or discounted MDP.
        features: `(S, A, D)` features; the reward is `features . w`.
        demos: N demonstrations.
        l2: precision of the Gaussian prior on the weights (0 = maximum likelihood).
        optimizer: 'lbfgs' (default) or 'adam'.
        learning_rate: Adam's step size.
        max_iterations: cap on optimiser steps.
        gtol, ftol: convergence tolerances (see `build_step`).
        temperature: demonstrator temperature assumed by the likelihood.
        model: 'causal' (maximum causal entropy; any horizon) or 'trajectory' (MaxEnt over
            whole trajectories, finite horizon only; the same for deterministic dynamics).
        init_weights: `(D,)` start (zeros by default).
        progress: show a progress bar (default: when stderr is a terminal).

    Returns:
        `IRLResult` with K = 1: `weights (1, D)`, per-demonstration log-likelihood,
        `history` = objective per step, `converged`.

    Raises:
        InputError: inconsistent inputs or bad hyperparameters.
    """
    check_problem(mdp, features, demos)
    if l2 < 0:
        raise InputError(f"l2 (prior precision) must be >= 0, got {l2}")
    if model not in ("causal", "trajectory"):
        raise InputError(f"model must be 'causal' or 'trajectory', got {model!r}")
    causal = model == "causal"
    if max_iterations < 1:
        raise InputError(f"max_iterations must be >= 1, got {max_iterations}")
    start = time.perf_counter()
    opt = make_optimizer(optimizer, learning_rate)
    w0 = jnp.zeros(features.num_features) if init_weights is None else jnp.asarray(init_weights)
    if w0.shape != (features.num_features,):
        raise InputError(f"init_weights must have shape ({features.num_features},), "
                         f"got {w0.shape}")
    step = build_step(opt, l2=l2, temperature=temperature, gtol=gtol, ftol=ftol, causal=causal)
    state, infos, _ = run_chunked(step, init(w0, opt), (mdp, features, demos),
                                  max_iterations=max_iterations,
                                  is_converged=lambda s: s.converged, progress=progress,
                                  description=f"maxent ({optimizer})",
                                  metric=lambda i: float(i.objective))
    iterations = int(state.iteration)
    ll = np.asarray(log_likelihood(mdp, features.reward(state.weights), demos,
                                   temperature=temperature, causal=causal))
    n = demos.num_demos
    return IRLResult(
        method="maxent",
        weights=np.asarray(state.weights)[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=ll,
        feature_names=features.names,
        history=np.asarray(infos.objective)[:iterations],
        converged=bool(state.converged),
        runtime_s=time.perf_counter() - start,
        extras={"iterations": iterations, "optimizer": optimizer, "l2": l2, "model": model},
    )
