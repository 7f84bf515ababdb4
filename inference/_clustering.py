"""Pieces shared by the clustering fits (EM, SVI): validation, seeding, the M-step, results.

Seeding: each demonstration's log-likelihood gradient at `w = 0` (its "direction": empirical
minus expected feature counts under the uniform policy, in the causal sense) is normalised,
and k-means++ with a few Lloyd iterations groups the directions. It gives a data-driven,
deterministic-per-key start, the way Gaussian mixtures start from k-means.
"""

from __future__ import annotations

import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models.mixture import check_problem, cluster_log_likelihoods

from ._em_moves import demo_log_likelihood
from .results import IRLResult

__all__ = [
    "cap_clusters",
    "check_clustering_inputs",
    "check_counts",
    "check_positive",
    "demo_directions",
    "kmeans_assign",
    "weighted_objective",
    "fit_weights",
    "make_adam",
    "default_min_mass",
    "keep_clusters",
    "clustering_result",
]


def check_clustering_inputs(mdp, features, demos, *, max_clusters, alpha=None,
                            prior_scale=1.0, temperature=1.0) -> int:
    """Validate a clustering problem; returns `max_clusters` as an int, capped at the
    number of demonstrations (see `cap_clusters`).

    Raises:
        InputError: `max_clusters < 1`, `alpha <= 0`, a non-positive `prior_scale` or
            `temperature`, or data that do not fit the MDP.
    """
    if isinstance(max_clusters, bool) or int(max_clusters) != max_clusters \
            or int(max_clusters) < 1:
        raise InputError(f"max_clusters (K) must be an integer >= 1, got {max_clusters!r}")
    for name, value in (("alpha", alpha), ("prior_scale", prior_scale),
                        ("temperature", temperature)):
        if value is None:
            continue
        if not np.isfinite(float(value)) or float(value) <= 0:
            hint = " (the DP/CRP concentration; try alpha=1.0)" if name == "alpha" else ""
            raise InputError(f"{name} must be a positive number, got {value!r}{hint}")
    check_problem(mdp, features, demos)
    return cap_clusters(int(max_clusters), demos.num_demos)


def cap_clusters(max_clusters: int, num_demos: int) -> int:
    """`max_clusters` capped at N, the number of demonstrations, with a `UserWarning` saying
    so when it is: a cluster needs at least one demonstration, so more than N slots cannot
    be filled and only cost time (100000 slots for 6 demonstrations ran for minutes)."""
    if max_clusters <= num_demos:
        return max_clusters
    warnings.warn(f"max_clusters={max_clusters} capped to {num_demos}, the number of "
                  f"demonstrations", UserWarning, stacklevel=4)
    return num_demos


def check_counts(minimum: int = 1, **counts) -> None:
    """Raise `InputError` naming the first of `counts` that is not an integer >= `minimum`."""
    for name, value in counts.items():
        if isinstance(value, bool) or int(value) != value or int(value) < minimum:
            raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value) -> float:
    """`value` as a float; `InputError` unless it is a finite positive number."""
    if not np.isfinite(float(value)) or float(value) <= 0:
        raise InputError(f"{name} must be positive, got {value!r}")
    return float(value)


def demo_directions(mdp: TabularMDP, features: Features, demos: Demonstrations, *,
                    temperature: float = 1.0) -> jax.Array:
    """`(N, D)` unit vectors: each demonstration's log-likelihood gradient at `w = 0`.

    One forward-mode Jacobian (D tangents) of the `(N,)` log-likelihood.
    """

    ll = demo_log_likelihood(mdp, features, demos, temperature)
    g = jax.jacfwd(ll)(jnp.zeros(features.num_features))
    return g / jnp.maximum(jnp.linalg.norm(g, axis=1, keepdims=True), 1e-12)


def kmeans_assign(key: jax.Array, points: jax.Array, num_clusters: int,
                  iterations: int = 10) -> jax.Array:
    """k-means++ seeding then Lloyd iterations; `(N,)` cluster index of each point.

    Args:
        key: PRNG key (the result is deterministic per key).
        points: `(N, D)`.
        num_clusters: K (static); with K > N some clusters stay empty.
        iterations: Lloyd iterations (static).
    """
    n = points.shape[0]
    keys = jax.random.split(key, num_clusters)

    def sq_dist(centres):  # (N, K)
        return jnp.sum((points[:, None, :] - centres[None]) ** 2, axis=-1)

    first = points[jax.random.randint(keys[0], (), 0, n)]
    centres = jnp.zeros((num_clusters, points.shape[1]), points.dtype).at[0].set(first)

    def seed(i, c):
        d = jnp.where(jnp.arange(num_clusters) < i, sq_dist(c), jnp.inf).min(axis=1)
        idx = jax.random.categorical(keys[i], jnp.log(d + 1e-12))
        return c.at[i].set(points[idx])

    centres = jax.lax.fori_loop(1, num_clusters, seed, centres)

    def lloyd(c, _):
        z = jnp.argmin(sq_dist(c), axis=1)
        onehot = jax.nn.one_hot(z, num_clusters, dtype=points.dtype)
        counts = onehot.sum(axis=0)
        means = (onehot.T @ points) / jnp.maximum(counts, 1.0)[:, None]
        return jnp.where(counts[:, None] > 0, means, c), None

    centres, _ = jax.lax.scan(lloyd, centres, None, length=iterations)
    return jnp.argmin(sq_dist(centres), axis=1)


