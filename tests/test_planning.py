"""Tests of `bcirl.models.planning` (hard value iteration) against dense NumPy loops."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models import TabularMDP, greedy_policy, soft_value_iteration, value_iteration


def random_problem(seed, num_states=7, num_actions=3):
    rng = np.random.default_rng(seed)
    P = rng.random((num_states, num_actions, num_states)) * (
        rng.random((num_states, num_actions, num_states)) < 0.5)
    P[..., 0] += 1e-2
    P /= P.sum(-1, keepdims=True)
    terminal = rng.random(num_states) < 0.3
    R = rng.normal(size=(num_states, num_actions))
    return P, terminal, R


def dense_value_iteration(P, R, terminal, horizon=None, discount=None):
    cont = np.where(terminal, 0.0, 1.0 if discount is None else discount)
    v = np.zeros(R.shape[0])
    if horizon is not None:
        qs = []
        for _ in range(horizon):
            q = R + cont[:, None] * np.einsum("sap,p->sa", P, v)
            v = q.max(1)
            qs.append(q)
        return np.stack(qs[::-1])
    for _ in range(10_000):
        q = R + cont[:, None] * np.einsum("sap,p->sa", P, v)
        v_new = q.max(1)
        if np.abs(v_new - v).max() < 1e-13:
            break
        v = v_new
    return R + cont[:, None] * np.einsum("sap,p->sa", P, v)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kwargs", [dict(horizon=6), dict(discount=0.9)])
@pytest.mark.usefixtures("x64")
def test_value_iteration_matches_dense(seed, kwargs):
    P, terminal, R = random_problem(seed)
    mdp = TabularMDP.from_dense(P, None, terminal, **kwargs)
    sol = value_iteration(mdp, jnp.asarray(R), tol=1e-12)
    q = dense_value_iteration(P, R, terminal, **kwargs)
    np.testing.assert_allclose(sol.q, q, atol=1e-9)
    np.testing.assert_allclose(sol.v, q.max(-1), atol=1e-9)
    np.testing.assert_array_equal(np.argmax(sol.policy, -1), np.argmax(q, -1))
    np.testing.assert_array_equal(np.asarray(sol.policy).sum(-1), 1.0)


def test_greedy_policy_is_one_hot_with_ties_to_the_lowest_action():
    q = jnp.array([[1.0, 3.0, 3.0], [2.0, 2.0, 2.0], [0.0, -1.0, 5.0]])
    np.testing.assert_array_equal(greedy_policy(q), [[0, 1, 0], [1, 0, 0], [0, 0, 1]])


@pytest.mark.parametrize("temperature", [1.0, 0.1])
@pytest.mark.usefixtures("x64")
def test_soft_values_bracket_the_optimal_values(temperature):
    """V* <= V_soft <= V* + temperature * log(A) * (steps to go), per step and state."""
    P, terminal, R = random_problem(3)
    horizon, num_actions = 6, 3
    mdp = TabularMDP.from_dense(P, None, np.zeros(7, bool), horizon=horizon)
    hard = value_iteration(mdp, jnp.asarray(R)).v
    soft = soft_value_iteration(mdp, jnp.asarray(R), temperature=temperature).v
    to_go = np.arange(horizon, 0, -1)[:, None]
    assert np.all(np.asarray(soft) >= np.asarray(hard) - 1e-12)
    assert np.all(np.asarray(soft) <= np.asarray(hard) + temperature * np.log(num_actions)
                  * to_go + 1e-12)
    discounted = TabularMDP.from_dense(P, None, terminal, discount=0.8)
    hard = value_iteration(discounted, jnp.asarray(R), tol=1e-12).v
    soft = soft_value_iteration(discounted, jnp.asarray(R), temperature=temperature, tol=1e-12).v
    gap = np.asarray(soft) - np.asarray(hard)
    assert np.all(gap >= -1e-9) and np.all(gap <= temperature * np.log(3) / 0.2 + 1e-9)


@pytest.mark.usefixtures("x64")
def test_soft_policy_tends_to_greedy_at_low_temperature():
    P, terminal, R = random_problem(4)
    mdp = TabularMDP.from_dense(P, None, terminal, discount=0.9)
    greedy = value_iteration(mdp, jnp.asarray(R), tol=1e-12).policy
    soft = soft_value_iteration(mdp, jnp.asarray(R), temperature=1e-3, tol=1e-12)
    soft = jnp.exp(soft.log_policy)
    np.testing.assert_allclose(soft, greedy, atol=1e-3)


def test_value_iteration_state_reward_and_jit():
    P, terminal, R = random_problem(5)
    mdp = TabularMDP.from_dense(P, None, terminal, horizon=4)
    r = jnp.asarray(R[:, 0], jnp.float32)
    a = jax.jit(value_iteration)(mdp, r)
    b = value_iteration(mdp, jnp.broadcast_to(r[:, None], (7, 3)))
    np.testing.assert_allclose(a.q, b.q, rtol=1e-6)
