"""The state EM's moves act on and their shared arithmetic: `Clustering`, the acceptance
rule, E-steps, the CRP prior, split directions, merge rankings and the final polish.

Everything here is pure and works on K cluster slots with an `active (K,)` mask, on an
`IRLProblem` whose padded rows (`demo_mask == 0`, added by `make_problem` to reach a bucketed
shape) weigh nothing: every `(N, K)` responsibility matrix has zero rows there. `config` is an
`em.EMConfig` (any object with its attributes). The moves themselves (the CRP's candidate
cluster, the merge and split-and-merge tests) are in `_em_proposals`, their refits in
`_em_refits`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    log_gaussian_prior,
)

from ._em_refits import refit_where
from ._laplace import (
    demo_gradients,
    demo_log_likelihood,
    log_evidence,
    log_mixing,
    occam_curvature,
    total_log_likelihood,
)

__all__ = ["Clustering", "MoveInfo", "accept", "first_occurrences", "propose_each",
           "demo_log_likelihood", "cluster_loglik", "cross_fit", "merge_pairs",
           "total_log_likelihood", "log_mixing", "refresh", "crp_log_prior", "demo_gradients",
           "log_evidence", "split_side", "split_by_gradients", "polish"]


class Clustering(NamedTuple):
    """A soft clustering of N demonstrations over K cluster slots, the state the moves act on.

    Attributes:
        weights: `(K, D)` reward weights (rows of inactive slots are ignored).
        mass: `(K,)` soft assignment mass `sum_n r_nk` (0 for inactive slots).
        active: `(K,)` bool, slots holding a cluster.
        loglik: `(N, K)` log-likelihood of every demonstration under every slot's weights.
        resp: `(N, K)` responsibilities (zero rows for padding, zero columns where inactive).
        log_likelihood: scalar, the marginal log-likelihood `sum_n log sum_k pi_k p_nk`.
        score: scalar, the Laplace log evidence (`log_evidence`).
    """

    weights: jax.Array
    mass: jax.Array
    active: jax.Array
    loglik: jax.Array
    resp: jax.Array
    log_likelihood: jax.Array
    score: jax.Array


class MoveInfo(NamedTuple):
    """What a move did.

    Attributes:
        accepted: scalar bool, whether the clustering changed.
        best_score: scalar, the evidence of the best candidate (accepted or not).
    """

    accepted: jax.Array
    best_score: jax.Array


def first_occurrences(codes: jax.Array) -> jax.Array:
    """`(C,)` bool: whether each of the `(C,)` integer codes is the first with its value."""
    earlier = jnp.tril(codes[:, None] == codes[None, :], k=-1)
    return ~jnp.any(earlier, axis=1)


def propose_each(propose, current: Clustering, args, fresh) -> Clustering:
    """`propose(*arg)` for each candidate (`lax.map`), skipping the candidates that repeat an
    earlier one (`fresh (C,)` False): they get the current clustering with score -inf, so the
    best candidate (the first of equal ones, `jnp.argmax`) is the same as with every candidate
    scored. The draws repeat often: with three clusters, four merge candidates name at most
    three pairs. A real branch only unbatched: under `vmap` every candidate is scored."""
    skipped = current._replace(score=jnp.full_like(current.score, -jnp.inf))

    def one(xs):
        *arg, new = xs
        return jax.lax.cond(new, lambda: propose(*arg), lambda: skipped)

    return jax.lax.map(one, (*args, fresh))


def accept(candidates: Clustering, current: Clustering) -> tuple[Clustering, MoveInfo]:
    """Keep the best of `candidates` (each leaf with a leading candidate axis) iff its score
    beats the current clustering's and there is more than one cluster to move."""
    best = jnp.argmax(candidates.score)
    accepted = (candidates.score[best] > current.score) & (jnp.sum(current.active) > 1)
    kept = jax.tree.map(lambda new, old: jnp.where(accepted, new[best], old), candidates,
                        current)
    return kept, MoveInfo(accepted, candidates.score[best])


def cluster_loglik(problem, weights, temperature, lapse) -> jax.Array:
    """`(N, K)` log-likelihood of every demonstration under every cluster's weights."""
    return cluster_log_likelihoods(problem.mdp, problem.features, problem.demos, weights,
                                   temperature=temperature, lapse=lapse)


def crp_log_prior(mass, active, resp, new_slot, alpha) -> jax.Array:
    """`(N, K)` log CRP prior weights of the E-step (up to a per-row constant).

    Demonstration n joins active cluster k with weight `m_k - r_nk` (the soft mass of k
    without n) and the new cluster (`new_slot`) with weight `alpha`; inactive slots get 0.

    Args:
        mass: `(K,)`; active, new_slot: `(K,)` bool; resp: `(N, K)` current responsibilities.
    """
    loo = jnp.maximum(mass[None, :] - resp, 1e-30)
    log_prior = jnp.where(active[None, :], jnp.log(loo), -jnp.inf)
    return jnp.where(new_slot[None, :], jnp.log(alpha), log_prior)


def refresh(loglik, mass, active, mask):
    """Plain E-step: responsibilities (zero rows where `mask` is 0) and mass under
    `pi = mass / N`."""
    resp = cluster_responsibilities(log_mixing(mass, active), loglik) * mask[:, None]
    return resp, resp.sum(axis=0)


