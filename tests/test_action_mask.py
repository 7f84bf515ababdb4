"""Available actions (`TabularMDP.action_mask`): the soft and hard backups maximise over each
state's available actions only, against a plain-NumPy reference that loops over each state's
list of available actions, and against the MDP with a masked action deleted."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models.io import load_mdp, save_mdp
from bcirl.models.planning import value_iteration
from bcirl.models.sampling import sample_demonstrations
from bcirl.models.soft_bellman import (
    lapsed_policy_table,
    log_likelihood,
    soft_value_iteration,
)
from bcirl.models.visitation import state_action_visitation

from .test_soft_bellman import random_demos, random_problem, sparse_mdp

SETTINGS = settings(max_examples=8, deadline=None)


def random_mask(rng, num_states, num_actions):
    """A random `(S, A)` mask with at least one available action in every state."""
    mask = rng.random((num_states, num_actions)) < 0.6
    mask[np.arange(num_states), rng.integers(0, num_actions, num_states)] = True
    return mask


def listed_finite(P, R, terminal, available, horizon, temperature):
    """Soft value iteration that visits only each state's listed actions (no -inf anywhere):
    returns v (T, S) and a dict log pi[(t, s, a)] over the available pairs."""
    num_states = R.shape[0]
    cont = np.where(terminal, 0.0, 1.0)
    v = np.zeros((horizon, num_states))
    log_pi = {}
    v_next = np.zeros(num_states)
    for t in reversed(range(horizon)):
        for s in range(num_states):
            acts = np.flatnonzero(available[s])
            q = np.array([R[s, a] + cont[s] * P[s, a] @ v_next for a in acts])
            top = q.max()
            v[t, s] = top + temperature * np.log(np.sum(np.exp((q - top) / temperature)))
            for a, qa in zip(acts, q, strict=True):
                log_pi[t, s, a] = (qa - v[t, s]) / temperature
        v_next = v[t]
    return v, log_pi


def demos_on(rng, available, num_demos, max_len):
    """Random demonstrations that take only available actions."""
    num_states, num_actions = available.shape
    states, _, lengths = random_demos(rng, num_states, num_actions, num_demos, max_len)
    actions = np.array([[rng.choice(np.flatnonzero(available[s])) for s in row]
                        for row in states])
    return states, actions, lengths


@SETTINGS
@given(num_states=st.sampled_from([1, 4, 6]), num_actions=st.sampled_from([2, 4]),
       horizon=st.sampled_from([1, 4]), temperature=st.sampled_from([1.0, 0.4]),
       seed=st.integers(0, 2**31 - 1))
@pytest.mark.usefixtures("x64")
def test_finite_horizon_maximises_over_the_available_actions_only(num_states, num_actions,
                                                                  horizon, temperature, seed):
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions)
    available = random_mask(rng, num_states, num_actions)
    R = rng.normal(size=(num_states, num_actions))
    mdp = sparse_mdp(P, initial, terminal, seed, horizon=horizon, action_mask=available)
    sol = soft_value_iteration(mdp, jnp.asarray(R), temperature=temperature)
    v_ref, log_pi_ref = listed_finite(P, R, terminal, available, horizon, temperature)
    np.testing.assert_allclose(sol.v, v_ref, rtol=1e-10, atol=1e-10)
    lp = np.asarray(sol.log_policy)
    assert np.all(np.isneginf(lp[:, ~available]))
    for (t, s, a), ref in log_pi_ref.items():
        assert lp[t, s, a] == pytest.approx(ref, abs=1e-10)
    states, actions, lengths = demos_on(rng, available, 5, horizon)
    ll = log_likelihood(mdp, jnp.asarray(R), Demonstrations(states, actions, lengths),
                        temperature=temperature)
    ref = [sum(log_pi_ref[t, states[n, t], actions[n, t]] for t in range(lengths[n]))
           for n in range(5)]
    np.testing.assert_allclose(ll, ref, rtol=1e-10, atol=1e-10)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("discounted", [False, True])
def test_masking_an_action_everywhere_equals_deleting_it(discounted):
    rng, P, terminal, initial = random_problem(3, 6, 4)
    R = rng.normal(size=(6, 4))
    keep = [0, 1, 3]
    timing = dict(discount=0.9) if discounted else dict(horizon=5)
    available = np.ones((6, 4), bool)
    available[:, 2] = False
    masked = sparse_mdp(P, initial, terminal, 0, action_mask=available, **timing)
    deleted = sparse_mdp(P[:, keep], initial, terminal, 0, **timing)
    a = soft_value_iteration(masked, jnp.asarray(R), temperature=0.7, tol=1e-12)
    b = soft_value_iteration(deleted, jnp.asarray(R[:, keep]), temperature=0.7, tol=1e-12)
    np.testing.assert_allclose(a.v, b.v, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(a.log_policy)[..., keep], b.log_policy,
                               rtol=1e-9, atol=1e-9)
    states, actions, lengths = demos_on(rng, available, 6, 5)
    renumbered = np.searchsorted(keep, actions)
    ll_a = log_likelihood(masked, jnp.asarray(R), Demonstrations(states, actions, lengths),
                          temperature=0.7, tol=1e-12)
    ll_b = log_likelihood(deleted, jnp.asarray(R[:, keep]),
                          Demonstrations(states, renumbered, lengths), temperature=0.7, tol=1e-12)
    np.testing.assert_allclose(ll_a, ll_b, rtol=1e-9, atol=1e-9)
    # the lapse's uniform action is uniform over the three available actions
    for lapse in (0.1, 0.3):
        la = log_likelihood(masked, jnp.asarray(R), Demonstrations(states, actions, lengths),
                            temperature=0.7, tol=1e-12, lapse=lapse)
        lb = log_likelihood(deleted, jnp.asarray(R[:, keep]),
                            Demonstrations(states, renumbered, lengths), temperature=0.7,
                            tol=1e-12, lapse=lapse)
        np.testing.assert_allclose(la, lb, rtol=1e-9, atol=1e-9)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("discounted", [False, True])
def test_gradient_is_empirical_minus_expected_feature_counts_under_a_mask(discounted):
    """The MaxEnt identity holds with unavailable actions: the expected counts come from the
    masked policy, which never takes them; nothing in the gradient is NaN."""
    # Deterministic moves and demonstrations that follow them: then the sum over a
    # trajectory telescopes exactly (finite horizon), and the identity holds per data set.
    rng, P, terminal, initial = random_problem(11, 7, 3, deterministic=True, terminal_frac=0.0)
    available = random_mask(rng, 7, 3)
    phi = rng.normal(size=(7, 3, 4))
    features = Features(phi)
    w = jnp.asarray(rng.normal(size=4))
    timing = dict(discount=0.8) if discounted else dict(horizon=4)
    mdp = sparse_mdp(P, initial, terminal, 0, action_mask=available, **timing)
    if discounted:
        states, actions, lengths = demos_on(rng, available, 9, 3)
    else:
        sampled = sample_demonstrations(jax.random.key(1), mdp, soft_value_iteration(
            mdp, features.reward(w)).log_policy, 9, 4)
        states, actions = np.asarray(sampled.states), np.asarray(sampled.actions)
        lengths = np.asarray(sampled.lengths)
        assert (lengths == 4).all()
    demos = Demonstrations(states, actions, lengths)

    def total(w):
        return log_likelihood(mdp, features.reward(w), demos, temperature=1.0, tol=1e-13).sum()

    grad = np.asarray(jax.grad(total)(w))
    assert np.all(np.isfinite(grad))
    sol = soft_value_iteration(mdp, features.reward(w), temperature=1.0, tol=1e-13)
    empirical = sum(phi[states[n, t], actions[n, t]] for n in range(9)
                    for t in range(lengths[n]))
    if discounted:
        # d/dw log pi(a|s) = H(s, a) - G(s); summed over single steps from observed states
        pi = np.exp(np.asarray(sol.log_policy))
        cont = np.where(terminal, 0.0, 0.8)
        p_pi = np.einsum("sa,sap->sp", pi, P) * cont[:, None]
        g = np.linalg.solve(np.eye(7) - p_pi, np.einsum("sa,sad->sd", pi, phi))
        h = phi + cont[:, None, None] * np.einsum("sap,pd->sad", P, g)
        ref = sum(h[states[n, t], actions[n, t]] - g[states[n, t]] for n in range(9)
                  for t in range(lengths[n]))
    else:
        start = np.zeros(7)
        np.add.at(start, states[:, 0], 1.0)
        visits = state_action_visitation(mdp, jnp.exp(sol.log_policy), jnp.asarray(start))
        expected = np.einsum("sa,sad->d", np.asarray(visits), phi)
        ref = empirical - expected
        assert np.asarray(visits)[~available].max() == 0.0
    np.testing.assert_allclose(grad, ref, rtol=1e-7, atol=1e-8)


@pytest.mark.usefixtures("x64")
@pytest.mark.parametrize("timing", ["finite", "trajectory", "discounted"])
def test_temperature_gradient_under_a_mask_is_finite_and_a_derivative(timing):
    """d log-likelihood / d temperature with unavailable actions (their Q is -inf) equals a
    central finite difference: no 0 * inf. Action 0 is unavailable in state 0, which is also
    where padded steps point, so the padding's -inf is exercised too."""
    rng, P, terminal, initial = random_problem(5, 6, 3)
    available = random_mask(rng, 6, 3)
    available[0] = [False, True, True]
    R = jnp.asarray(rng.normal(size=(6, 3)))
    kw = dict(discount=0.85) if timing == "discounted" else dict(horizon=5)
    mdp = sparse_mdp(P, initial, terminal, 0, action_mask=available, **kw)
    states, actions, lengths = demos_on(rng, available, 6, 5)
    lengths[0] = 2  # steps 2-4 of demonstration 0 are padding, at an unavailable action
    states[0, 2:], actions[0, 2:] = 0, 0
    demos = Demonstrations(states, actions, lengths)
    causal = timing != "trajectory"

    def total(temperature):
        return log_likelihood(mdp, R, demos, temperature=temperature, tol=1e-13,
                              causal=causal).sum()

    grad = float(jax.grad(total)(0.8))
    eps = 1e-5
    numeric = (float(total(0.8 + eps)) - float(total(0.8 - eps))) / (2 * eps)
    assert np.isfinite(grad)
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)
    policy_grad = jax.grad(lambda t: soft_value_iteration(
        mdp, R, temperature=t, tol=1e-13, causal=causal).log_policy[..., 1:].sum())(0.8)
    assert np.isfinite(float(policy_grad))


