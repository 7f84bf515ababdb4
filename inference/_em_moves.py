"""The moves of the non-parametric EM (see `em`): evidence, proposals, merge tests.

Everything here is pure and works on K cluster slots with an `active (K,)` mask, on an
`IRLProblem` whose padded rows (`demo_mask == 0`, added by `make_problem` to reach a bucketed
shape) weigh nothing: every `(N, K)` responsibility matrix has zero rows there. `config` is an
`em.EMConfig` (any object with its attributes).

The tests that change the clustering (`merge_test`, `reassign_test`) are
`(key, Clustering, problem, config) -> (Clustering, MoveInfo)`: they score candidate
clusterings by the Laplace evidence and keep the best one iff it beats the current one, with
one `tree.map(where)` over the named state (`accept`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from bcirl.models._validation import one_of
from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    log_gaussian_prior,
)

from ._laplace import (
    cluster_hessian,
    demo_gradients,
    demo_log_likelihood,
    log_evidence,
    log_mixing,
    occam_curvature,
    total_log_likelihood,
)
from ._lbfgs import minimize_lbfgs

__all__ = ["Clustering", "MoveInfo", "accept", "first_occurrences", "propose_each",
           "demo_log_likelihood", "cluster_loglik", "cross_fit", "merge_pairs",
           "total_log_likelihood", "log_mixing", "refresh", "crp_log_prior", "demo_gradients",
           "log_evidence", "refit_one",
           "propose_cluster", "split_side", "split_by_gradients", "merge_test", "reassign_test",
           "polish", "REFIT_OPTIMIZERS", "check_refit"]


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
    best candidate (the first of equal ones, `jnp.argmax`) is the same as with every refit run.
    The draws repeat often: with three clusters, four merge candidates name at most three
    pairs. A real branch only unbatched: under `vmap` every candidate is refitted."""
    skipped = current._replace(score=jnp.full_like(current.score, -jnp.inf))

    def one(xs):
        *arg, new = xs
        return jax.lax.cond(new, lambda: propose(*arg), lambda: skipped)

    # lax.map, not vmap: unbatched, the branch skips the repeats, where vmap would refit
    # every candidate and run each refit's while loop (optax's zoom line search, or
    # minimize_lbfgs's) to the slowest one's count: 3x slower for 4 candidates on CPU.
    return jax.lax.map(one, (*args, fresh))


def accept(candidates: Clustering, current: Clustering) -> tuple[Clustering, MoveInfo]:
    """Keep the best of `candidates` (each leaf with a leading candidate axis) iff its score
    beats the current clustering's and there is more than one cluster to move."""
    best = jnp.argmax(candidates.score)
    accepted = (candidates.score[best] > current.score) & (jnp.sum(current.active) > 1)
    kept = jax.tree.map(lambda new, old: jnp.where(accepted, new[best], old), candidates,
                        current)
    return kept, MoveInfo(accepted, candidates.score[best])


def cluster_loglik(problem, weights, temperature) -> jax.Array:
    """`(N, K)` log-likelihood of every demonstration under every cluster's weights."""
    return cluster_log_likelihoods(problem.mdp, problem.features, problem.demos, weights,
                                   temperature=temperature)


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


REFIT_OPTIMIZERS = ("optax", "lbfgs")


def check_refit(refit) -> str:
    """`refit` (one of `REFIT_OPTIMIZERS`), or `InputError`."""
    return one_of("refit", refit, REFIT_OPTIMIZERS)


