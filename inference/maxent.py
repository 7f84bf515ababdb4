"""Maximum entropy IRL on linear rewards: causal (Ziebart et al. 2010, the default) and
trajectory-level (Ziebart et al. 2008).

The demonstrator is Boltzmann-rational in the soft-Bellman sense, `r = features . w`, and the
weights maximise the demonstrations' log-likelihood, optionally with a Gaussian prior
`w ~ N(0, 1 / l2)` (MAP). The gradient of the mean log-likelihood is (empirical minus expected
feature counts) / N, which `jax.grad` gives through the soft-Bellman backup.

Written to the algorithm protocol of `base`: `maxent(...)` returns an `Algorithm` whose
`init(key, problem)` and pure `step(key, state, problem)` the shared driver scans under `jit`;
`fit_maxent` is the convenience wrapper. A second fit of the same (bucketed) shapes compiles
nothing: the optimiser is rebuilt inside the trace from the hashable `MaxEntConfig`.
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

from bcirl.models import Demonstrations, Features, InputError, TabularMDP, log_likelihood
from bcirl.models._arguments import check_lapse

from .base import Algorithm, IRLProblem, make_problem, run, static_partial
from .results import IRLResult

__all__ = ["MaxEntConfig", "MaxEntState", "MaxEntInfo", "maxent_objective", "make_optimizer",
           "init", "step", "maxent", "fit_maxent"]


@dataclasses.dataclass(frozen=True)
class MaxEntConfig:
    """Hyperparameters of a MaxEnt fit (hashable: static under `jit`).

    Attributes:
        l2: precision of the Gaussian prior on the weights (0: maximum likelihood).
        optimizer: `"lbfgs"` (zoom line search) or `"adam"`.
        learning_rate: Adam's step size.
        gtol: stop when the gradient's infinity norm is at most this.
        ftol: or when the objective changes by at most `ftol * max(1, |objective|)`.
        temperature: demonstrator temperature assumed by the likelihood.
        causal: maximum causal entropy (True) or trajectory-level MaxEnt.
        lapse: the epsilon-Boltzmann lapse of the likelihood (causal only; 0: none).
    """

    l2: float = 0.0
    optimizer: str = "lbfgs"
    learning_rate: float = 0.05
    gtol: float = 1e-5
    ftol: float = 1e-7
    temperature: float = 1.0
    causal: bool = True
    lapse: float = 0.0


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


def maxent_objective(
    weights: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    l2: float = 0.0,
    temperature: float = 1.0,
    causal: bool = True,
    demo_mask: jax.Array | None = None,
    lapse: float = 0.0,
) -> jax.Array:
    """Mean negative log-likelihood per demonstration plus `l2 / 2 * |w|^2 / N`.

    The prior term is divided by N like the likelihood, so it is the MAP objective of
    `w ~ N(0, I / l2)` scaled by 1 / N. `demo_mask (N,)` weighs the demonstrations (padding
    gets 0); N is then its sum.
    """
    ll = log_likelihood(mdp, features.reward(weights), demos, temperature=temperature,
                        causal=causal, lapse=lapse)
    if demo_mask is None:
        n = demos.num_demos
        total = jnp.sum(ll)
    else:
        n = jnp.sum(demo_mask)
        total = jnp.sum(demo_mask * ll)
    return -total / n + 0.5 * l2 * jnp.sum(weights**2) / n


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


def init(key: jax.Array, problem: IRLProblem, *, config: MaxEntConfig = MaxEntConfig(),
         weights: jax.Array | None = None) -> MaxEntState:
    """Initial state at `weights (D,)` (zeros by default); `key` is unused (deterministic)."""
    del key
    if weights is None:
        weights = jnp.zeros(problem.features.num_features, jnp.result_type(float))
    weights = jnp.asarray(weights, jnp.result_type(float))
    optimizer = make_optimizer(config.optimizer, config.learning_rate)
    inf = jnp.array(jnp.inf, weights.dtype)
    return MaxEntState(weights, optimizer.init(weights), inf, inf, jnp.array(0),
                       jnp.array(False))


def step(key: jax.Array, state: MaxEntState, problem: IRLProblem, *,
         config: MaxEntConfig = MaxEntConfig()) -> tuple[MaxEntState, MaxEntInfo]:
    """One optimiser step; a converged state is returned unchanged.

    Convergence: gradient infinity norm `<= gtol`, or relative objective change `<= ftol`.
    """
    del key
    optimizer = make_optimizer(config.optimizer, config.learning_rate)

    def fun(w):
        return maxent_objective(w, problem.mdp, problem.features, problem.demos, l2=config.l2,
                                temperature=config.temperature, causal=config.causal,
                                demo_mask=problem.demo_mask, lapse=config.lapse)

    if _has_linesearch(state.opt_state):
        # L-BFGS's line search already evaluated the objective at the new point.
        value, grad = optax.value_and_grad_from_state(fun)(state.weights, state=state.opt_state)
    else:
        value, grad = jax.value_and_grad(fun)(state.weights)
    updates, opt_state = optimizer.update(grad, state.opt_state, state.weights, value=value,
                                          grad=grad, value_fn=fun)
    weights = optax.apply_updates(state.weights, updates)
    grad_norm = jnp.max(jnp.abs(grad))
    change = jnp.abs(state.objective - value)
    converged = (grad_norm <= config.gtol) | (
        change <= config.ftol * jnp.maximum(1.0, jnp.abs(value)))
    new = MaxEntState(weights, opt_state, value, grad_norm, state.iteration + 1, converged)
    new = jax.tree.map(lambda old, nxt: jnp.where(state.converged, old, nxt), state, new)
    return new, MaxEntInfo(new.objective, new.grad_norm)


def _done(state: MaxEntState) -> jax.Array:
    return state.converged


def maxent(config: MaxEntConfig = MaxEntConfig()) -> Algorithm:
    """MaxEnt IRL as an `Algorithm` (hashable: equal configs share compiled programs)."""
    return Algorithm(static_partial(init, config=config), static_partial(step, config=config),
                     _done)


@functools.partial(jax.jit, static_argnames=("temperature", "causal", "lapse"))
def _per_demo_log_likelihood(weights, problem: IRLProblem, *, temperature, causal, lapse=0.0):
    return log_likelihood(problem.mdp, problem.features.reward(weights), problem.demos,
                          temperature=temperature, causal=causal, lapse=lapse)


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
    lapse: float = 0.0,
    model: str = "causal",
    init_weights=None,
    progress: bool | None = None,
    allow_impossible: bool = False,
    mesh: jax.sharding.Mesh | None = None,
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
        gtol, ftol: convergence tolerances (see `step`).
        temperature: demonstrator temperature assumed by the likelihood.
        lapse: probability in [0, 1) that a step is a uniformly random action (the
            epsilon-Boltzmann likelihood, `models.soft_bellman`; causal model only). With a
            lapse the objective is no longer convex in the weights.
        model: 'causal' (maximum causal entropy; any horizon) or 'trajectory' (MaxEnt over
            whole trajectories, finite horizon only; the same for deterministic dynamics).
        init_weights: `(D,)` start (zeros by default).
        progress: show a progress bar (default: when stderr is a terminal).
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP
            (refused by default; see `Demonstrations.check_mdp`).
        mesh: a `jax.sharding.Mesh` with a `"demos"` axis (`sharding.demo_mesh()`) to split
            the demonstrations across its devices (`sharding.shard_problem`); the numbers
            are those of one device up to rounding.

    Returns:
        `IRLResult` with K = 1: `weights (1, D)`, per-demonstration log-likelihood,
        `history` = objective per step, `converged`.

    Raises:
        InputError: inconsistent inputs or bad hyperparameters.
    """
    if not np.isfinite(float(l2)) or l2 < 0:
        raise InputError(f"l2 (prior precision) must be a finite number >= 0, got {l2}")
    if model not in ("causal", "trajectory"):
        raise InputError(f"model must be 'causal' or 'trajectory', got {model!r}")
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations \
            or max_iterations < 1:
        raise InputError(f"max_iterations must be an integer >= 1, got {max_iterations}")
    make_optimizer(optimizer, learning_rate)  # names a bad optimizer before any work
    lapse = check_lapse(lapse)
    if lapse and model != "causal":
        raise InputError("a lapse is defined for the causal model only (model='causal')")
    start = time.perf_counter()
    problem = make_problem(mdp, features, demos, allow_impossible=allow_impossible, mesh=mesh)
    config = MaxEntConfig(l2=float(l2), optimizer=optimizer, learning_rate=float(learning_rate),
                          gtol=float(gtol), ftol=float(ftol), temperature=float(temperature),
                          causal=model == "causal", lapse=lapse)
    algorithm = maxent(config)
    state = None
    if init_weights is not None:
        w0 = jnp.asarray(init_weights, jnp.result_type(float))
        if w0.shape != (features.num_features,):
            raise InputError(f"init_weights must have shape ({features.num_features},), "
                             f"got {w0.shape}")
        state = init(None, problem, config=config, weights=w0)
    out = run(algorithm, jax.random.key(0), problem, max_iterations=int(max_iterations),
              state=state, progress=progress, description=f"maxent ({optimizer})",
              metric=lambda i: float(i.objective))
    state = out.state
    iterations = int(state.iteration)
    n = demos.num_demos
    ll = np.asarray(_per_demo_log_likelihood(state.weights, problem,
                                             temperature=config.temperature,
                                             causal=config.causal,
                                             lapse=config.lapse))[:n]
    return IRLResult(
        method="maxent",
        weights=np.asarray(state.weights)[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=ll,
        feature_names=features.names,
        history=np.asarray(out.info.objective)[:iterations],
        converged=bool(state.converged),
        runtime_s=time.perf_counter() - start,
        extras={"iterations": iterations, "optimizer": optimizer, "l2": float(l2),
                "model": model, "temperature": float(temperature), "lapse": lapse},
    )