def test_hard_value_iteration_never_picks_an_unavailable_action():
    rng, P, terminal, initial = random_problem(5, 5, 3)
    available = np.ones((5, 3), bool)
    available[:, 1] = False
    R = np.zeros((5, 3))
    R[:, 1] = 100.0  # the best action by far, were it available
    for timing in (dict(horizon=3), dict(discount=0.9)):
        mdp = sparse_mdp(P, initial, terminal, 0, action_mask=available, **timing)
        sol = value_iteration(mdp, jnp.asarray(R, jnp.float32))
        assert np.asarray(sol.policy)[..., 1].max() == 0.0
        np.testing.assert_allclose(sol.v, 0.0, atol=1e-5)


def test_lapsed_rollouts_take_only_available_actions():
    rng, P, terminal, initial = random_problem(8, 6, 4, terminal_frac=0.0)
    available = random_mask(rng, 6, 4)
    mdp = sparse_mdp(P, initial, terminal, 0, horizon=6, action_mask=available)
    lp = soft_value_iteration(mdp, jnp.asarray(rng.normal(size=(6, 4)), jnp.float32)).log_policy
    table = np.asarray(lapsed_policy_table(mdp, lp, 0.5))
    np.testing.assert_allclose(np.exp(table).sum(-1), 1.0, rtol=1e-5)
    assert np.all(np.isneginf(table[:, ~available]))
    # each available action gets at least the lapse's share, lapse / A(s)
    floor = 0.5 / available.sum(1)
    assert np.all(np.exp(table)[:, available] >= np.broadcast_to(
        floor[:, None], available.shape)[available] * (1 - 1e-5))
    demos = sample_demonstrations(jax.random.key(0), mdp, jnp.asarray(table), 200, 6)
    taken = available[np.asarray(demos.states), np.asarray(demos.actions)]
    assert taken[np.asarray(demos.mask)].all()