def weighted_objective(weights, resp, active, mdp, features, demos, *, prior_mean,
                       prior_scale, temperature) -> jax.Array:
    """Responsibility-weighted log-posterior of all clusters (to be maximised).

    `sum_nk resp_nk log p(demo_n | w_k) - sum_{k active} |w_k - mean|^2 / (2 scale^2)`;
    `weights (K, D)`, `resp (N, K)`, `active (K,)`.
    """
    ll = cluster_log_likelihoods(mdp, features, demos, weights, temperature=temperature)
    prior = jnp.sum((weights - prior_mean) ** 2, axis=1) / (2.0 * prior_scale**2)
    return jnp.sum(resp * ll) - jnp.sum(jnp.where(active, prior, 0.0))


def fit_weights(weights, opt_state, resp, active, mdp, features, demos, *, optimizer,
                steps: int, prior_mean, prior_scale, temperature):
    """A few optimiser steps on `weighted_objective`, all clusters at once.

    `opt_state` is per cluster (leading axis K, from `jax.vmap(optimizer.init)`), so each
    cluster has its own Adam moments; inactive clusters do not move.

    Returns:
        `(weights (K, D), opt_state)`.
    """

    def loss(w):
        return -weighted_objective(w, resp, active, mdp, features, demos,
                                   prior_mean=prior_mean, prior_scale=prior_scale,
                                   temperature=temperature)

    def body(carry, _):
        w, s = carry
        g = jax.grad(loss)(w)
        updates, s = jax.vmap(optimizer.update)(g, s, w)
        return (w + jnp.where(active[:, None], updates, 0.0), s), None

    (weights, opt_state), _ = jax.lax.scan(body, (weights, opt_state), None, length=steps)
    return weights, opt_state


def make_adam(learning_rate: float) -> optax.GradientTransformation:
    return optax.adam(check_positive("learning_rate", learning_rate))


def default_min_mass(num_demos: int, min_mass: float | None) -> float:
    """The reporting threshold on a cluster's mass: 5% of the demonstrations, at least 1."""
    if min_mass is None:
        return max(1.0, 0.05 * num_demos)
    if not np.isfinite(float(min_mass)) or float(min_mass) < 0:
        raise InputError(f"min_mass must be a non-negative number, got {min_mass!r}")
    return float(min_mass)


def keep_clusters(mdp, features, demos, weights, mass, *, temperature: float,
                  min_mass: float):
    """Drop clusters whose mass is below `min_mass` and re-evaluate the rest.

    Args:
        weights: `(K, D)`; mass: `(K,)` expected number of demonstrations per cluster.

    Returns:
        `(weights (K', D), mixing (K',), responsibilities (N, K'), per-demo log-likelihood
        (N,))`, where the kept clusters' mixing is their mass renormalised and the dropped
        clusters' demonstrations are re-assigned by an E-step. The largest cluster is always
        kept.
    """
    weights, mass = np.asarray(weights, float), np.asarray(mass, float)
    keep = mass >= min_mass
    keep[np.argmax(mass)] = True
    weights, mass = weights[keep], mass[keep]
    loglik = cluster_log_likelihoods(mdp, features, demos, jnp.asarray(weights),
                                     temperature=temperature)
    log_mix = jnp.log(jnp.asarray(mass / mass.sum()))
    joint = log_mix + loglik
    per_demo = jax.scipy.special.logsumexp(joint, axis=1)
    resp = jnp.exp(joint - per_demo[:, None])
    return weights, mass / mass.sum(), np.asarray(resp), np.asarray(per_demo)


def clustering_result(method: str, features: Features, weights, mixing, resp, per_demo, *,
                      history, converged, runtime_s, extras: dict[str, Any],
                      posterior=None) -> IRLResult:
    """An `IRLResult` with clusters sorted by decreasing mass."""
    weights, mixing, resp = (np.asarray(x, float) for x in (weights, mixing, resp))
    order = np.argsort(-resp.sum(axis=0), kind="stable")
    return IRLResult(
        method=method,
        weights=weights[order],
        mixing=mixing[order] / mixing.sum(),
        responsibilities=resp[:, order],
        per_demo_log_likelihood=np.asarray(per_demo, float),
        feature_names=features.names,
        history=np.asarray(history, float),
        converged=bool(converged),
        runtime_s=float(runtime_s),
        extras=extras,
        posterior=posterior,
    )
