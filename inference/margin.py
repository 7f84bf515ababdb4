"""Apprenticeship learning by the projection method (Abbeel & Ng 2004): the margin baseline.

Find weights `w` (|w| <= 1) whose optimal policy's feature expectations come within `epsilon`
of the expert's. Each iteration solves the forward problem for the current `w` by hard value
iteration, then projects the expert's feature expectations onto the line through the last
projection and the new policy's feature expectations.

The learned `w` is only defined up to scale (the method matches feature expectations, it
does not model the demonstrator's noise), so the reported log-likelihood uses `w` as is.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import (
    Demonstrations,
    Features,
    InputError,
    TabularMDP,
    feature_expectations,
    log_likelihood,
    value_iteration,
)

from .base import Algorithm, IRLProblem, make_problem, run, static_partial
from .results import IRLResult

__all__ = ["MarginConfig", "ProjectionState", "ProjectionInfo",
           "empirical_feature_expectations", "init", "step", "margin", "fit_margin"]


class ProjectionState(NamedTuple):
    """State of the projection method.

    Attributes:
        weights: `(D,)` current weights `mu_E - mu_bar`.
        mu_bar: `(D,)` current projection point.
        margin: scalar `|mu_E - mu_bar|`, the distance still to close.
        best_weights: `(D,)` weights whose policy came closest to the expert so far.
        best_distance: scalar, that policy's `|mu_E - mu(pi)|`.
        expert_features: `(D,)` the expert's feature expectations `mu_E`.
        initial: `(S,)` the demonstrations' start distribution.
    """

    weights: jax.Array
    mu_bar: jax.Array
    margin: jax.Array
    best_weights: jax.Array
    best_distance: jax.Array
    expert_features: jax.Array
    initial: jax.Array


class ProjectionInfo(NamedTuple):
    """Per-iteration `margin` and `distance` of the new policy's features to the expert's."""

    margin: jax.Array
    distance: jax.Array


def empirical_feature_expectations(mdp: TabularMDP, features: Features,
                                   demos: Demonstrations,
                                   demo_mask: jax.Array | None = None) -> jax.Array:
    """`(D,)` mean (discounted, if the MDP is) feature counts of the demonstrations
    (weighted by `demo_mask (N,)` when given: padding gets 0)."""
    phi = features.values[demos.states, demos.actions]  # (N, T, D)
    weights = demos.mask.astype(phi.dtype)
    if mdp.discount is not None:
        weights = weights * mdp.discount ** jnp.arange(demos.max_length)[None, :]
    n = demos.num_demos
    if demo_mask is not None:
        weights, n = weights * demo_mask[:, None], jnp.sum(demo_mask)
    return jnp.einsum("nt,ntd->d", weights, phi) / n


def _start_distribution(mdp: TabularMDP, problem: IRLProblem) -> jax.Array:
    counts = jnp.zeros(mdp.num_states).at[problem.demos.states[:, 0]].add(problem.demo_mask)
    return counts / problem.num_demos


def _policy_features(mdp, features, weights, initial):
    policy = value_iteration(mdp, features.reward(weights)).policy
    return feature_expectations(mdp, features.values, policy, initial)


@dataclasses.dataclass(frozen=True)
class MarginConfig:
    """Hyperparameters of the projection method: stop when the margin is at most `epsilon`."""

    epsilon: float = 1e-3


def _uniform_policy(mdp) -> jax.Array:
    """`(S, A)` uniform over each state's available actions."""
    if mdp.action_mask is None:
        return jnp.full((mdp.num_states, mdp.num_actions), 1.0 / mdp.num_actions)
    allowed = mdp.action_mask.astype(jnp.result_type(float))
    return allowed / allowed.sum(axis=1, keepdims=True)


def init(key: jax.Array, problem: IRLProblem) -> ProjectionState:
    """Start from the uniform random policy's feature expectations (`key` is unused)."""
    del key
    mdp, features = problem.mdp, problem.features
    mu_e = empirical_feature_expectations(mdp, features, problem.demos, problem.demo_mask)
    initial = _start_distribution(mdp, problem)
    uniform = _uniform_policy(mdp)
    mu0 = feature_expectations(mdp, features.values, uniform, initial)
    w = mu_e - mu0
    dist = jnp.linalg.norm(w)
    return ProjectionState(w, mu0, dist, w, dist, mu_e, initial)


