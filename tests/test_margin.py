"""Projection apprenticeship learning (Abbeel & Ng 2004)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference.margin import empirical_feature_expectations, fit_margin
from bcirl.models import InputError, expected_return, value_iteration
from bcirl.tasks import colour_gridworld


@pytest.fixture(scope="module")
def task():
    return colour_gridworld()


def test_empirical_feature_expectations_by_hand(task):
    demos = task.demonstrations(jax.random.key(0), 7)
    phi = np.asarray(task.features.values)
    s, a, lengths = (np.asarray(x) for x in (demos.states, demos.actions, demos.lengths))
    by_hand = np.mean([phi[s[n, :lengths[n]], a[n, :lengths[n]]].sum(0) for n in range(7)], 0)
    np.testing.assert_allclose(empirical_feature_expectations(task.mdp, task.features, demos),
                               by_hand, rtol=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_margin_policy_is_as_good_as_the_expert(task, seed):
    demos = task.demonstrations(jax.random.key(seed), 200)
    result = fit_margin(task.mdp, task.features, demos)
    w = result.weights[0]
    assert np.isclose(np.linalg.norm(w), 1.0, atol=1e-5)
    # Margins shrink (the projection is monotone) and the weights point the right way.
    margins = np.asarray(result.extras["margins"])
    assert np.all(np.diff(margins) <= 1e-6)
    assert np.dot(w, task.true_weights / np.linalg.norm(task.true_weights)) > 0.95
    r_true = jnp.asarray(task.true_reward)
    best = expected_return(task.mdp, r_true, value_iteration(task.mdp, r_true).policy)
    ours = expected_return(task.mdp, r_true,
                           value_iteration(task.mdp, task.features.reward(w)).policy)
    assert float(best - ours) <= 0.01 * abs(float(best))


def test_bad_epsilon(task):
    demos = task.demonstrations(jax.random.key(0), 3)
    with pytest.raises(InputError, match="epsilon"):
        fit_margin(task.mdp, task.features, demos, epsilon=0.0)