def refit_one(w0, resp_col, problem, config):
    """One cluster's MAP reward for the responsibilities `resp_col (N,)`: L-BFGS from `w0 (D,)`
    on the responsibility-weighted log-posterior; returns `(D,)`.

    `config.refit` picks the optimiser: `"optax"` (the default), `config.merge_steps`
    iterations of `optax.lbfgs` with its zoom line search, which traces the likelihood's
    value and gradient three times; or `"lbfgs"`, `minimize_lbfgs` with at most
    `2 * config.merge_steps` evaluations at one traced site, stopping once converged (optax
    spent a median of 26 on 20 iterations). `"lbfgs"` compiles a refit in about half the time
    and reaches an optimum at least as close on block-world and highway refits
    (`tests/test_lbfgs.py`), but it changes EM's search path: see `benchmarks/heldout_refit.py`
    and the README for why it is not the default."""
    ll_of = demo_log_likelihood(problem, config.temperature)

    def loss(w):
        return -(jnp.sum(resp_col * ll_of(w)) + log_gaussian_prior(w, config.prior_mean,
                                                                   config.prior_scale))

    if check_refit(config.refit) == "lbfgs":
        return minimize_lbfgs(loss, w0, evaluations=2 * config.merge_steps)
    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    def body(carry, _):
        w, s = carry
        value, grad = value_and_grad(w, state=s)
        updates, s = opt.update(grad, s, w, value=value, grad=grad, value_fn=loss)
        return (w + updates, s), None

    (w, _), _ = jax.lax.scan(body, (w0, opt.init(w0)), None, length=config.merge_steps)
    return w


def propose_cluster(key, weights, mass, active, resp, problem, config):
    """A data-driven candidate for the CRP's new cluster (the auxiliary parameter of Neal's
    algorithm 8, drawn from the data rather than from the base measure).

    A cluster k is drawn with probability proportional to its mass and split along the
    principal direction of its demonstrations' log-likelihood gradients at `w_k` (the top
    eigenvector of its empirical Fisher information): the candidate is the MAP reward, by
    L-BFGS from `w_k`, of the responsibility mass on the positive side. A cluster that mixes
    two behaviours splits along the direction that tells them apart.

    Args:
        key: PRNG key.
        weights: `(K, D)`; mass, active: `(K,)`; resp: `(N, K)` current responsibilities.

    Returns:
        `(weights (D,), log-likelihood of every demonstration (N,))`.
    """

    ll_of = demo_log_likelihood(problem, config.temperature)

    k = jax.random.categorical(key, jnp.where(active, jnp.log(jnp.maximum(mass, 1e-30)),
                                              -jnp.inf))
    r = resp[:, k]
    side = split_side(weights[k], r, problem, config)
    w = refit_one(weights[k], jnp.where(side, r, 0.0), problem, config)
    return w, ll_of(w)


def split_side(w, r, problem, config) -> jax.Array:
    """`(N,)` bool: the demonstrations on the positive side of the principal direction of the
    log-likelihood gradients at `w`, weighted by the responsibilities `r (N,)` (the top
    eigenvector of the cluster's centred empirical Fisher information)."""

    return split_by_gradients(jax.jacfwd(demo_log_likelihood(problem, config.temperature))(w),
                              r)


def split_by_gradients(g, r) -> jax.Array:
    """`split_side` from the gradients `g (N, D)` at the cluster's weights."""
    g = g - (r @ g / jnp.maximum(r.sum(), 1e-12))[None, :]
    _, vecs = jnp.linalg.eigh(jnp.einsum("n,nd,ne->de", r, g, g))
    return (g @ vecs[:, -1]) > 0