def step(key: jax.Array, state: ProjectionState,
         problem: IRLProblem) -> tuple[ProjectionState, ProjectionInfo]:
    """One forward solve and projection (pure; `key` is unused)."""
    del key
    mu_e = state.expert_features
    mu = _policy_features(problem.mdp, problem.features, state.weights, state.initial)
    distance = jnp.linalg.norm(mu_e - mu)
    direction = mu - state.mu_bar
    denom = jnp.maximum(jnp.dot(direction, direction), 1e-12)
    alpha = jnp.clip(jnp.dot(direction, mu_e - state.mu_bar) / denom, 0.0, 1.0)
    mu_bar = state.mu_bar + alpha * direction
    weights = mu_e - mu_bar
    better = distance < state.best_distance
    new = state._replace(
        weights=weights, mu_bar=mu_bar, margin=jnp.linalg.norm(weights),
        best_weights=jnp.where(better, state.weights, state.best_weights),
        best_distance=jnp.minimum(distance, state.best_distance))
    return new, ProjectionInfo(new.margin, distance)


def _done(state: ProjectionState, *, config: MarginConfig) -> jax.Array:
    return state.margin <= config.epsilon


def margin(config: MarginConfig = MarginConfig()) -> Algorithm:
    """The projection method as an `Algorithm`."""
    return Algorithm(init, step, static_partial(_done, config=config))


@jax.jit
def _finish(state: ProjectionState, problem: IRLProblem):
    """Unit-norm weights of the closest policy (the last weights are evaluated here) and the
    distance of its features to the expert's."""
    final = jnp.linalg.norm(state.expert_features - _policy_features(
        problem.mdp, problem.features, state.weights, state.initial))
    better = final <= state.best_distance
    w = jnp.where(better, state.weights, state.best_weights)
    return w / jnp.maximum(jnp.linalg.norm(w), 1e-12), jnp.minimum(final, state.best_distance)


def fit_margin(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    epsilon: float = 1e-3,
    max_iterations: int = 50,
    temperature: float = 1.0,
    progress: bool | None = None,
    allow_impossible: bool = False,
) -> IRLResult:
    """Fit the projection method; stops when the margin falls below `epsilon`.

    Args:
        mdp, features, demos: the problem.
        epsilon: stopping margin on `|mu_E - mu_bar|`.
        max_iterations: cap on forward solves.
        temperature: used only to report the soft log-likelihood of the result.
        progress: tqdm progress bar (default: when stderr is a terminal).
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP
            (refused by default; see `Demonstrations.check_mdp`).

    Returns:
        `IRLResult` with K = 1 and unit-norm `weights`: the weights of the policy whose
        feature expectations came closest to the expert's; `extras` holds the margins.

    Raises:
        InputError: inconsistent inputs, `epsilon <= 0` or `max_iterations < 1`.
    """
    if not np.isfinite(float(epsilon)) or epsilon <= 0:
        raise InputError(f"epsilon must be a finite number > 0, got {epsilon}")
    start = time.perf_counter()
    problem = make_problem(mdp, features, demos, allow_impossible=allow_impossible)
    out = run(margin(MarginConfig(float(epsilon))), jax.random.key(0), problem,
              max_iterations=max_iterations, progress=progress, description="margin",
              metric=lambda i: float(i.margin))
    margins = np.asarray(out.info.margin)[: int(out.iterations)].tolist()
    distances = np.asarray(out.info.distance)[: int(out.iterations)].tolist()
    w, feature_distance = _finish(out.state, problem)
    w = np.asarray(w)
    ll = np.asarray(log_likelihood(mdp, features.reward(jnp.asarray(w)), problem.demos,
                                   temperature=temperature))[: demos.num_demos]
    n = demos.num_demos
    return IRLResult(
        method="margin",
        weights=w[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=ll,
        feature_names=features.names,
        history=np.array(margins),
        converged=bool(out.state.margin <= epsilon),
        runtime_s=time.perf_counter() - start,
        extras={"margins": margins, "distances": distances,
                "feature_distance": float(feature_distance)},
    )
