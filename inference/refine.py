"""Greedy local search over partitions under EM's own objective, from a fit's answer.

EM's moves (a CRP E-step, merges of pairs, one side of a split moved to another cluster) can
stop where a larger rearrangement would raise the Laplace evidence. `refine_partition`
starts from a partition (e.g. `fit_em`'s assignments) and, round after round, scores every
partition one *dissolve* or one *move* away with `partition_evidence`, keeping the best while
the evidence rises:

- dissolve cluster k: each of its demonstrations joins the other cluster that explains it
  best (log mixing proportion + log-likelihood);
- move (k, j, m): the m members of cluster k that cluster j explains best relative to k
  (largest `ll_nj - ll_nk`) join j, for every ordered pair and every m below k's size;
- merge (k, j), with `merge=True`: clusters k and j joined.

A round has about `(G - 1) N + G` candidates (G groups; `G (G - 1) / 2` more with merges).
Scored exhaustively (`shortlist=None`) each costs a `partition_evidence` (every group refitted
from the prior mean, then a polish), one compiled program for all, one after another: side by
side under `vmap` they were 3-5x slower (the refits' L-BFGS line searches are while loops,
which batch poorly). With `shortlist=B` the moves are first *screened*: only the two groups a
move changes are refitted, warm-started from the current rewards for `screen_steps` L-BFGS
iterations, and the move is ranked by the change of the hard partition's log posterior
(refitted groups' log-likelihood and log prior, and the Ewens term); the B best moves and every
dissolve (at most G, and they change the number of groups, whose Occam factors the screen
leaves out) are then scored in full. The screen only ranks: what is accepted is always a full
score.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, TabularMDP
from bcirl.models.mixture import cluster_log_likelihoods, log_gaussian_prior

from ._clustering import check_counts
from ._em_moves import demo_log_likelihood
from ._em_refits import refit_where
from ._em_step import EMConfig
from .base import make_problem
from .evidence import partition_evidence

__all__ = ["Refinement", "refine_partition", "dissolves", "merges", "moves", "canonical",
           "distinct"]


class Refinement(NamedTuple):
    """What `refine_partition` found.

    Attributes:
        assignments: `(N,)` the final partition (groups numbered from 0).
        score: its Laplace log evidence (that of the scored clustering, see
            `partition_evidence`).
        start_score: the evidence of the given partition.
        steps: one dict per accepted round: `kind` ("dissolve", "move" or "merge"), `which`
            (the cluster, `(k, j, m)`, or the pair `(k, j)`), `score`, `num_clusters`,
            `candidates` (scored in full that round).
        weights: `(K, D)` the rewards of the clustering `score` is of, slots numbered as
            `partition_evidence` numbered the groups of the partition it scored last (unused
            slots hold the prior mean). `assignments` is renumbered from 0, so where the
            polish emptied a group its ids no longer index these rows: select by `mass > 0`.
        mass: `(K,)` its soft assignment mass per slot (0 for unused ones).
    """

    assignments: np.ndarray
    score: float
    start_score: float
    steps: list
    weights: np.ndarray
    mass: np.ndarray


def dissolves(labels: np.ndarray, loglik: np.ndarray, log_mix: np.ndarray):
    """Each group of `labels (N,)` (ids `0..G-1`) handed to the best other group by
    `log_mix (G,) + loglik (N, G)`: yields `((k,), labels)`."""
    groups = loglik.shape[1]
    for k in range(groups):
        others = np.array([j for j in range(groups) if j != k])
        if others.size == 0:
            return
        new = labels.copy()
        members = labels == k
        new[members] = others[np.argmax((log_mix[others] + loglik[:, others])[members], 1)]
        yield (k,), new


def merges(labels: np.ndarray):
    """Every pair of groups of `labels (N,)` joined (the larger id into the smaller):
    yields `((k, j), labels)` for `k < j`."""
    groups = int(labels.max()) + 1
    for k in range(groups):
        for j in range(k + 1, groups):
            new = labels.copy()
            new[labels == j] = k
            yield (k, j), new


def canonical(labels: np.ndarray) -> tuple:
    """`labels (N,)` renumbered by first appearance: equal for two labellings exactly when
    they are the same partition."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(first.size, int)
    rank[np.argsort(first)] = np.arange(first.size)
    return tuple(rank[inverse].tolist())


