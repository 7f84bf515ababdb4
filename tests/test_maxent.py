"""MaxEnt IRL: recovery on the colour gridworld, moment matching at the optimum, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference.maxent import fit_maxent, maxent_objective
from bcirl.models import InputError, expected_return, state_action_visitation, value_iteration
from bcirl.models.soft_bellman import log_policy
from bcirl.tasks import colour_gridworld, expert_demonstrations


@pytest.fixture(scope="module")
def task():
    return colour_gridworld()


def _evd(task, weights):
    r_true = task.features.reward(jnp.asarray(task.true_weights))
    best = expected_return(task.mdp, r_true, value_iteration(task.mdp, r_true).policy)
    learned = value_iteration(task.mdp, task.features.reward(jnp.asarray(weights))).policy
    return float(best - expected_return(task.mdp, r_true, learned)), float(best)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_colour_gridworld_reward(task, seed):
    demos = task.demonstrations(jax.random.key(seed), 200)
    result = fit_maxent(task.mdp, task.features, demos)
    assert result.converged
    w = result.weights[0]
    r = np.asarray(task.features.reward(jnp.asarray(w))).ravel()
    r_true = np.asarray(task.features.reward(jnp.asarray(task.true_weights))).ravel()
    assert np.corrcoef(r, r_true)[0, 1] >= 0.95
    evd, best = _evd(task, w)
    assert 0.0 <= evd + 1e-4 and evd <= 0.01 * abs(best)
    # The likelihood went up along the way and beats the zero reward.
    assert result.history[-1] <= result.history[0]
    zero = float(-maxent_objective(jnp.zeros(2), task.mdp, task.features, demos) * 200)
    assert result.log_likelihood > zero


def test_optimum_matches_feature_counts(task):
    """At the MLE the gradient vanishes: empirical = expected feature counts (deterministic)."""
    demos = task.demonstrations(jax.random.key(3), 300)
    w = jnp.asarray(fit_maxent(task.mdp, task.features, demos, gtol=1e-6).weights[0])
    phi = task.features.values
    empirical = jnp.einsum("nt,ntd->d", demos.mask, phi[demos.states, demos.actions])
    start = jnp.zeros(task.mdp.num_states).at[demos.states[:, 0]].add(1.0)
    policy = jnp.exp(log_policy(task.mdp, task.features.reward(w)))
    expected = jnp.einsum("sa,sad->d", state_action_visitation(task.mdp, policy, start), phi)
    np.testing.assert_allclose(expected, empirical, rtol=2e-3, atol=0.05 * demos.num_demos / 300)


def test_adam_agrees_with_lbfgs(task):
    demos = task.demonstrations(jax.random.key(4), 200)
    lbfgs = fit_maxent(task.mdp, task.features, demos).weights[0]
    adam = fit_maxent(task.mdp, task.features, demos, optimizer="adam", learning_rate=0.1,
                      max_iterations=600).weights[0]
    np.testing.assert_allclose(adam, lbfgs, atol=0.15)


def test_gaussian_prior_shrinks(task):
    demos = task.demonstrations(jax.random.key(5), 50)
    free = fit_maxent(task.mdp, task.features, demos).weights[0]
    shrunk = fit_maxent(task.mdp, task.features, demos, l2=200.0).weights[0]
    assert np.linalg.norm(shrunk) < 0.8 * np.linalg.norm(free)


def test_discounted_mdp(task):
    mdp = task.mdp.replace(horizon=None, discount=0.9)
    demos = expert_demonstrations(jax.random.key(6), mdp, task.true_reward, 200, length=16)
    w = fit_maxent(mdp, task.features, demos).weights[0]
    assert np.corrcoef(w, task.true_weights)[0, 1] > 0.95 and w[0] > 0 > w[1]


def test_trajectory_maxent_with_slip(task):
    slippery = colour_gridworld(slip=0.2)
    demos = slippery.demonstrations(jax.random.key(7), 200)
    causal = fit_maxent(slippery.mdp, slippery.features, demos)
    traj = fit_maxent(slippery.mdp, slippery.features, demos, model="trajectory")
    assert traj.extras["model"] == "trajectory" and traj.converged
    # Both point the right way; the causal model generated the data, so it explains it better.
    for w in (causal.weights[0], traj.weights[0]):
        assert w[0] > 0 > w[1]
    assert causal.log_likelihood > traj.log_likelihood - 1e-3


@pytest.mark.parametrize(
    "kwargs, match",
    [({"optimizer": "sgd"}, "optimizer"), ({"l2": -1.0}, "l2"),
     ({"init_weights": np.zeros(3)}, "init_weights"), ({"max_iterations": 0}, "max_iterations"),
     ({"model": "bayes"}, "model")],
)
def test_bad_hyperparameters(task, kwargs, match):
    demos = task.demonstrations(jax.random.key(0), 3)
    with pytest.raises(InputError, match=match):
        fit_maxent(task.mdp, task.features, demos, **kwargs)


def test_demos_inconsistent_with_mdp(task):
    from bcirl.models import Demonstrations

    demos = Demonstrations(np.array([[0, 64]]), np.array([[0, 1]]), np.array([2]))
    with pytest.raises(InputError, match="state index 64"):
        fit_maxent(task.mdp, task.features, demos)
