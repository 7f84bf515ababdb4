"""EM's start and M-step: seeding the cluster slots from the demonstrations, and the
responsibility-weighted Adam steps that move every cluster's reward at once.

Seeding: each demonstration's log-likelihood gradient at `w = 0` (its "direction": empirical
minus expected feature counts under the uniform policy, in the causal sense) is normalised,
and k-means++ with a few Lloyd iterations groups the directions. It gives a data-driven,
deterministic-per-key start, the way Gaussian mixtures start from k-means.

Everything takes an `IRLProblem`; rows of `problem.demo_mask == 0` (padding added by
`make_problem` to reach a bucketed shape) weigh nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from bcirl.models.mixture import log_gaussian_prior

from ._clustering import check_positive
from ._em_moves import cluster_loglik, demo_log_likelihood
from .base import IRLProblem

__all__ = ["demo_directions", "kmeans_assign", "weighted_objective", "fit_weights",
           "make_adam"]


def demo_directions(problem: IRLProblem, *, temperature: float, lapse: float) -> jax.Array:
    """`(N, D)` unit vectors: each demonstration's log-likelihood gradient at `w = 0` (zero
    rows for padding).

    One forward-mode Jacobian (D tangents) of the `(N,)` log-likelihood.
    """
    ll = demo_log_likelihood(problem, temperature, lapse)
    g = jax.jacfwd(ll)(jnp.zeros(problem.features.num_features))
    return g / jnp.maximum(jnp.linalg.norm(g, axis=1, keepdims=True), 1e-12)


def kmeans_assign(key: jax.Array, points: jax.Array, num_clusters: int,
                  iterations: int = 10, weight: jax.Array | None = None) -> jax.Array:
    """k-means++ seeding then Lloyd iterations; `(N,)` cluster index of each point.

    Args:
        key: PRNG key (the result is deterministic per key).
        points: `(N, D)`.
        num_clusters: K (static); with K > N some clusters stay empty.
        iterations: Lloyd iterations (static).
        weight: `(N,)` optional 0/1 mask: points of weight 0 are never seeds and do not
            move the centres (they are still assigned).
    """
    n = points.shape[0]
    weight = jnp.ones(n, points.dtype) if weight is None else weight.astype(points.dtype)
    keys = jax.random.split(key, num_clusters)

    def sq_dist(centres):  # (N, K)
        return jnp.sum((points[:, None, :] - centres[None]) ** 2, axis=-1)

    first = points[jax.random.categorical(keys[0], jnp.where(weight > 0, 0.0, -jnp.inf))]
    centres = jnp.zeros((num_clusters, points.shape[1]), points.dtype).at[0].set(first)

    def seed(i, c):
        d = jnp.where(jnp.arange(num_clusters) < i, sq_dist(c), jnp.inf).min(axis=1)
        logits = jnp.where(weight > 0, jnp.log(d + 1e-12), -jnp.inf)
        return c.at[i].set(points[jax.random.categorical(keys[i], logits)])

    centres = jax.lax.fori_loop(1, num_clusters, seed, centres)

    def lloyd(c, _):
        z = jnp.argmin(sq_dist(c), axis=1)
        onehot = jax.nn.one_hot(z, num_clusters, dtype=points.dtype) * weight[:, None]
        counts = onehot.sum(axis=0)
        means = (onehot.T @ points) / jnp.maximum(counts, 1.0)[:, None]
        return jnp.where(counts[:, None] > 0, means, c), None

    centres, _ = jax.lax.scan(lloyd, centres, None, length=iterations)
    return jnp.argmin(sq_dist(centres), axis=1)


def weighted_objective(weights, resp, active, problem: IRLProblem, *, prior_mean,
                       prior_scale, temperature, lapse) -> jax.Array:
    """Responsibility-weighted log-posterior of all clusters (to be maximised).

    `sum_nk resp_nk log p(demo_n | w_k) - sum_{k active} |w_k - mean|^2 / (2 scale^2)`;
    `weights (K, D)`, `resp (N, K)` (zero rows for padding), `active (K,)`.
    """
    ll = cluster_loglik(problem, weights, temperature, lapse)
    prior = log_gaussian_prior(weights, prior_mean, prior_scale)
    return jnp.sum(resp * ll) + jnp.sum(jnp.where(active, prior, 0.0))


def fit_weights(weights, opt_state, resp, active, problem: IRLProblem, *, optimizer,
                steps: int, prior_mean, prior_scale, temperature, lapse):
    """A few optimiser steps on `weighted_objective`, all clusters at once.

    `opt_state` is per cluster (leading axis K, from `jax.vmap(optimizer.init)`), so each
    cluster has its own Adam moments; inactive clusters do not move.

    Returns:
        `(weights (K, D), opt_state)`.
    """

    def loss(w):
        return -weighted_objective(w, resp, active, problem, prior_mean=prior_mean,
                                   prior_scale=prior_scale, temperature=temperature,
                                   lapse=lapse)

    def body(carry, _):
        w, s = carry
        g = jax.grad(loss)(w)
        updates, s = jax.vmap(optimizer.update)(g, s, w)
        return (w + jnp.where(active[:, None], updates, 0.0), s), None

    (weights, opt_state), _ = jax.lax.scan(body, (weights, opt_state), None, length=steps)
    return weights, opt_state


def make_adam(learning_rate: float) -> optax.GradientTransformation:
    return optax.adam(check_positive("learning_rate", learning_rate))