def test_a_mask_travels_through_jit_vmap_and_files(tmp_path):
    rng, P, terminal, initial = random_problem(2, 4, 3)
    available = random_mask(rng, 4, 3)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=3, action_mask=available)
    np.testing.assert_array_equal(mdp.action_mask, available)
    np.testing.assert_array_equal(mdp.num_available_actions, available.sum(1))
    features = Features.from_state(rng.normal(size=(4, 2)), 3)
    save_mdp(tmp_path / "mdp.npz", mdp, features)
    loaded, _ = load_mdp(tmp_path / "mdp.npz")
    np.testing.assert_array_equal(loaded.action_mask, available)
    plain, _ = load_mdp_without_mask(tmp_path, mdp, features)
    assert plain.action_mask is None
    rewards = jnp.asarray(rng.normal(size=(5, 4)), jnp.float32)
    values = jax.jit(jax.vmap(lambda m, r: soft_value_iteration(m, r).v, (None, 0)))(mdp, rewards)
    for r, v in zip(rewards, values, strict=True):
        np.testing.assert_allclose(v, soft_value_iteration(loaded, r).v, rtol=1e-6)
    assert not np.allclose(values[0], soft_value_iteration(plain, rewards[0]).v)


def load_mdp_without_mask(tmp_path, mdp, features):
    save_mdp(tmp_path / "plain.npz", mdp.replace(action_mask=None), features)
    return load_mdp(tmp_path / "plain.npz")