def split_side(w, r, problem, config) -> jax.Array:
    """`(N,)` bool: the demonstrations on the positive side of the principal direction of the
    log-likelihood gradients at `w`, weighted by the responsibilities `r (N,)` (the top
    eigenvector of the cluster's centred empirical Fisher information)."""

    ll_of = demo_log_likelihood(problem, config.temperature, config.lapse)
    return split_by_gradients(jax.jacfwd(ll_of)(w), r)


def split_by_gradients(g, r) -> jax.Array:
    """`split_side` from the gradients `g (N, D)` at the cluster's weights."""
    g = g - (r @ g / jnp.maximum(r.sum(), 1e-12))[None, :]
    _, vecs = jnp.linalg.eigh(jnp.einsum("n,nd,ne->de", r, g, g))
    return (g @ vecs[:, -1]) > 0


def cross_fit(loglik, resp, mass) -> jax.Array:
    """`(K, K)` symmetric: the change in mean per-demonstration log-likelihood if clusters k
    and j swapped rewards, `(sum_n r_nj (l_nk - l_nj) + r_nk (l_nj - l_nk)) / (m_k + m_j)`.

    Args:
        loglik, resp: `(N, K)`; mass: `(K,)` (`resp.sum(0)`).

    With hard assignments and each reward fitting its own cluster best it is <= 0 (soft
    responsibilities can make it positive). It ranks merges from the matrices at hand: near 0
    where one reward explains both clusters' demonstrations (the same behaviour), large and
    negative where they conflict, in between where the clusters' demonstrations share little
    (nothing to agree on). Demonstrations impossible under every cluster (log-likelihood
    -inf throughout) carry no ranking information and are left out; elsewhere -inf is
    clamped to a large finite penalty.
    """
    informative = jnp.any(jnp.isfinite(loglik), axis=1, keepdims=True)
    resp = jnp.where(informative, resp, 0.0)
    loglik = jnp.where(informative, jnp.maximum(loglik, -1e20), 0.0)
    own = jnp.sum(resp * loglik, axis=0)          # (K,) sum_n r_nk l_nk
    other = resp.T @ loglik                       # (K, K): [j, k] = sum_n r_nj l_nk
    loss = other - own[:, None]                   # [j, k]: j's demonstrations under w_k
    total = jnp.maximum(mass[:, None] + mass[None, :], 1e-12)
    return (loss + loss.T) / total


def merge_pairs(key, loglik, resp, mass, active, num: int):
    """`num` (static) distinct pairs `(k, j)` of active clusters to try merging: drawn without
    replacement (Gumbel top-k) with log-weights `cross_fit`, so pairs whose rewards explain
    each other's demonstrations come first.

    Args:
        key: PRNG key; loglik, resp: `(N, K)`; mass: `(K,)`; active: `(K,)` bool.

    Returns `(k (num,), j (num,))`, k the smaller cluster of each pair (the one that goes).
    With fewer valid pairs than `num` the extra draws repeat the first one (skipped by
    `first_occurrences`); with none (one active cluster) every draw is the pair `(0, 0)`,
    which `accept` refuses. The ranking is per demonstration, so unlike the blind draw it
    replaced (k proportional to 1 / mass) it does not favour merging small clusters.
    """
    num_slots = loglik.shape[1]
    slots = jnp.arange(num_slots)
    valid = active[:, None] & active[None, :] & (slots[:, None] < slots[None, :])
    logits = jnp.where(valid, cross_fit(loglik, resp, mass), -jnp.inf).reshape(-1)
    noisy = logits + jax.random.gumbel(key, logits.shape)
    # top_k needs k <= K * K (K = 1 has one entry); the extra draws repeat the first.
    _, flat = jax.lax.top_k(noisy, min(num, num_slots * num_slots))
    flat = jnp.concatenate([flat, jnp.full(num - flat.shape[0], flat[0])])
    flat = jnp.where(jnp.isfinite(logits[flat]), flat, flat[0])
    a, b = flat // num_slots, flat % num_slots
    small = mass[a] <= mass[b]
    return jnp.where(small, a, b), jnp.where(small, b, a)


def polish(state, problem, config):
    """Refit every active cluster of an `EMState` by L-BFGS on its responsibilities, then
    one E-step; the state's mass, log-likelihood and score are refreshed."""
    mask = problem.demo_mask
    loglik = cluster_loglik(problem, state.weights, config.temperature, config.lapse)
    resp, _ = refresh(loglik, state.mass, state.active, mask)
    weights = refit_where(state.weights, resp, state.active, problem, config)
    fitted = resp  # the Hessian is taken where the rewards were fitted (see `_laplace`)
    loglik = cluster_loglik(problem, weights, config.temperature, config.lapse)
    resp, mass = refresh(loglik, state.mass, state.active, mask)
    mass = jnp.where(state.active, mass, 0.0)
    if config.nonparametric:
        if config.occam == "fisher":
            grads = demo_gradients(problem, weights, config.temperature, config.lapse,
                                   state.active)
            curvature = occam_curvature(problem, config, weights, resp, state.active, grads)
        else:
            curvature = occam_curvature(problem, config, weights, fitted, state.active)
        score, ll = log_evidence(weights, mass, state.active, loglik, curvature, config, mask)
    else:
        ll = total_log_likelihood(mask, log_mixing(mass, state.active), loglik)
        prior = log_gaussian_prior(weights, config.prior_mean, config.prior_scale)
        score = ll + jnp.sum(jnp.where(state.active, prior, 0.0))
    return state._replace(weights=weights, mass=mass, log_likelihood=ll, score=score)
