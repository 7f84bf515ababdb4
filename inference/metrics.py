"""Clustering and reward-quality metrics: ARI, NMI, Hungarian matching, EVD, log-likelihood.

The clustering scores follow Hubert & Arabie (1985) and Strehl & Ghosh (2002) (NMI with the
arithmetic-mean normaliser, as scikit-learn's default); the expected value difference (EVD,
Choi & Kim 2012) is the loss in true return from acting greedily on a learned reward.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import comb

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models.mixture import cluster_log_likelihoods, mixture_log_likelihood
from bcirl.models.planning import value_iteration
from bcirl.models.visitation import expected_return

__all__ = [
    "contingency_table",
    "adjusted_rand_index",
    "normalized_mutual_info",
    "match_clusters",
    "expected_value_difference",
    "evd_per_cluster",
    "demos_log_likelihood",
]


def _labels(name: str, labels) -> np.ndarray:
    arr = np.asarray(labels)
    if arr.ndim != 1 or arr.size == 0:
        raise InputError(f"{name} must be a non-empty 1-D array of cluster labels, "
                         f"got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            raise InputError(f"{name} must hold integer cluster labels")
    return np.unique(arr, return_inverse=True)[1]


def contingency_table(labels_true, labels_pred) -> np.ndarray:
    """`(C, K)` counts of demonstrations with true label c and predicted label k.

    Labels are any integers; they are mapped to 0..C-1 and 0..K-1 in sorted order.
    """
    a, b = _labels("labels_true", labels_true), _labels("labels_pred", labels_pred)
    if a.shape != b.shape:
        raise InputError(f"labels_true {a.shape} and labels_pred {b.shape} differ in length")
    table = np.zeros((a.max() + 1, b.max() + 1), dtype=np.int64)
    np.add.at(table, (a, b), 1)
    return table


def adjusted_rand_index(labels_true, labels_pred) -> float:
    """Adjusted Rand index: 1 for identical partitions (up to relabelling), ~0 for chance."""
    table = contingency_table(labels_true, labels_pred)
    n = int(table.sum())
    pairs = comb(table, 2).sum()
    rows, cols = comb(table.sum(axis=1), 2).sum(), comb(table.sum(axis=0), 2).sum()
    total = comb(n, 2)
    if total == 0:
        return 1.0
    expected = rows * cols / total
    maximum = 0.5 * (rows + cols)
    if maximum == expected:  # both partitions trivial (all-in-one or all singletons)
        return 1.0
    return float((pairs - expected) / (maximum - expected))


def normalized_mutual_info(labels_true, labels_pred) -> float:
    """Mutual information over the mean of the two label entropies (1 = identical)."""
    table = contingency_table(labels_true, labels_pred).astype(float)
    p = table / table.sum()
    pa, pb = p.sum(axis=1), p.sum(axis=0)
    nz = p > 0
    mi = float(np.sum(p[nz] * np.log(p[nz] / np.outer(pa, pb)[nz])))
    ha = -float(np.sum(pa[pa > 0] * np.log(pa[pa > 0])))
    hb = -float(np.sum(pb[pb > 0] * np.log(pb[pb > 0])))
    if ha == 0.0 and hb == 0.0:
        return 1.0
    return max(0.0, mi / (0.5 * (ha + hb)))


def match_clusters(labels_true, labels_pred) -> dict[int, int]:
    """Hungarian matching of true to predicted clusters, maximising shared demonstrations.

    Returns:
        `{true label: predicted label}` for the matched pairs (min(C, K) of them), in the
        original label values.
    """
    true_values, pred_values = np.unique(labels_true), np.unique(labels_pred)
    table = contingency_table(labels_true, labels_pred)
    rows, cols = linear_sum_assignment(-table)
    return {int(true_values[r]): int(pred_values[c]) for r, c in zip(rows, cols, strict=True)}


def expected_value_difference(mdp: TabularMDP, true_reward, learned_reward) -> float:
    """EVD: optimal expected return under `true_reward` minus the true expected return of
    the greedy (optimal) policy for `learned_reward`, from `mdp.initial`.

    Args:
        true_reward, learned_reward: `(S,)` or `(S, A)`.

    Returns:
        A non-negative float (0 when the learned reward induces an optimal policy).
    """
    true_reward = np.asarray(true_reward, float)
    learned = value_iteration(mdp, np.asarray(learned_reward, float))
    best = value_iteration(mdp, true_reward)
    value_best = float(expected_return(mdp, true_reward, best.policy))
    value_learned = float(expected_return(mdp, true_reward, learned.policy))
    return max(0.0, value_best - value_learned)


def evd_per_cluster(mdp: TabularMDP, features: Features, true_rewards, weights,
                    labels_true, labels_pred) -> np.ndarray:
    """EVD of each true behaviour against the learned cluster matched to it.

    True behaviour c is matched to a learned cluster by `match_clusters`; a behaviour left
    unmatched (fewer learned clusters than behaviours) is compared with the learned cluster
    that holds most of its demonstrations.

    Args:
        true_rewards: `(C, S)` or `(C, S, A)`, row c for true label c (labels 0..C-1).
        weights: `(K, D)` learned weights, row k for predicted label k.
        labels_true, labels_pred: `(N,)` integer labels.

    Returns:
        `(C,)` EVD per true behaviour.
    """
    true_rewards = np.asarray(true_rewards, float)
    weights = np.asarray(weights, float)
    labels_true, labels_pred = np.asarray(labels_true), np.asarray(labels_pred)
    if labels_pred.max(initial=0) >= weights.shape[0] or labels_pred.min(initial=0) < 0:
        raise InputError(f"labels_pred must index the {weights.shape[0]} rows of weights")
    matched = match_clusters(labels_true, labels_pred)
    out = np.zeros(true_rewards.shape[0])
    for c in range(true_rewards.shape[0]):
        if c in matched:
            k = matched[c]
        else:
            mine = labels_pred[labels_true == c]
            k = int(np.bincount(mine).argmax()) if mine.size else 0
        learned = np.asarray(features.reward(weights[k]))
        out[c] = expected_value_difference(mdp, true_rewards[c], learned)
    return out


def demos_log_likelihood(mdp: TabularMDP, features: Features, demos: Demonstrations, weights,
                         mixing, *, temperature: float = 1.0,
                         lapse: float = 0.0) -> np.ndarray:
    """`(N,)` log-likelihood of each demonstration under a mixture (assignments summed out).

    Args:
        weights: `(K, D)`; mixing: `(K,)` probabilities (normalised here).
        temperature, lapse: the demonstrator model (`log_likelihood`).
    """
    weights = np.atleast_2d(np.asarray(weights, float))
    mixing = np.asarray(mixing, float).reshape(-1)
    if mixing.shape != (weights.shape[0],) or np.any(mixing < 0) or mixing.sum() <= 0:
        raise InputError(f"mixing must hold {weights.shape[0]} non-negative probabilities")
    demos.check_mdp(mdp)
    ll = cluster_log_likelihoods(mdp, features, demos, weights, temperature=temperature,
                                 lapse=lapse)
    return np.asarray(mixture_log_likelihood(np.log(mixing / mixing.sum()), ll))
