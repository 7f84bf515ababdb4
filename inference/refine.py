"""Greedy local search over partitions under EM's own objective, from a fit's answer.

EM's moves (a CRP E-step, merges of pairs, one side of a split moved to another cluster) can
stop where a larger rearrangement would raise the Laplace evidence. `refine_partition`
starts from a partition (e.g. `fit_em`'s assignments) and, round after round, scores every
partition one *dissolve* or one *move* away with `partition_evidence`, keeping the best while
the evidence rises:

- dissolve cluster k: each of its demonstrations joins the other cluster that explains it
  best (log mixing proportion + log-likelihood);
- move (k, j, m): the m members of cluster k that cluster j explains best relative to k
  (largest `ll_nj - ll_nk`) join j, for every ordered pair and every m below k's size.

A round scores about `(G - 1) N + G` partitions (G groups), one compiled program for all, one
after another: side by side under `vmap` they were 3-5x slower (the refits' L-BFGS line
searches are while loops, which batch poorly).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bcirl.models import Demonstrations, Features, TabularMDP
from bcirl.models.mixture import cluster_log_likelihoods

from ._clustering import check_counts
from .base import make_problem
from .evidence import partition_evidence

__all__ = ["Refinement", "refine_partition", "dissolves", "moves"]


class Refinement(NamedTuple):
    """What `refine_partition` found.

    Attributes:
        assignments: `(N,)` the final partition (groups numbered from 0).
        score: its Laplace log evidence (that of the scored clustering, see
            `partition_evidence`).
        start_score: the evidence of the given partition.
        steps: one dict per accepted round: `kind` ("dissolve" or "move"), `which` (the
            cluster, or `(k, j, m)`), `score`, `num_clusters`, `candidates` (scored that
            round).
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
    merge_steps: int = 20,
    max_clusters: int = 10,
    allow_impossible: bool = False,
) -> Refinement:
    """Greedy dissolve-or-move search from `labels (N,)` under EM's Laplace evidence.

    A heuristic: each round keeps the single best-scoring neighbour, so it finds a local
    optimum of these moves, not the best partition. Pass the fit's hyperparameters (as for
    `partition_evidence`, `allow_impossible` included); `rounds` caps the rounds (each costs
    about `(G - 1) N + G` evaluations of `partition_evidence`).

    Returns:
        `Refinement`.

    Raises:
        InputError: as `partition_evidence`, or `rounds` not an integer >= 0.
    """
    check_counts(minimum=0, rounds=rounds)
    kw = dict(alpha=alpha, prior_mean=prior_mean, prior_scale=prior_scale,
              temperature=temperature, merge_steps=merge_steps, max_clusters=max_clusters,
              allow_impossible=allow_impossible)
    start = partition_evidence(mdp, features, demos, labels, **kw)
    # The fit's padded demonstrations and all K slots, so the log-likelihood matrix below is
    # one program for every round and every data set of the bucket (sliced in NumPy).
    padded = make_problem(mdp, features, demos, allow_impossible=allow_impossible).demos
    n = demos.num_demos
    current = np.unique(start.assignments, return_inverse=True)[1]
    best, steps, weights, mass = start.score, [], start.weights, start.mass
    for _ in range(int(rounds)):
        scored = partition_evidence(mdp, features, demos, current, **kw)
        groups = int(current.max()) + 1
        loglik = np.asarray(cluster_log_likelihoods(mdp, features, padded, scored.weights,
                                                    temperature=temperature))[:n, :groups]
        log_mix = np.log(np.maximum(scored.mass[:groups], 1e-30) / demos.num_demos)
        candidates = [("dissolve", w, p) for w, p in dissolves(current, loglik, log_mix)]
        candidates += [("move", w, p) for w, p in moves(current, loglik)]
        if not candidates:
            break
        out = partition_evidence(mdp, features, demos, np.stack([p for *_, p in candidates]),
                                 **kw)
        i = int(np.argmax(out.score))
        if out.score[i] <= best:
            break
        best, weights, mass = float(out.score[i]), out.weights[i], out.mass[i]
        current = np.unique(out.assignments[i], return_inverse=True)[1]
        steps.append({"kind": candidates[i][0], "which": list(candidates[i][1]),
                      "score": best, "num_clusters": int(current.max()) + 1,
                      "candidates": len(candidates)})
    return Refinement(current, best, start.score, steps, weights, mass)