def reassign_test(key, clustering: Clustering, problem, config) -> tuple[Clustering, MoveInfo]:
    """Move one side of a cluster's split to another cluster; keep the best iff the evidence
    rises (a split-and-merge in one move).

    It leaves partitions where a cluster holds one behaviour plus part of another whose rest
    is a cluster of its own: splitting alone costs an extra cluster's Occam factor and merging
    alone loses likelihood, so neither single move is accepted, and each of those
    demonstrations, fitted where it is, has no reason to move on its own. Each of
    `merge_candidates` proposals draws k proportional to mass, j uniform among the other
    clusters and one side of k's split (`split_side`); k and j are refitted by L-BFGS on their
    new responsibilities, one proposal after another (`lax.map`).

    Returns:
        `(Clustering, MoveInfo)`: the clustering kept (the given one if no candidate's
        evidence beats it) and whether it moved.
    """
    weights, mass, alive, loglik, resp = clustering[:5]
    k_first, k_second, k_side = jax.random.split(key, 3)
    slots = jnp.arange(weights.shape[0])
    num = config.merge_candidates
    grads = demo_gradients(problem, weights, config.temperature, alive)
    curvature = occam_curvature(problem, config, weights, resp, alive, grads)
    score, _ = log_evidence(weights, mass, alive, loglik, curvature, config, problem.demo_mask)
    first = jax.random.categorical(
        k_first, jnp.where(alive, jnp.log(jnp.maximum(mass, 1e-30)), -jnp.inf), shape=(num,))
    others = alive[None, :] & (slots[None, :] != first[:, None])
    second = jax.random.categorical(k_second, jnp.where(others, 0.0, -jnp.inf), axis=1)
    flip = jax.random.bernoulli(k_side, 0.5, (num,))

    ll_of = demo_log_likelihood(problem, config.temperature)
    fisher = config.occam == "fisher"

    def refit(args):  # the refitted cluster's gradients (Fisher) or curvature (Hessian)
        w0, r = args
        w = refit_one(w0, r, problem, config)
        return w, ll_of(w), (jax.jacfwd(ll_of)(w) if fisher
                             else cluster_hessian(problem, w, r, config.temperature))

    def propose(k, j, f):
        side = split_by_gradients(grads[k], resp[:, k]) ^ f
        r_k = jnp.where(side, 0.0, resp[:, k])
        r_j = resp[:, j] + jnp.where(side, resp[:, k], 0.0)
        # Both refits through one lax.map: one compiled L-BFGS instead of two.
        (w_k, w_j), (l_k, l_j), x = jax.lax.map(
            refit, (jnp.stack([weights[k], weights[j]]), jnp.stack([r_k, r_j])))
        w2 = weights.at[k].set(w_k).at[j].set(w_j)
        l2 = loglik.at[:, k].set(l_k).at[:, j].set(l_j)
        r2, m2 = refresh(l2, mass.at[k].set(r_k.sum()).at[j].set(r_j.sum()), alive,
                         problem.demo_mask)
        c2 = (occam_curvature(problem, config, w2, r2, alive,
                              grads.at[k].set(x[0]).at[j].set(x[1])) if fisher
              else curvature.at[k].set(x[0]).at[j].set(x[1]))
        s2, ll2 = log_evidence(w2, m2, alive, l2, c2, config, problem.demo_mask)
        return Clustering(w2, m2, alive, l2, r2, ll2, s2)

    current = clustering._replace(score=score)
    num_slots = weights.shape[0]
    fresh = first_occurrences((first * num_slots + second) * 2 + flip)
    candidates = propose_each(propose, current, (first, second, flip), fresh)
    return accept(candidates, current)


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