def distinct(candidates: list) -> list:
    """`candidates` (`(kind, which, labels)`) without the later ones of any partition listed
    twice (a dissolve whose members all join one cluster is that pair's merge)."""
    seen, kept = set(), []
    for candidate in candidates:
        key = canonical(candidate[2])
        if key not in seen:
            seen.add(key)
            kept.append(candidate)
    return kept


def moves(labels: np.ndarray, loglik: np.ndarray):
    """The top-m members of group k by `ll_nj - ll_nk` moved to j, for every ordered pair and
    `1 <= m < |k|`: yields `((k, j, m), labels)`."""
    groups = loglik.shape[1]
    for k in range(groups):
        members = np.flatnonzero(labels == k)
        for j in range(groups):
            if j == k:
                continue
            order = members[np.argsort(-(loglik[members, j] - loglik[members, k]))]
            for m in range(1, len(members)):
                new = labels.copy()
                new[order[:m]] = j
                yield (k, j, m), new


@functools.partial(jax.jit, static_argnames=("config",))
def _group_objectives(problem, labels, starts, changed, *, config: EMConfig):
    """`(K,)` each changed group's hard-partition log posterior `max_w sum_{n in g} ll_n(w) +
    log prior(w)`, the max approximated by `config.merge_steps` L-BFGS iterations from
    `starts (K, D)`; 0 for unchanged slots (a real branch: a move changes two of them).
    `labels (N_b,)` ints in `[0, K)`, padding rows masked by `demo_mask`."""
    resp = jax.nn.one_hot(labels, starts.shape[0], dtype=starts.dtype)
    resp = resp * problem.demo_mask[:, None]
    ll_of = demo_log_likelihood(problem, config.temperature, config.lapse)
    weights = refit_where(starts, resp, changed, problem, config)

    def one(args):
        w, r, on = args
        return jax.lax.cond(on, lambda: jnp.sum(r * ll_of(w)) + log_gaussian_prior(
            w, config.prior_mean, config.prior_scale), lambda: jnp.zeros((), starts.dtype))

    return jax.lax.map(one, (weights, resp.T, changed))


def screen_moves(problem, labels, weights, candidates, *, config: EMConfig, keep: int):
    """The `keep` best of `candidates` (`[((k, j, m), labels)]` from `moves`), ranked by the
    change of the hard partition's log posterior when only groups k and j are refitted,
    warm-started from `weights (K, D)` (the current clustering's rewards, slot = group id);
    the Ewens term `sum_g lgamma(n_g)` changes with the two groups' sizes. Approximate (a few
    L-BFGS steps, no Occam factors): it ranks, it does not score."""
    n = labels.shape[0]
    pad = problem.demo_mask.shape[0]
    slots = weights.shape[0]

    def padded(row):
        out = np.zeros(pad, np.int32)
        out[:n] = row
        return jax.device_put(out)

    groups = int(labels.max()) + 1
    weights = jax.device_put(weights)  # once, not per candidate
    base = np.asarray(_group_objectives(problem, padded(labels), weights,
                                        jnp.arange(slots) < groups, config=config))
    sizes = np.bincount(labels, minlength=slots)
    pending = []
    for (k, j, _), row in candidates:
        changed = np.zeros(slots, bool)
        changed[[k, j]] = True
        pending.append(_group_objectives(problem, padded(row), weights, changed, config=config))
    gains = []
    for ((k, j, m), _), objective in zip(candidates, pending, strict=True):
        objective = np.asarray(objective)
        ewens = (math.lgamma(sizes[k] - m) + math.lgamma(sizes[j] + m)
                 - math.lgamma(sizes[k]) - math.lgamma(sizes[j]))
        gains.append(objective[k] + objective[j] - base[k] - base[j] + ewens)
    order = np.argsort(-np.asarray(gains), kind="stable")[:keep]
    return [candidates[i] for i in sorted(order)]


