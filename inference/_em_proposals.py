"""EM's three moves, each in stages around its refits: the CRP's candidate cluster
(`open_jobs`), the merge test and the split-and-merge test (`merge_jobs` / `merge_finish`,
`reassign_jobs` / `reassign_finish`).

A move draws its candidates, hands the rewards they need refitted to `_em_refits.run_refits`
as `RefitJobs`, and scores the candidate clusterings from the refits. `_em_step` runs the
moves of an iteration as phases of one loop whose single `run_refits` serves them all, so
the iteration's program traces the refit (the costliest part to compile) once, not once per
move. `reassign_test` composes the split-and-merge test's stages, for direct use.

A test's finish (and `reassign_test`) returns `(Clustering, MoveInfo)`: it scores
candidate clusterings by the Laplace evidence and keeps the best one iff it beats the current
one, with one `tree.map(where)` over the named state (`accept`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._em_moves import (
    Clustering,
    MoveInfo,
    accept,
    first_occurrences,
    merge_pairs,
    propose_each,
    refresh,
    split_by_gradients,
    split_side,
)
from ._em_refits import RefitJobs, Refits, run_refits
from ._laplace import demo_gradients, log_evidence, occam_curvature

__all__ = ["Scored", "Draws", "num_jobs", "score_current", "open_jobs", "merge_jobs",
           "merge_finish", "reassign_jobs", "reassign_finish", "reassign_test"]


class Scored(NamedTuple):
    """The current clustering as a test sees it.

    Attributes:
        grads: `(K, N, D)` per-demonstration gradients at each active cluster's weights
            (zeros where a move does not read them).
        curvature: `(K, D, D)` each cluster's Occam curvature (`occam_curvature`).
        score: scalar, its Laplace log evidence.
    """

    grads: jax.Array
    curvature: jax.Array
    score: jax.Array


class Draws(NamedTuple):
    """A test's C candidates: clusters `first (C,)` and `second (C,)` (merge: k goes into j;
    split-and-merge: a side of k moves to j), `flip (C,)` bool (which side moves) and
    `fresh (C,)` bool (not a repeat of an earlier candidate)."""

    first: jax.Array
    second: jax.Array
    flip: jax.Array
    fresh: jax.Array


def num_jobs(config) -> int:
    """R, the refit jobs of the largest move: two per split-and-merge candidate."""
    return 2 * config.merge_candidates


def score_current(clustering: Clustering, problem, config, need_grads) -> Scored:
    """`Scored` for `clustering`; the gradients only if `need_grads` (a Python or an
    unbatched traced bool: a real branch)."""
    weights, mass, alive, loglik, resp = clustering[:5]
    shape = (weights.shape[0], problem.demo_mask.shape[0], weights.shape[1])

    def gradients():
        return demo_gradients(problem, weights, config.temperature, config.lapse, alive)

    if isinstance(need_grads, bool):
        grads = gradients() if need_grads else jnp.zeros(shape, weights.dtype)
    else:
        grads = jax.lax.cond(need_grads, gradients, lambda: jnp.zeros(shape, weights.dtype))
    curvature = occam_curvature(problem, config, weights, resp, alive, grads)
    score, _ = log_evidence(weights, mass, alive, loglik, curvature, config, problem.demo_mask)
    return Scored(grads, curvature, score)


def _jobs(starts, resps, run, count, config, derive) -> RefitJobs:
    """`RefitJobs` padded to `num_jobs(config)` rows (the padding never runs)."""
    pad = num_jobs(config) - starts.shape[0]
    return RefitJobs(jnp.pad(starts, ((0, pad), (0, 0))), jnp.pad(resps, ((0, pad), (0, 0))),
                     jnp.pad(run, (0, pad)), jnp.asarray(count, jnp.int32),
                     jnp.asarray(derive))


def open_jobs(key, weights, mass, active, resp, problem, config, proposing=True) -> RefitJobs:
    """The CRP's candidate cluster (the auxiliary parameter of Neal's algorithm 8, drawn from
    the data rather than from the base measure): one refit job.

    A cluster k is drawn with probability proportional to its mass and split along the
    principal direction of its demonstrations' log-likelihood gradients at `w_k` (the top
    eigenvector of its empirical Fisher information, `split_side`): the candidate is the MAP
    reward, refitted from `w_k`, of the responsibility mass on the positive side. A cluster
    that mixes two behaviours splits along the direction that tells them apart.

    Args:
        key: PRNG key.
        weights: `(K, D)`; mass, active: `(K,)`; resp: `(N, K)` current responsibilities.
        proposing: whether to propose at all (an unbatched bool; False: no job runs).
    """
    k = jax.random.categorical(key, jnp.where(active, jnp.log(jnp.maximum(mass, 1e-30)),
                                              -jnp.inf))
    r = resp[:, k]
    side = jax.lax.cond(proposing, lambda: split_side(weights[k], r, problem, config),
                        lambda: jnp.zeros(r.shape, bool))
    return _jobs(weights[k][None], jnp.where(side, r, 0.0)[None], jnp.ones(1, bool),
                 jnp.where(proposing, 1, 0), config, derive=False)


def merge_jobs(key, clustering: Clustering, problem, config) -> tuple[RefitJobs, Draws]:
    """The merge test's candidates and their refits.

    `merge_candidates` pairs are drawn without replacement with log-weights `cross_fit`
    (`merge_pairs`): pairs whose rewards explain each other's demonstrations come first, pairs
    that share nothing next, conflicting pairs last. (Drawn blindly, k proportional to
    1 / mass and j uniform, the test kept the first merge that raised the evidence, and on
    large worlds, where most pairs of clusters share no features and any such merge gains
    the CRP's rich-get-richer term, that was often a merge of two behaviours.) The smaller
    cluster k of a pair goes; j takes k's responsibilities and starts at the mass-weighted
    mean of both rewards (a merged reward can lie far from both parts)."""
    weights, mass, alive, loglik, resp = clustering[:5]
    # The first key of split(key) (the stream the held-out results were measured with).
    first, second = merge_pairs(jax.random.split(key)[0], loglik, resp, mass, alive,
                                config.merge_candidates)
    # Merging k into j and j into k is one clustering: the same refit (the start and the
    # responsibilities are symmetric sums), only the slot that keeps it differs.
    fresh = first_occurrences(jnp.minimum(first, second) * weights.shape[0]
                              + jnp.maximum(first, second))
    total = jnp.maximum(mass[second] + mass[first], 1e-12)
    starts = (mass[second][:, None] * weights[second] + mass[first][:, None] * weights[first]
              ) / total[:, None]
    joined = (resp[:, second] + resp[:, first]).T
    return (_jobs(starts, joined, fresh, first.shape[0], config, derive=True),
            Draws(first.astype(jnp.int32), second.astype(jnp.int32),
                  jnp.zeros(first.shape, bool), fresh))


def merge_finish(clustering: Clustering, scored: Scored, draws: Draws, jobs: RefitJobs,
                 refits: Refits, problem, config) -> tuple[Clustering, MoveInfo]:
    """Keep the best merge iff its Laplace log evidence beats the current clustering's."""
    weights, mass, alive, loglik, resp = clustering[:5]
    slots = jnp.arange(weights.shape[0])
    fisher = config.occam == "fisher"
    num = draws.first.shape[0]

    def propose(k, j, w, ll, x):
        keep = alive & (slots != k)
        w2, l2 = weights.at[j].set(w), loglik.at[:, j].set(ll)
        r2, m2 = refresh(l2, mass.at[j].add(mass[k]).at[k].set(0.0), keep, problem.demo_mask)
        c2 = (occam_curvature(problem, config, w2, r2, keep, scored.grads.at[j].set(x))
              if fisher else scored.curvature.at[j].set(x))
        s2, ll2 = log_evidence(w2, m2, keep, l2, c2, config, problem.demo_mask)
        return Clustering(w2, m2, keep, l2, r2, ll2, s2)

    current = clustering._replace(score=scored.score)
    candidates = propose_each(propose, current, (
        draws.first, draws.second, refits.weights[:num], refits.loglik[:num],
        refits.curvature_input[:num]), draws.fresh)
    return accept(candidates, current)


def reassign_jobs(key, clustering: Clustering, scored: Scored, problem,
                  config) -> tuple[RefitJobs, Draws]:
    """The split-and-merge test's candidates and their refits (two per candidate).

    It leaves partitions where a cluster holds one behaviour plus part of another whose rest
    is a cluster of its own: splitting alone costs an extra cluster's Occam factor and merging
    alone loses likelihood, so neither single move is accepted, and each of those
    demonstrations, fitted where it is, has no reason to move on its own. Each of
    `merge_candidates` proposals draws k proportional to mass, j uniform among the other
    clusters and one side of k's split (`split_by_gradients`); k and j are refitted on their
    new responsibilities."""
    weights, mass, alive, loglik, resp = clustering[:5]
    k_first, k_second, k_side = jax.random.split(key, 3)
    slots = jnp.arange(weights.shape[0])
    num = config.merge_candidates
    first = jax.random.categorical(
        k_first, jnp.where(alive, jnp.log(jnp.maximum(mass, 1e-30)), -jnp.inf), shape=(num,))
    others = alive[None, :] & (slots[None, :] != first[:, None])
    second = jax.random.categorical(k_second, jnp.where(others, 0.0, -jnp.inf), axis=1)
    # int32 as merge_pairs' and the idle phases' draws (categorical gives int64 under x64).
    first, second = first.astype(jnp.int32), second.astype(jnp.int32)
    flip = jax.random.bernoulli(k_side, 0.5, (num,))
    fresh = first_occurrences((first * weights.shape[0] + second) * 2 + flip)

    def sides(args):  # one candidate at a time; repeats skipped (a real branch unbatched)
        k, f, new = args
        return jax.lax.cond(new, lambda: split_by_gradients(scored.grads[k], resp[:, k]) ^ f,
                            lambda: jnp.zeros(resp.shape[0], bool))

    side = jax.lax.map(sides, (first, flip, fresh))                     # (C, N)
    r_k = jnp.where(side, 0.0, resp[:, first].T)
    r_j = resp[:, second].T + jnp.where(side, resp[:, first].T, 0.0)
    # Jobs 2c and 2c + 1 are candidate c's clusters k and j.
    starts = jnp.stack([weights[first], weights[second]], axis=1).reshape(2 * num, -1)
    resps = jnp.stack([r_k, r_j], axis=1).reshape(2 * num, -1)
    return (_jobs(starts, resps, jnp.repeat(fresh, 2), 2 * num, config, derive=True),
            Draws(first, second, flip, fresh))


def reassign_finish(clustering: Clustering, scored: Scored, draws: Draws, jobs: RefitJobs,
                    refits: Refits, problem, config) -> tuple[Clustering, MoveInfo]:
    """Keep the best split-and-merge iff its Laplace log evidence beats the current one."""
    weights, mass, alive, loglik, _ = clustering[:5]
    fisher = config.occam == "fisher"
    num = draws.first.shape[0]

    def pairs(leaf):  # (2C, ...) -> (C, 2, ...)
        return leaf[:2 * num].reshape(num, 2, *leaf.shape[1:])

    def propose(k, j, r, w, ll, x):
        w2 = weights.at[k].set(w[0]).at[j].set(w[1])
        l2 = loglik.at[:, k].set(ll[0]).at[:, j].set(ll[1])
        r2, m2 = refresh(l2, mass.at[k].set(r[0].sum()).at[j].set(r[1].sum()), alive,
                         problem.demo_mask)
        c2 = (occam_curvature(problem, config, w2, r2, alive,
                              scored.grads.at[k].set(x[0]).at[j].set(x[1])) if fisher
              else scored.curvature.at[k].set(x[0]).at[j].set(x[1]))
        s2, ll2 = log_evidence(w2, m2, alive, l2, c2, config, problem.demo_mask)
        return Clustering(w2, m2, alive, l2, r2, ll2, s2)

    current = clustering._replace(score=scored.score)
    candidates = propose_each(propose, current, (
        draws.first, draws.second, pairs(jobs.resps), pairs(refits.weights),
        pairs(refits.loglik), pairs(refits.curvature_input)), draws.fresh)
    return accept(candidates, current)


def reassign_test(key, clustering: Clustering, problem, config) -> tuple[Clustering, MoveInfo]:
    """Move one side of a cluster's split to another cluster (`reassign_jobs`); keep the best
    iff the evidence rises (`reassign_finish`): a split-and-merge in one move. Returns the
    clustering kept (the given one if no candidate's evidence beats it) and whether it
    moved."""
    scored = score_current(clustering, problem, config, True)
    jobs, draws = reassign_jobs(key, clustering, scored, problem, config)
    return reassign_finish(clustering, scored, draws, jobs, run_refits(jobs, problem, config),
                           problem, config)
