"""Apprenticeship learning by the projection method (Abbeel & Ng 2004): the margin baseline.

Find weights `w` (|w| <= 1) whose optimal policy's feature expectations come within `epsilon`
of the expert's. Each iteration solves the forward problem for the current `w` by hard value
iteration, then projects the expert's feature expectations onto the line through the last
projection and the new policy's feature expectations.

The learned `w` is only defined up to scale (the method matches feature expectations, it
does not model the demonstrator's noise), so the reported log-likelihood uses `w` as is.
"""

from __future__ import annotations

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

from .maxent import check_problem
from .results import IRLResult

__all__ = ["ProjectionState", "ProjectionInfo", "empirical_feature_expectations", "init",
           "build_step", "fit_margin"]


class ProjectionState(NamedTuple):
    """State of the projection method.

    Attributes:
        weights: `(D,)` current weights `mu_E - mu_bar`.
        mu_bar: `(D,)` current projection point.
        margin: scalar `|mu_E - mu_bar|`, the distance still to close.
        best_weights: `(D,)` weights whose policy came closest to the expert so far.
        best_distance: scalar, that policy's `|mu_E - mu(pi)|`.
    """

    weights: jax.Array
    mu_bar: jax.Array
    margin: jax.Array
    best_weights: jax.Array
    best_distance: jax.Array


class ProjectionInfo(NamedTuple):
    """Per-iteration `margin` and `distance` of the new policy's features to the expert's."""

    margin: jax.Array
    distance: jax.Array


def empirical_feature_expectations(mdp: TabularMDP, features: Features,
                                   demos: Demonstrations) -> jax.Array:
    """`(D,)` mean (discounted, if the MDP is) feature counts of the demonstrations."""
    phi = features.values[demos.states, demos.actions]  # (N, T, D)
    weights = demos.mask.astype(phi.dtype)
    if mdp.discount is not None:
        weights = weights * mdp.discount ** jnp.arange(demos.max_length)[None, :]
    return jnp.einsum("nt,ntd->d", weights, phi) / demos.num_demos


def _start_distribution(mdp: TabularMDP, demos: Demonstrations) -> jax.Array:
    counts = jnp.zeros(mdp.num_states).at[demos.states[:, 0]].add(1.0)
    return counts / demos.num_demos


def _policy_features(mdp, features, weights, initial):
    policy = value_iteration(mdp, features.reward(weights)).policy
    return feature_expectations(mdp, features.values, policy, initial)


def init(mdp: TabularMDP, features: Features, demos: Demonstrations) -> ProjectionState:
    """Start from the uniform random policy's feature expectations."""
    mu_e = empirical_feature_expectations(mdp, features, demos)
    uniform = jnp.full((mdp.num_states, mdp.num_actions), 1.0 / mdp.num_actions)
    mu0 = feature_expectations(mdp, features.values, uniform, _start_distribution(mdp, demos))
    w = mu_e - mu0
    dist = jnp.linalg.norm(w)
    return ProjectionState(w, mu0, dist, w, dist)


def build_step(mdp: TabularMDP, features: Features, demos: Demonstrations):
    """A pure `step(state) -> (state, info)` of the projection method."""
    mu_e = empirical_feature_expectations(mdp, features, demos)
    initial = _start_distribution(mdp, demos)

    def step(state: ProjectionState):
        mu = _policy_features(mdp, features, state.weights, initial)
        distance = jnp.linalg.norm(mu_e - mu)
        direction = mu - state.mu_bar
        denom = jnp.maximum(jnp.dot(direction, direction), 1e-12)
        alpha = jnp.clip(jnp.dot(direction, mu_e - state.mu_bar) / denom, 0.0, 1.0)
        mu_bar = state.mu_bar + alpha * direction
        weights = mu_e - mu_bar
        better = distance < state.best_distance
        new = ProjectionState(
            weights, mu_bar, jnp.linalg.norm(weights),
            jnp.where(better, state.weights, state.best_weights),
            jnp.minimum(distance, state.best_distance),
        )
        return new, ProjectionInfo(new.margin, distance)

    return step


def fit_margin(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    epsilon: float = 1e-3,
    max_iterations: int = 50,
    temperature: float = 1.0,
) -> IRLResult:
    """Fit the projection method; stops when the margin falls below `epsilon`.

    Args:
        mdp, features, demos: the problem.
        epsilon: stopping margin on `|mu_E - mu_bar|`.
        max_iterations: cap on forward solves.
        temperature: used only to report the soft log-likelihood of the result.

    Returns:
        `IRLResult` with K = 1 and unit-norm `weights`: the weights of the policy whose
        feature expectations came closest to the expert's; `extras` holds the margins.
    """
    check_problem(mdp, features, demos)
    if epsilon <= 0 or max_iterations < 1:
        raise InputError("epsilon must be > 0 and max_iterations >= 1")
    start = time.perf_counter()
    step = jax.jit(build_step(mdp, features, demos))
    state = init(mdp, features, demos)
    margins, distances = [], []
    for _ in range(max_iterations):
        state, info = step(state)
        margins.append(float(info.margin))
        distances.append(float(info.distance))
        if margins[-1] <= epsilon:
            break
    # The last weights have not been evaluated yet; compare them with the best so far.
    final_distance = float(jnp.linalg.norm(
        empirical_feature_expectations(mdp, features, demos)
        - _policy_features(mdp, features, state.weights, _start_distribution(mdp, demos))))
    w = state.weights if final_distance <= float(state.best_distance) else state.best_weights
    w = np.asarray(w / jnp.maximum(jnp.linalg.norm(w), 1e-12))
    ll = np.asarray(log_likelihood(mdp, features.reward(jnp.asarray(w)), demos,
                                   temperature=temperature))
    n = demos.num_demos
    return IRLResult(
        method="margin",
        weights=w[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=ll,
        feature_names=features.names,
        history=np.array(margins),
        converged=bool(margins[-1] <= epsilon),
        runtime_s=time.perf_counter() - start,
        extras={"margins": margins, "distances": distances,
                "feature_distance": min(final_distance, float(state.best_distance))},
    )
