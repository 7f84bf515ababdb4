"""Tests of `bcirl.models.visitation` against a dense plain-NumPy forward pass."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models import (
    InputError,
    TabularMDP,
    expected_return,
    feature_expectations,
    state_action_visitation,
)


def random_problem(seed, num_states=6, num_actions=3, terminal_frac=0.3, horizon=5):
    rng = np.random.default_rng(seed)
    P = rng.random((num_states, num_actions, num_states)) * (
        rng.random((num_states, num_actions, num_states)) < 0.5)
    P[..., 0] += 1e-3  # every row has a successor
    P /= P.sum(-1, keepdims=True)
    terminal = rng.random(num_states) < terminal_frac
    initial = rng.dirichlet(np.ones(num_states))
    pi = rng.dirichlet(np.ones(num_actions), size=(horizon, num_states))
    return rng, P, terminal, initial, pi


def dense_finite_visits(P, terminal, initial, pi):
    """sum_t d_t(s) pi_t(a|s), with d_{t+1}(s') = sum_{s non-terminal, a} d_t pi_t P."""
    d = initial.copy()
    total = np.zeros(pi.shape[1:])
    for pi_t in pi:
        occupancy = d[:, None] * pi_t
        total += occupancy
        d = np.einsum("sa,sap->p", occupancy * ~terminal[:, None], P)
    return total


def dense_discounted_visits(P, terminal, initial, pi, discount):
    """Solve d = d0 + discount * P_pi^T d (terminal mass leaves), visits = d pi."""
    p_pi = np.einsum("sa,sap->sp", pi, P) * ~terminal[:, None]
    d = np.linalg.solve(np.eye(len(initial)) - discount * p_pi.T, initial)
    return d[:, None] * pi


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.usefixtures("x64")
def test_finite_time_indexed_matches_dense(seed):
    _, P, terminal, initial, pi = random_problem(seed)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=5)
    visits = state_action_visitation(mdp, jnp.asarray(pi))
    np.testing.assert_allclose(visits, dense_finite_visits(P, terminal, initial, pi),
                               atol=1e-12)


@pytest.mark.usefixtures("x64")
def test_finite_stationary_policy_is_repeated():
    _, P, terminal, initial, pi = random_problem(3)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=5)
    visits = state_action_visitation(mdp, jnp.asarray(pi[0]))
    ref = dense_finite_visits(P, terminal, initial, np.broadcast_to(pi[0], pi.shape))
    np.testing.assert_allclose(visits, ref, atol=1e-12)


@pytest.mark.usefixtures("x64")
def test_finite_mass_is_horizon_without_terminals_and_scales_with_initial():
    _, P, _, initial, pi = random_problem(4)
    mdp = TabularMDP.from_dense(P, initial, np.zeros(6, bool), horizon=5)
    visits = state_action_visitation(mdp, jnp.asarray(pi))
    np.testing.assert_allclose(visits.sum(), 5.0, atol=1e-12)
    scaled = state_action_visitation(mdp, jnp.asarray(pi), 7.0 * jnp.asarray(initial))
    np.testing.assert_allclose(scaled, 7.0 * visits, atol=1e-12)
    with_terminal = mdp.replace(terminal=np.arange(6) == 2)
    assert state_action_visitation(with_terminal, jnp.asarray(pi)).sum() < 5.0 - 1e-6


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("discount", [0.5, 0.95])
@pytest.mark.usefixtures("x64")
def test_discounted_matches_linear_solve(seed, discount):
    _, P, terminal, initial, pi = random_problem(seed)
    mdp = TabularMDP.from_dense(P, initial, terminal, discount=discount)
    visits = state_action_visitation(mdp, jnp.asarray(pi[0]), tol=1e-13)
    np.testing.assert_allclose(visits, dense_discounted_visits(P, terminal, initial, pi[0],
                                                               discount), atol=1e-9)
    no_terminal = mdp.replace(terminal=np.zeros(6, bool))
    total = state_action_visitation(no_terminal, jnp.asarray(pi[0]), tol=1e-13).sum()
    np.testing.assert_allclose(total, 1.0 / (1.0 - discount), rtol=1e-9)