@pytest.mark.parametrize("mask, message", [
    (np.ones((4, 2), bool), r"action_mask must have shape \(4, 3\) \(S, A\), got \(4, 2\)"),
    (np.full((4, 3), 0.5), r"action_mask must hold booleans \(or 0/1\), got 0.5 at index \(0, 0\)"),
    (np.full((4, 3), "yes"), r"action_mask must hold booleans \(or 0/1\), got"),
    (np.full((4, 3), np.nan), r"action_mask must hold booleans \(or 0/1\), got nan"),
    (np.array([[1, 1, 1]] * 3 + [[0, 0, 0]], bool),
     "action_mask leaves state 3 without an available action"),
])
def test_bad_masks_are_refused_by_name(mask, message):
    _, P, terminal, initial = random_problem(2, 4, 3)
    with pytest.raises(InputError, match=message):
        TabularMDP.from_dense(P, initial, terminal, horizon=3, action_mask=mask)


@pytest.mark.parametrize("allow_impossible", [False, True])
def test_a_demonstration_that_takes_an_unavailable_action_is_refused(allow_impossible):
    """Its likelihood would be -inf whatever the reward: refused even when impossible moves
    are allowed."""
    _, P, terminal, initial = random_problem(2, 4, 3, terminal_frac=0.0)
    available = np.ones((4, 3), bool)
    available[2, 1] = False
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=3, action_mask=available)
    demos = Demonstrations([[0, 2, 1], [2, 2, 0]], [[1, 0, 0], [0, 1, 2]], [3, 3])
    with pytest.raises(InputError, match="demonstration 1 takes action 1 in state 2 at step 1"):
        demos.check_mdp(mdp, allow_impossible=allow_impossible)
    # an uncounted (padding) step may hold anything
    Demonstrations([[2, 2, 1]], [[0, 0, 1]], [2]).check_mdp(mdp, allow_impossible=True)
    with pytest.raises(InputError, match="unavailable"):
        log_likelihood(mdp, jnp.zeros(4), demos)
