"""Cluster prediction for new demonstrations, against a NumPy computation."""

import jax
import numpy as np
import pytest
from scipy.special import logsumexp

from bcirl.inference.prediction import cluster_log_likelihoods, predict_clusters
from bcirl.models import InputError, log_likelihood
from bcirl.tasks import block_gridworld


def test_prediction_matches_numpy_bayes_rule():
    task = block_gridworld(jax.random.key(0), 2, reward_scale=2.0)
    demos = task.demonstrations(jax.random.key(1), 4, expert=1)
    weights, mixing = task.true_weights, np.array([0.3, 0.7])
    ll = np.stack([np.asarray(log_likelihood(task.mdp, task.features.reward(w), demos))
                   for w in weights], axis=1)
    np.testing.assert_allclose(cluster_log_likelihoods(task.mdp, task.features, demos, weights),
                               ll, rtol=1e-5)
    pred = predict_clusters(task.mdp, task.features, demos, weights, mixing)
    joint = ll + np.log(mixing)
    np.testing.assert_allclose(pred["log_likelihood"], logsumexp(joint, axis=1), rtol=1e-5)
    np.testing.assert_allclose(pred["responsibilities"],
                               np.exp(joint - logsumexp(joint, axis=1, keepdims=True)), atol=1e-5)
    assert pred["assignments"].tolist() == [1, 1, 1, 1]
    assert all(isinstance(v, np.ndarray) for v in pred.values())


def test_prediction_rejects_bad_shapes():
    task = block_gridworld(jax.random.key(0), 2)
    demos = task.demonstrations(jax.random.key(1), 2, expert=0)
    with pytest.raises(InputError, match="weights"):
        predict_clusters(task.mdp, task.features, demos, np.zeros((2, 3)), np.ones(2) / 2)
    with pytest.raises(InputError, match="mixing"):
        predict_clusters(task.mdp, task.features, demos, task.true_weights, np.ones(3) / 3)


def test_non_finite_weights_and_improper_mixing_are_refused():
    from bcirl.inference.prediction import check_mixture

    for weights, mixing, message in (([[np.nan, 1.0]], [1.0], "weights must be finite"),
                                     ([[1.0, 1.0]], [np.inf], "mixing must be finite"),
                                     ([[1.0, 1.0]], [0.0], "summing to 1"),
                                     ([[1.0, 1.0]], ["a"], "arrays of numbers")):
        with pytest.raises(InputError, match=message):
            check_mixture(weights, mixing, 2)
