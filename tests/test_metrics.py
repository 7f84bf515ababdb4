"""Clustering and reward metrics against plain-Python references."""

import itertools
import math

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl.inference.metrics import (
    adjusted_rand_index,
    contingency_table,
    demos_log_likelihood,
    evd_per_cluster,
    expected_value_difference,
    match_clusters,
    normalized_mutual_info,
)
from bcirl.models import InputError
from bcirl.tasks import block_gridworld, colour_gridworld


def _ari_by_pairs(a, b):
    """ARI from its definition over all pairs (Hubert & Arabie 1985)."""
    n = len(a)
    same_a = np.array([a[i] == a[j] for i, j in itertools.combinations(range(n), 2)])
    same_b = np.array([b[i] == b[j] for i, j in itertools.combinations(range(n), 2)])
    index = np.sum(same_a & same_b)
    total = len(same_a)
    expected = same_a.sum() * same_b.sum() / total
    maximum = 0.5 * (same_a.sum() + same_b.sum())
    if maximum == expected:
        return 1.0
    return (index - expected) / (maximum - expected)


def _nmi_reference(a, b):
    n = len(a)
    mi = 0.0
    for x in set(a):
        for y in set(b):
            pxy = sum(1 for i in range(n) if a[i] == x and b[i] == y) / n
            if pxy > 0:
                px, py = a.count(x) / n, b.count(y) / n
                mi += pxy * math.log(pxy / (px * py))

    def entropy(v):
        return -sum(v.count(x) / n * math.log(v.count(x) / n) for x in set(v))

    ha, hb = entropy(a), entropy(b)
    return 1.0 if ha == hb == 0 else mi / (0.5 * (ha + hb))


labels = st.lists(st.integers(0, 3), min_size=2, max_size=12)


@settings(max_examples=60, deadline=None)
@given(labels, st.data())
def test_ari_and_nmi_match_references(a, data):
    b = data.draw(st.lists(st.integers(0, 4), min_size=len(a), max_size=len(a)))
    assert adjusted_rand_index(a, b) == pytest.approx(_ari_by_pairs(a, b), abs=1e-12)
    assert normalized_mutual_info(a, b) == pytest.approx(_nmi_reference(a, b), abs=1e-12)


def test_scores_are_invariant_to_relabelling_and_known_values():
    truth = [0, 0, 0, 1, 1, 1]
    assert adjusted_rand_index(truth, [5, 5, 5, 2, 2, 2]) == 1.0
    assert normalized_mutual_info(truth, [5, 5, 5, 2, 2, 2]) == pytest.approx(1.0)
    # One demonstration moved: strictly between chance and 1, as the pair count says.
    moved = [0, 0, 1, 1, 1, 1]
    assert 0.0 < adjusted_rand_index(truth, moved) < 1.0
    assert adjusted_rand_index(truth, moved) == pytest.approx(_ari_by_pairs(truth, moved))
    # A single cluster carries no information about two classes.
    assert normalized_mutual_info(truth, [0] * 6) == 0.0


def test_contingency_and_hungarian_matching():
    truth = np.array([0, 0, 1, 1, 2, 2, 2])
    pred = np.array([7, 7, 3, 3, 3, 9, 9])
    table = contingency_table(truth, pred)
    assert table.tolist() == [[0, 2, 0], [2, 0, 0], [1, 0, 2]]
    assert match_clusters(truth, pred) == {0: 7, 1: 3, 2: 9}


def test_bad_labels_raise():
    with pytest.raises(InputError, match="differ in length"):
        adjusted_rand_index([0, 1], [0, 1, 1])
    with pytest.raises(InputError, match="non-empty 1-D"):
        normalized_mutual_info([], [])
    with pytest.raises(InputError, match="integer"):
        adjusted_rand_index([0.5, 1.0], [0, 1])


def test_evd_is_zero_for_the_true_reward_and_positive_for_its_opposite():
    task = colour_gridworld(horizon=10)
    true = task.true_reward
    assert expected_value_difference(task.mdp, true, true) == pytest.approx(0.0, abs=1e-5)
    assert expected_value_difference(task.mdp, true, 2.0 * true) == pytest.approx(0.0,
                                                                                 abs=1e-5)
    assert expected_value_difference(task.mdp, true, -true) > 1.0


def test_evd_per_cluster_matches_clusters_before_comparing():
    task = block_gridworld(jax.random.key(0), 2, reward_scale=2.0, horizon=12)
    w = np.asarray(task.true_weights)
    truth = np.array([0, 0, 1, 1])
    # Learned clusters listed in the other order: matching must undo the permutation.
    evd = evd_per_cluster(task.mdp, task.features, task.true_reward, w[::-1], truth,
                          np.array([1, 1, 0, 0]))
    assert evd == pytest.approx([0.0, 0.0], abs=1e-5)
    swapped = evd_per_cluster(task.mdp, task.features, task.true_reward, w[::-1], truth, truth)
    assert np.all(swapped > 0)


def test_demos_log_likelihood_is_a_logsumexp_over_clusters():
    task = block_gridworld(jax.random.key(1), 2, horizon=8)
    demos = task.demonstrations(jax.random.key(2), 5, expert=0)
    w = np.asarray(task.true_weights)
    from bcirl.models import log_likelihood

    per = np.stack([np.asarray(log_likelihood(task.mdp, task.features.reward(x), demos))
                    for x in w], axis=1)
    mixing = np.array([0.3, 0.7])
    expected = np.log((mixing * np.exp(per)).sum(axis=1))
    got = demos_log_likelihood(task.mdp, task.features, demos, w, mixing)
    assert got == pytest.approx(expected, rel=1e-5)
    with pytest.raises(InputError, match="mixing"):
        demos_log_likelihood(task.mdp, task.features, demos, w, [1.0])