def refine_partition(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    labels,
    *,
    rounds: int = 3,
    alpha: float = 1.0,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    lapse: float = 0.0,
    merge_steps: int = 20,
    max_clusters: int = 10,
    allow_impossible: bool = False,
    shortlist: int | None = None,
    screen_steps: int = 5,
    merge: bool = False,
    occam: str = "fisher",
    refit: str = "optax",
) -> Refinement:
    """Greedy dissolve, move (and merge) search from `labels (N,)` under EM's Laplace evidence.

    A heuristic: each round keeps the single best-scoring neighbour, so it finds a local optimum
    of these moves, not the best partition. Pass the fit's hyperparameters (as for
    `partition_evidence`, `lapse` and `allow_impossible` included); `rounds` caps the rounds
    (each costs about `(G - 1) N + G` evaluations of `partition_evidence`, or `G + B` with a
    shortlist of B, plus the merges). `shortlist=B` screens the moves and scores only the B best
    of them in full, beside every dissolve (see the module docstring; `screen_steps` L-BFGS
    iterations per screened refit); `None` scores every candidate in full. `merge=True` adds
    every pair of groups joined to the candidates (scored in full: `G (G - 1) / 2` of them, less
    those that repeat a dissolve). `occam` is the curvature of the Occam factors and `refit` the
    refits' optimiser (as in `fit_em`; the screen has no Occam factors).

    Returns:
        `Refinement`.

    Raises:
        InputError: as `partition_evidence`, `rounds` not an integer >= 0, or `shortlist`,
            `screen_steps` not integers >= 1.
    """
    check_counts(minimum=0, rounds=rounds)
    check_counts(screen_steps=screen_steps)
    if shortlist is not None:
        check_counts(shortlist=shortlist)
    kw = dict(alpha=alpha, prior_mean=prior_mean, prior_scale=prior_scale,
              temperature=temperature, lapse=lapse, merge_steps=merge_steps,
              max_clusters=max_clusters,
              allow_impossible=allow_impossible, occam=occam, refit=refit)
    start = partition_evidence(mdp, features, demos, labels, **kw)
    # The fit's padded demonstrations and all K slots, so the log-likelihood matrix below is
    # one program for every round and every data set of the bucket (sliced in NumPy).
    problem = make_problem(mdp, features, demos, allow_impossible=allow_impossible)
    padded = problem.demos
    screen = EMConfig(alpha=float(alpha), prior_mean=float(prior_mean),
                      prior_scale=float(prior_scale), temperature=float(temperature),
                      lapse=float(lapse), merge_steps=int(screen_steps),
                      num_slots=start.weights.shape[0], refit=refit)
    n = demos.num_demos
    current = np.unique(start.assignments, return_inverse=True)[1]
    best, steps, weights, mass = start.score, [], start.weights, start.mass
    # The partition scored last, renumbered as `partition_evidence` numbers it, and its
    # clustering: where the polish moved nobody, `current` is that partition and its score
    # is reused instead of computed again.
    last_ids = np.unique(np.asarray(labels), return_inverse=True)[1]
    last_weights, last_mass = start.weights, start.mass
    for _ in range(int(rounds)):
        if not np.array_equal(current, last_ids):
            scored = partition_evidence(mdp, features, demos, current, **kw)
            last_weights, last_mass = scored.weights, scored.mass
        groups = int(current.max()) + 1
        loglik = np.asarray(cluster_log_likelihoods(mdp, features, padded, last_weights,
                                                    temperature=temperature,
                                                    lapse=lapse))[:n, :groups]
        log_mix = np.log(np.maximum(last_mass[:groups], 1e-30) / demos.num_demos)
        candidates = [("dissolve", w, p) for w, p in dissolves(current, loglik, log_mix)]
        if merge:  # a merge can repeat a dissolve: each partition is scored once
            candidates = distinct(candidates + [("merge", w, p) for w, p in merges(current)])
        moved = list(moves(current, loglik))
        if shortlist is not None and len(moved) > shortlist:
            moved = screen_moves(problem, current, last_weights, moved, config=screen,
                                 keep=int(shortlist))
        candidates += [("move", w, p) for w, p in moved]
        if not candidates:
            break
        out = partition_evidence(mdp, features, demos, np.stack([p for *_, p in candidates]),
                                 **kw)
        i = int(np.argmax(np.where(np.isfinite(out.score), out.score, -np.inf)))
        if not out.score[i] > best:  # NaN never accepted
            break
        best, weights, mass = float(out.score[i]), out.weights[i], out.mass[i]
        current = np.unique(out.assignments[i], return_inverse=True)[1]
        last_ids = np.unique(candidates[i][2], return_inverse=True)[1]
        last_weights, last_mass = weights, mass
        steps.append({"kind": candidates[i][0], "which": list(candidates[i][1]),
                      "score": best, "num_clusters": int(current.max()) + 1,
                      "candidates": len(candidates)})
    return Refinement(current, best, start.score, steps, weights, mass)