def merge_test(key, clustering: Clustering, problem, config) -> tuple[Clustering, MoveInfo]:
    """Propose `merge_candidates` pair merges at once; keep the best iff the evidence rises.

    The candidate pairs are drawn without replacement with log-weights `cross_fit`
    (`merge_pairs`): pairs whose rewards explain each other's demonstrations come first, pairs
    that share nothing next, conflicting pairs last. (Drawn blindly, k proportional to
    1 / mass and j uniform, the test kept the first merge that raised the evidence, and on
    large worlds, where most pairs of clusters share no features and any such merge gains
    the CRP's rich-get-richer term, that was often a merge of two behaviours.) The smaller
    cluster k of a pair goes; j takes k's
    responsibilities, starts at the mass-weighted mean of both rewards and is refitted by
    `merge_steps` L-BFGS iterations (a merged reward can lie far from both parts); the
    candidates are refitted one after another (`lax.map`). The best merge is kept iff the
    Laplace log evidence (`log_evidence`) of the merged clustering beats the current one.

    Returns:
        `(Clustering, MoveInfo)`: the clustering kept (slot k inactive after a merge) and
        whether a merge was accepted.
    """
    weights, mass, alive, loglik, resp = clustering[:5]
    slots = jnp.arange(weights.shape[0])
    fisher = config.occam == "fisher"  # the Hessian needs no per-demonstration gradients
    grads = demo_gradients(problem, weights, config.temperature, alive) if fisher else None
    curvature = occam_curvature(problem, config, weights, resp, alive, grads)
    score, _ = log_evidence(weights, mass, alive, loglik, curvature, config, problem.demo_mask)
    # The first key of split(key) (the stream the held-out results were measured with).
    first, second = merge_pairs(jax.random.split(key)[0], loglik, resp, mass, alive,
                                config.merge_candidates)

    ll_of = demo_log_likelihood(problem, config.temperature)

    def propose(k, j):
        w0 = (mass[j] * weights[j] + mass[k] * weights[k]) / jnp.maximum(mass[j] + mass[k],
                                                                          1e-12)
        joined = resp[:, j] + resp[:, k]
        w = refit_one(w0, joined, problem, config)
        keep = alive & (slots != k)
        w2, l2 = weights.at[j].set(w), loglik.at[:, j].set(ll_of(w))
        r2, m2 = refresh(l2, mass.at[j].add(mass[k]).at[k].set(0.0), keep, problem.demo_mask)
        c2 = (occam_curvature(problem, config, w2, r2, keep,
                              grads.at[j].set(jax.jacfwd(ll_of)(w))) if fisher
              else curvature.at[j].set(cluster_hessian(problem, w, joined,
                                                       config.temperature)))
        s2, ll2 = log_evidence(w2, m2, keep, l2, c2, config, problem.demo_mask)
        return Clustering(w2, m2, keep, l2, r2, ll2, s2)

    current = clustering._replace(score=score)
    # Merging k into j and j into k is one clustering: the same refit (the start and the
    # responsibilities are symmetric sums), only the slot that keeps it differs.
    fresh = first_occurrences(jnp.minimum(first, second) * weights.shape[0]
                              + jnp.maximum(first, second))
    candidates = propose_each(propose, current, (first, second), fresh)
    return accept(candidates, current)


def polish(state, problem, config):
    """Refit every active cluster of an `EMState` by L-BFGS on its responsibilities, then
    one E-step; the state's mass, log-likelihood and score are refreshed."""
    mask = problem.demo_mask
    loglik = cluster_loglik(problem, state.weights, config.temperature)
    resp, _ = refresh(loglik, state.mass, state.active, mask)
    def refit(args):  # active slots only (a real branch, as in `demo_gradients`)
        w, r, on = args
        return jax.lax.cond(on, lambda w: refit_one(w, r, problem, config), lambda w: w, w)

    weights = jax.lax.map(refit, (state.weights, resp.T, state.active))
    fitted = resp  # the Hessian is taken where the rewards were fitted (see `_laplace`)
    loglik = cluster_loglik(problem, weights, config.temperature)
    resp, mass = refresh(loglik, state.mass, state.active, mask)
    mass = jnp.where(state.active, mass, 0.0)
    if config.nonparametric:
        if config.occam == "fisher":
            grads = demo_gradients(problem, weights, config.temperature, state.active)
            curvature = occam_curvature(problem, config, weights, resp, state.active, grads)
        else:
            curvature = occam_curvature(problem, config, weights, fitted, state.active)
        score, ll = log_evidence(weights, mass, state.active, loglik, curvature, config, mask)
    else:
        ll = total_log_likelihood(mask, log_mixing(mass, state.active), loglik)
        prior = log_gaussian_prior(weights, config.prior_mean, config.prior_scale)
        score = ll + jnp.sum(jnp.where(state.active, prior, 0.0))
    return state._replace(weights=weights, mass=mass, log_likelihood=ll, score=score)