@pytest.mark.parametrize("kwargs", [dict(horizon=5), dict(discount=0.9)])
@pytest.mark.usefixtures("x64")
def test_expected_return_and_feature_expectations(kwargs):
    rng, P, terminal, initial, pi = random_problem(5)
    mdp = TabularMDP.from_dense(P, initial, terminal, **kwargs)
    policy = pi if "horizon" in kwargs else pi[0]
    if "horizon" in kwargs:
        visits = dense_finite_visits(P, terminal, initial, pi)
    else:
        visits = dense_discounted_visits(P, terminal, initial, pi[0], 0.9)
    reward = rng.normal(size=(6, 3))
    phi = rng.normal(size=(6, 3, 4))
    np.testing.assert_allclose(expected_return(mdp, jnp.asarray(reward), jnp.asarray(policy)),
                               np.sum(visits * reward), rtol=1e-5)
    state_reward = reward[:, 0]
    np.testing.assert_allclose(
        expected_return(mdp, jnp.asarray(state_reward), jnp.asarray(policy)),
        np.sum(visits * state_reward[:, None]), rtol=1e-5)
    np.testing.assert_allclose(
        feature_expectations(mdp, jnp.asarray(phi), jnp.asarray(policy)),
        np.einsum("sa,sad->d", visits, phi), rtol=1e-5)


@pytest.mark.parametrize("kwargs", [dict(horizon=5), dict(discount=0.9)])
@pytest.mark.usefixtures("x64")
def test_expected_return_is_differentiable_in_the_policy(kwargs):
    """d return / d pi(a|s) = d(s) * Q^pi(s, a); checked against a dense finite difference."""
    rng, P, terminal, initial, pi = random_problem(6)
    mdp = TabularMDP.from_dense(P, initial, terminal, **kwargs)
    policy = pi if "horizon" in kwargs else pi[0]
    reward = rng.normal(size=(6, 3))
    direction = rng.normal(size=policy.shape)

    def dense_return(p):
        if "horizon" in kwargs:
            return np.sum(dense_finite_visits(P, terminal, initial, p) * reward)
        return np.sum(dense_discounted_visits(P, terminal, initial, p, 0.9) * reward)

    grad = jax.grad(lambda p: expected_return(mdp, jnp.asarray(reward), p, tol=1e-12))(
        jnp.asarray(policy))
    eps = 1e-6
    fd = (dense_return(policy + eps * direction) - dense_return(policy - eps * direction)) / (
        2 * eps)
    np.testing.assert_allclose(np.sum(np.asarray(grad) * direction), fd, rtol=1e-6)


def test_visitation_under_jit_and_vmap_over_policies():
    _, P, terminal, initial, pi = random_problem(7)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=5)
    policies = jnp.asarray(np.stack([pi, pi[::-1]]), jnp.float32)
    batched = jax.jit(jax.vmap(lambda p: state_action_visitation(mdp, p)))(policies)
    for p, b in zip(policies, batched, strict=True):
        np.testing.assert_allclose(b, state_action_visitation(mdp, p), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda m, pi: state_action_visitation(m, pi[:, :4]), r"policy must have shape \(6, 3\) "
         r"or \(5, 6, 3\) \(T = the horizon\) for this MDP, got \(5, 4, 3\)"),
        (lambda m, pi: state_action_visitation(m, pi[:3]), r"got \(3, 6, 3\)"),
        (lambda m, pi: state_action_visitation(m, 2 * pi), "policy must sum to 1 over its last"),
        (lambda m, pi: state_action_visitation(m, np.log(pi)), "policy has a negative"),
        (lambda m, pi: state_action_visitation(m, pi, -np.ones(6)), "initial has negative mass"),
        (lambda m, pi: state_action_visitation(m, pi, np.ones(5)), r"initial must have shape"),
        (lambda m, pi: state_action_visitation(m, pi, tol=-1.0), "tol must be a finite number"),
        (lambda m, pi: expected_return(m, np.zeros(7), pi), r"reward must have shape \(S,\)"),
        (lambda m, pi: feature_expectations(m, np.zeros((6, 3)), pi),
         r"features must have shape \(S, A, D\) = \(6, 3, D\), got \(6, 3\)"),
        (lambda m, pi: feature_expectations(m, np.full((6, 3, 1), np.inf), pi),
         "features has a non-finite value"),
        (lambda m, pi: state_action_visitation(m.replace(horizon=None, discount=0.9), pi),
         r"a discounted MDP has a stationary policy"),
    ],
)
def test_visitation_checks_its_concrete_arguments(call, message):
    """Issue 9, item 3: shapes always, values when concrete; never a raw JAX error."""
    _, P, terminal, initial, pi = random_problem(6)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=5)
    with pytest.raises(InputError, match=message):
        call(mdp, pi)


def test_visitation_checks_skip_tracers():
    _, P, terminal, initial, pi = random_problem(7)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=5)
    policy = jnp.asarray(pi, jnp.float32)
    eager = state_action_visitation(mdp, policy)
    np.testing.assert_allclose(jax.jit(lambda p: state_action_visitation(mdp, p))(policy), eager,
                               rtol=1e-5)
    phi = jnp.ones((6, 3, 2))
    grad = jax.grad(lambda p: feature_expectations(mdp, phi, p).sum())(policy)
    assert np.all(np.isfinite(grad))
