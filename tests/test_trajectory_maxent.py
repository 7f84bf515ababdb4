"""Trajectory-level MaxEnt (Ziebart 2008) against brute-force enumeration of trajectories."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models import (
    Demonstrations,
    InputError,
    TabularMDP,
    log_likelihood,
    log_policy,
    sample_demonstrations,
    soft_value_iteration,
)


def _random_mdp(rng, s, a, horizon):
    dense = rng.dirichlet(np.ones(s) * 0.7, size=(s, a))
    return TabularMDP.from_dense(dense, horizon=horizon), dense


def _brute_force(dense, reward, s0, horizon, temperature):
    """log P(tau | s0) for every trajectory (s_0, a_0, ..., s_{T-1}, a_{T-1}) of the MaxEnt
    distribution P(tau) ~ exp(sum r / temperature) prod P(s'|s,a)."""
    s, a, _ = dense.shape
    logs = {}
    for actions in itertools.product(range(a), repeat=horizon):
        for states in itertools.product(range(s), repeat=horizon - 1):
            path = (s0, *states)
            logp_dyn = sum(np.log(dense[path[t], actions[t], path[t + 1]])
                           for t in range(horizon - 1))
            ret = sum(reward[path[t], actions[t]] for t in range(horizon))
            logs[(path, actions)] = (ret / temperature, logp_dyn)
    # the last action leads somewhere (summed out): weight sum_s' P = 1
    unnorm = np.array([r + d for r, d in logs.values()])
    log_z = np.logaddexp.reduce(unnorm)
    return {k: r + d - log_z for k, (r, d) in logs.items()}, logs


@pytest.mark.parametrize("seed, temperature", [(0, 1.0), (1, 0.5), (2, 2.0)])
def test_matches_enumeration(seed, temperature):
    rng = np.random.default_rng(seed)
    horizon = 3
    mdp, dense = _random_mdp(rng, 3, 2, horizon)
    reward = rng.normal(size=(3, 2))
    s0 = 1
    exact, parts = _brute_force(dense, reward, s0, horizon, temperature)
    keys = list(exact)[:: max(1, len(exact) // 12)]
    demos = Demonstrations(np.array([k[0] for k in keys]), np.array([k[1] for k in keys]),
                           np.full(len(keys), horizon))
    ours = np.asarray(log_likelihood(mdp, jnp.asarray(reward), demos, causal=False,
                                     temperature=temperature))
    dynamics = np.array([parts[k][1] for k in keys])
    np.testing.assert_allclose(ours + dynamics, [exact[k] for k in keys], rtol=1e-4, atol=1e-4)
    # Closed form: sum_t r_t / temperature - V_0(s_0) / temperature.
    v0 = soft_value_iteration(mdp, jnp.asarray(reward), temperature=temperature, causal=False).v[0]
    closed = np.array([sum(reward[p, a] for p, a in zip(*k, strict=True)) for k in keys])
    np.testing.assert_allclose(ours, (closed - float(v0[s0])) / temperature, rtol=1e-4,
                               atol=1e-4)


def test_gradient_is_empirical_minus_expected_under_the_trajectory_distribution():
    rng = np.random.default_rng(3)
    horizon, s0 = 3, 0
    mdp, dense = _random_mdp(rng, 3, 2, horizon)
    phi = rng.normal(size=(3, 2, 2))
    w = rng.normal(size=2)
    reward = phi @ w
    exact, _ = _brute_force(dense, reward, s0, horizon, 1.0)
    keys = list(exact)
    probs = np.exp([exact[k] for k in keys])
    counts = np.array([sum(phi[p, a] for p, a in zip(*k, strict=True)) for k in keys])
    expected = probs @ counts
    demo_keys = keys[:5]
    demos = Demonstrations(np.array([k[0] for k in demo_keys]),
                           np.array([k[1] for k in demo_keys]), np.full(5, horizon))
    grad = jax.grad(lambda w: log_likelihood(mdp, jnp.asarray(phi) @ w, demos,
                                             causal=False).sum())(jnp.asarray(w))
    empirical = counts[:5].sum(0)
    np.testing.assert_allclose(grad, empirical - 5 * expected, rtol=1e-4, atol=1e-4)


def test_equals_causal_for_deterministic_dynamics():
    rng = np.random.default_rng(4)
    dense = np.eye(4)[rng.integers(0, 4, size=(4, 3))]
    mdp = TabularMDP.from_dense(dense, horizon=5)
    reward = jnp.asarray(rng.normal(size=(4, 3)))
    demos = sample_demonstrations(jax.random.key(0), mdp, log_policy(mdp, reward), 8)
    np.testing.assert_allclose(log_likelihood(mdp, reward, demos),
                               log_likelihood(mdp, reward, demos, causal=False), rtol=1e-5)


def test_discounted_trajectory_maxent_is_refused():
    mdp = TabularMDP.from_dense(np.full((2, 2, 2), 0.5), discount=0.9)
    demos = Demonstrations(np.zeros((1, 2), int), np.zeros((1, 2), int), np.array([2]))
    with pytest.raises(InputError, match="finite horizon"):
        log_likelihood(mdp, jnp.zeros(2), demos, causal=False)
