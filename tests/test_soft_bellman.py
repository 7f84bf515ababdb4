"""Tests of `bcirl.models.soft_bellman` against a dense plain-NumPy reference.

The reference works on a dense `(S, A, S)` transition tensor with NumPy loops and einsum, in
float64. The JAX code runs in float64 under `jax.enable_x64(True)` (a context manager, so the
setting does not leak into other test modules) where a test compares to 1e-5.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl.models import (
    Demonstrations,
    Features,
    InputError,
    TabularMDP,
    feature_expectations,
    log_likelihood,
    log_policy,
    soft_value_iteration,
    state_action_visitation,
)
from bcirl.models.sampling import sample_demonstrations
from bcirl.models.soft_bellman import expected_next_value, soft_backup

SETTINGS = settings(max_examples=8, deadline=None)

# Jitted entry points shared by the tests: shapes come from a few fixed choices and the
# temperature is traced, so hypothesis examples reuse compilations instead of paying for them.
sample = jax.jit(sample_demonstrations, static_argnames=("num_demos", "length"))


@functools.partial(jax.jit, static_argnames=("tol",))
def solve(mdp, reward, temperature, tol=1e-12):
    return soft_value_iteration(mdp, reward, temperature=temperature, tol=tol)


@functools.partial(jax.jit, static_argnames=("tol",))
def likelihood(mdp, reward, demos, temperature, tol=1e-12):
    return log_likelihood(mdp, reward, demos, temperature=temperature, tol=tol)


@functools.partial(jax.jit, static_argnames=("tol",))
def likelihood_grad(mdp, features, w, demos, temperature, tol=1e-12):
    """Gradient of the summed log-likelihood w.r.t. linear weights `w`."""

    def total(w):
        return log_likelihood(mdp, features.reward(w), demos, temperature=temperature,
                              tol=tol).sum()

    return jax.grad(total)(w)




# ---------------------------------------------------------------------------------------------
# Plain-NumPy reference (dense (S, A, S) transitions).
# ---------------------------------------------------------------------------------------------


def np_logsumexp(x: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(x, axis=axis, keepdims=True)
    return np.squeeze(m + np.log(np.sum(np.exp(x - m), axis=axis, keepdims=True)), axis)


def dense_finite(P, R, terminal, horizon, temperature):
    """Soft value iteration over `horizon` steps; returns q (T,S,A), v (T,S), log pi (T,S,A)."""
    num_states, num_actions = R.shape
    cont = np.where(terminal, 0.0, 1.0)
    q = np.zeros((horizon, num_states, num_actions))
    v = np.zeros((horizon, num_states))
    v_next = np.zeros(num_states)
    for t in reversed(range(horizon)):
        q[t] = R + cont[:, None] * np.einsum("sap,p->sa", P, v_next)
        v[t] = temperature * np_logsumexp(q[t] / temperature, axis=1)
        v_next = v[t]
    return q, v, (q - v[..., None]) / temperature


def dense_discounted(P, R, terminal, discount, temperature, tol=1e-13):
    """Soft value iteration to a fixed point; returns q (S,A), v (S,), log pi (S,A)."""
    cont = np.where(terminal, 0.0, discount)
    v = np.zeros(R.shape[0])
    for _ in range(100_000):
        q = R + cont[:, None] * np.einsum("sap,p->sa", P, v)
        v_new = temperature * np_logsumexp(q / temperature, axis=1)
        done = np.max(np.abs(v_new - v)) < tol
        v = v_new
        if done:
            break
    q = R + cont[:, None] * np.einsum("sap,p->sa", P, v)
    v = temperature * np_logsumexp(q / temperature, axis=1)
    return q, v, (q - v[:, None]) / temperature


def dense_log_likelihood(logpi, states, actions, lengths):
    """Sum of log pi_t(a_t | s_t) over the counted steps, one demonstration at a time."""
    out = np.zeros(len(lengths))
    for n in range(len(lengths)):
        for t in range(lengths[n]):
            table = logpi[t] if logpi.ndim == 3 else logpi
            out[n] += table[states[n, t], actions[n, t]]
    return out


def dense_gradient(P, phi, terminal, logpi, states, actions, lengths, temperature, discount=None):
    """Exact gradient of the summed log-likelihood w.r.t. linear weights, any dynamics.

    With G(s) = d V(s) / d w (the expected future feature counts from s) and
    H(s, a) = d Q(s, a) / d w = phi(s, a) + c(s) sum_s' P(s'|s,a) G(s'), the gradient of
    log pi(a|s) = (Q(s,a) - V(s)) / temperature is (H(s,a) - G(s)) / temperature.
    """
    num_states, num_actions, _ = phi.shape
    pi = np.exp(logpi)
    if discount is None:
        horizon = logpi.shape[0]
        cont = np.where(terminal, 0.0, 1.0)
        g_next = np.zeros((num_states, phi.shape[-1]))
        h = np.zeros((horizon, *phi.shape))
        g = np.zeros((horizon, num_states, phi.shape[-1]))
        for t in reversed(range(horizon)):
            h[t] = phi + cont[:, None, None] * np.einsum("sap,pd->sad", P, g_next)
            g[t] = np.einsum("sa,sad->sd", pi[t], h[t])
            g_next = g[t]
    else:
        cont = np.where(terminal, 0.0, discount)
        p_pi = np.einsum("sa,sap->sp", pi, P) * cont[:, None]
        phi_pi = np.einsum("sa,sad->sd", pi, phi)
        g = np.linalg.solve(np.eye(num_states) - p_pi, phi_pi)
        h = phi + cont[:, None, None] * np.einsum("sap,pd->sad", P, g)
    grad = np.zeros(phi.shape[-1])
    for n in range(len(lengths)):
        for t in range(lengths[n]):
            s, a = states[n, t], actions[n, t]
            ht, gt = (h[t], g[t]) if discount is None else (h, g)
            grad += (ht[s, a] - gt[s]) / temperature
    return grad


def random_problem(seed, num_states, num_actions, *, deterministic=False, terminal_frac=0.3):
    """A random dense MDP with a few zero transitions, terminal states and a random start."""
    rng = np.random.default_rng(seed)
    if deterministic:
        P = np.zeros((num_states, num_actions, num_states))
        succ = rng.integers(0, num_states, (num_states, num_actions))
        P[np.arange(num_states)[:, None], np.arange(num_actions)[None], succ] = 1.0
    else:
        P = rng.random((num_states, num_actions, num_states))
        P *= rng.random(P.shape) < 0.6
        anchor = rng.integers(0, num_states, (num_states, num_actions))
        P[np.arange(num_states)[:, None], np.arange(num_actions)[None], anchor] += 0.5
        P /= P.sum(-1, keepdims=True)
    terminal = rng.random(num_states) < terminal_frac
    initial = rng.dirichlet(np.ones(num_states))
    return rng, P, terminal, initial


def sparse_mdp(P, initial, terminal, seed=0, **kwargs):
    """The MDP of dense `P` as K = S successor lists in a random order per (s, a).

    Unlike `TabularMDP.from_dense` (whose K depends on the sparsity pattern), K is fixed by
    the shape, so the jitted helpers compile once per size; zero-probability successors are
    kept as padding.
    """
    rng = np.random.default_rng(seed)
    num_states, num_actions, _ = P.shape
    order = np.argsort(rng.random(P.shape), axis=-1)
    return TabularMDP(order, np.take_along_axis(P, order, axis=-1), initial, terminal,
                      **kwargs)


def mdp_and_log_policy(P, R, terminal, initial, seed, horizon, temperature, discounted):
    """The sparse MDP of dense `P` (finite `horizon`, or discount 0.9) and the dense
    reference's log-policy for reward `R` on it."""
    if discounted:
        return (sparse_mdp(P, initial, terminal, seed, discount=0.9),
                dense_discounted(P, R, terminal, 0.9, temperature)[2])
    return (sparse_mdp(P, initial, terminal, seed, horizon=horizon),
            dense_finite(P, R, terminal, horizon, temperature)[2])


def random_demos(rng, num_states, num_actions, num_demos, max_len):
    states = rng.integers(0, num_states, (num_demos, max_len))
    actions = rng.integers(0, num_actions, (num_demos, max_len))
    lengths = rng.integers(1, max_len + 1, num_demos)
    return states, actions, lengths


sizes = st.tuples(st.sampled_from([1, 4, 7]), st.sampled_from([1, 3]),
                  st.integers(0, 2**31 - 1))
horizons = st.sampled_from([1, 5])
temperatures = st.sampled_from([1.0, 0.3, 2.5])


# ---------------------------------------------------------------------------------------------
# Values and policies.
# ---------------------------------------------------------------------------------------------


@SETTINGS
@given(sizes=sizes, horizon=horizons, temperature=temperatures, state_reward=st.booleans())
@pytest.mark.usefixtures("x64")
def test_finite_horizon_matches_dense_reference(sizes, horizon, temperature, state_reward):
    num_states, num_actions, seed = sizes
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions)
    R = rng.normal(size=(num_states, num_actions)) * 2.0
    if state_reward:
        R = np.broadcast_to(R[:, :1], R.shape)
    mdp = sparse_mdp(P, initial, terminal, seed, horizon=horizon)
    reward = jnp.asarray(R[:, 0] if state_reward else R)
    sol = solve(mdp, reward, temperature)
    q, v, logpi = dense_finite(P, R, terminal, horizon, temperature)
    assert sol.q.shape == (horizon, num_states, num_actions)
    np.testing.assert_allclose(sol.q, q, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(sol.v, v, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(sol.log_policy, logpi, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.exp(sol.log_policy).sum(-1), 1.0, atol=1e-10)


@SETTINGS
@given(sizes=sizes, discount=st.sampled_from([0.5, 0.9, 0.97]), temperature=temperatures)
@pytest.mark.usefixtures("x64")
def test_discounted_matches_dense_reference(sizes, discount, temperature):
    num_states, num_actions, seed = sizes
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions)
    R = rng.normal(size=(num_states, num_actions)) * 2.0
    mdp = sparse_mdp(P, initial, terminal, seed, discount=discount)
    sol = solve(mdp, jnp.asarray(R), temperature)
    q, v, logpi = dense_discounted(P, R, terminal, discount, temperature)
    np.testing.assert_allclose(sol.q, q, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(sol.v, v, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(sol.log_policy, logpi, rtol=1e-5, atol=1e-5)


@pytest.mark.usefixtures("x64")
def test_terminal_states_have_no_future():
    """Q of a terminal state is its immediate reward, whatever the successors are worth."""
    _, P, _, initial = random_problem(3, 5, 3)
    terminal = np.array([True, False, True, False, False])
    R = np.arange(15.0).reshape(5, 3)
    for kwargs in (dict(horizon=4), dict(discount=0.9)):
        mdp = TabularMDP.from_dense(P, initial, terminal, **kwargs)
        sol = soft_value_iteration(mdp, jnp.asarray(R), tol=1e-12)
        q = sol.q if sol.q.ndim == 2 else sol.q[0]
        np.testing.assert_allclose(q[terminal], R[terminal], atol=1e-12)
        assert np.all(np.asarray(q[~terminal]) > R[~terminal])


@pytest.mark.usefixtures("x64")
def test_backup_and_expectation_match_dense():
    rng, P, terminal, initial = random_problem(11, 6, 3)
    mdp = TabularMDP.from_dense(P, initial, terminal, discount=0.8)
    values = rng.normal(size=6)
    R = rng.normal(size=(6, 3))
    np.testing.assert_allclose(expected_next_value(mdp, jnp.asarray(values)),
                               np.einsum("sap,p->sa", P, values), atol=1e-12)
    q, v = soft_backup(mdp, jnp.asarray(R), jnp.asarray(values), temperature=0.5)
    q_ref = R + np.where(terminal, 0.0, 0.8)[:, None] * np.einsum("sap,p->sa", P, values)
    np.testing.assert_allclose(q, q_ref, atol=1e-12)
    np.testing.assert_allclose(v, 0.5 * np_logsumexp(q_ref / 0.5, axis=1), atol=1e-12)


def test_state_reward_equals_broadcast_state_action_reward():
    _, P, terminal, initial = random_problem(5, 6, 3)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=5)
    r = jnp.asarray(np.random.default_rng(0).normal(size=6), jnp.float32)
    a = log_policy(mdp, r)
    b = log_policy(mdp, jnp.broadcast_to(r[:, None], (6, 3)))
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------------------
# The likelihood.
# ---------------------------------------------------------------------------------------------


@SETTINGS
@given(sizes=sizes, horizon=horizons, extra=st.sampled_from([-2, 0, 3]),
       temperature=temperatures, discounted=st.booleans())
@pytest.mark.usefixtures("x64")
def test_log_likelihood_matches_dense_reference(sizes, horizon, extra, temperature, discounted):
    """Any padding width: shorter than, equal to or (with counted steps within) beyond T."""
    num_states, num_actions, seed = sizes
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions)
    R = rng.normal(size=(num_states, num_actions))
    max_len = max(1, horizon + extra)
    states, actions, lengths = random_demos(rng, num_states, num_actions, 5, max_len)
    lengths = np.minimum(lengths, horizon)
    demos = Demonstrations(states, actions, lengths)
    mdp, logpi = mdp_and_log_policy(P, R, terminal, initial, seed, horizon, temperature,
                                    discounted)
    demos.check_mdp(mdp, allow_impossible=True)  # random demos: indices only
    ll = likelihood(mdp, jnp.asarray(R), demos, temperature)
    assert ll.shape == (5,)
    np.testing.assert_allclose(ll, dense_log_likelihood(logpi, states, actions, lengths),
                               rtol=1e-5, atol=1e-5)


def test_padding_never_counts():
    _, P, terminal, initial = random_problem(2, 5, 3)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=6)
    reward = jnp.asarray(np.random.default_rng(1).normal(size=(5, 3)), jnp.float32)
    states = np.array([[0, 1, 2, 3, 4, 0], [4, 3, 2, 1, 0, 1]])
    actions = np.array([[0, 1, 2, 0, 1, 2], [2, 1, 0, 2, 1, 0]])
    lengths = np.array([3, 6])
    a = log_likelihood(mdp, reward, Demonstrations(states, actions, lengths))
    states[0, 3:], actions[0, 3:] = 4, 2
    b = log_likelihood(mdp, reward, Demonstrations(states, actions, lengths))
    np.testing.assert_array_equal(a, b)
    short = log_likelihood(mdp, reward, Demonstrations(states[:1, :3], actions[:1, :3], [3]))
    np.testing.assert_allclose(short, a[:1], rtol=1e-6)


def test_log_likelihood_jit_equals_eager():
    rng, P, terminal, initial = random_problem(4, 6, 3)
    demos = Demonstrations(*random_demos(rng, 6, 3, 4, 5))
    reward = jnp.asarray(rng.normal(size=(6, 3)), jnp.float32)
    for kwargs in (dict(horizon=5), dict(discount=0.95)):
        mdp = TabularMDP.from_dense(P, initial, terminal, **kwargs)
        eager = log_likelihood(mdp, reward, demos)
        jitted = jax.jit(log_likelihood)(mdp, reward, demos)
        np.testing.assert_allclose(eager, jitted, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("discounted", [False, True])
def test_vmap_over_weights_gives_the_likelihood_matrix(discounted):
    """`(N, K)` matrix from one vmapped call equals a Python loop over the K weights."""
    rng, P, terminal, initial = random_problem(8, 7, 4)
    kwargs = dict(discount=0.9) if discounted else dict(horizon=6)
    mdp = TabularMDP.from_dense(P, initial, terminal, **kwargs)
    features = Features(rng.normal(size=(7, 4, 3)))
    demos = Demonstrations(*random_demos(rng, 7, 4, 9, 6))
    weights = jnp.asarray(rng.normal(size=(5, 3)), jnp.float32)

    def ll(w):
        return log_likelihood(mdp, features.reward(w), demos)

    matrix = jax.jit(jax.vmap(ll, out_axes=1))(weights)
    assert matrix.shape == (9, 5)
    single = jax.jit(ll)
    loop = np.stack([np.asarray(single(w)) for w in weights], axis=1)
    np.testing.assert_allclose(matrix, loop, rtol=1e-5, atol=1e-4)

    def total(w):
        return ll(w).sum()

    grads = jax.jit(jax.vmap(jax.grad(total)))(weights)
    single_grad = jax.jit(jax.grad(total))
    loop_grads = np.stack([np.asarray(single_grad(w)) for w in weights])
    np.testing.assert_allclose(grads, loop_grads, rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Gradients.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("temperature", [1.0, 0.5])
@pytest.mark.usefixtures("x64")
def test_gradient_is_empirical_minus_expected_counts(seed, temperature):
    """Deterministic dynamics: grad = (empirical - expected feature counts) / temperature.

    log pi_t(a|s) = (Q_t(s,a) - V_t(s)) / temperature with Q_t(s,a) = r(s,a) + V_{t+1}(s'),
    so the sum over a full-length demonstration telescopes to
    (sum_t r(s_t, a_t) - V_0(s_0)) / temperature (a terminal step ends the sum, and
    V_T = 0), and d V_0(s_0) / d w is the expected feature count from s_0. The identity is
    exact only because s_{t+1} is a function of (s_t, a_t): with stochastic dynamics
    Q_t holds E[V_{t+1}(s')] while the telescoping needs V_{t+1} at the sampled successor,
    so each step leaves a zero-mean term E[V_{t+1}] - V_{t+1}(s_{t+1}) whose gradient does
    not vanish for a finite sample; the identity then holds only in expectation (tested in
    `test_stochastic_gradient_identity_holds_in_expectation`).
    """
    num_states, num_actions, horizon, num_demos = 9, 3, 7, 40
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions,
                                               deterministic=True, terminal_frac=0.2)
    mdp = TabularMDP.from_dense(P, initial, terminal, horizon=horizon)
    features = Features(rng.normal(size=(num_states, num_actions, 4)))
    w = jnp.asarray(rng.normal(size=4))
    logpi = solve(mdp, features.reward(w), temperature).log_policy
    demos = sample(jax.random.key(seed), mdp, logpi, num_demos=num_demos)
    # Full length: every demonstration runs to the horizon or ends by acting in a terminal.
    last = np.asarray(demos.states)[np.arange(num_demos), np.asarray(demos.lengths) - 1]
    assert np.all((np.asarray(demos.lengths) == horizon) | terminal[last])

    grad = likelihood_grad(mdp, features, w, demos, temperature)
    mask = np.asarray(demos.mask)
    phi = np.asarray(features.values)
    empirical = phi[np.asarray(demos.states), np.asarray(demos.actions)][mask].sum(0)
    starts = np.bincount(np.asarray(demos.states[:, 0]), minlength=num_states)
    visits = state_action_visitation(mdp, jnp.exp(logpi), jnp.asarray(starts, jnp.float64))
    expected = np.einsum("sa,sad->d", visits, phi)
    np.testing.assert_allclose(grad, (empirical - expected) / temperature, rtol=1e-5,
                               atol=1e-5)
    np.testing.assert_allclose(
        expected, feature_expectations(mdp, features.values, jnp.exp(logpi),
                                       jnp.asarray(starts, jnp.float64)), atol=1e-10)


@SETTINGS
@given(sizes=sizes, horizon=horizons, temperature=temperatures)
@pytest.mark.usefixtures("x64")
def test_finite_gradient_matches_dense_reference_stochastic(sizes, horizon, temperature):
    num_states, num_actions, seed = sizes
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions)
    phi = rng.normal(size=(num_states, num_actions, 3))
    w = rng.normal(size=3)
    states, actions, lengths = random_demos(rng, num_states, num_actions, 4, horizon)
    mdp = sparse_mdp(P, initial, terminal, seed, horizon=horizon)
    demos = Demonstrations(states, actions, lengths)
    features = Features(phi)
    grad = likelihood_grad(mdp, features, jnp.asarray(w), demos, temperature)
    logpi = dense_finite(P, phi @ w, terminal, horizon, temperature)[2]
    ref = dense_gradient(P, phi, terminal, logpi, states, actions, lengths, temperature)
    np.testing.assert_allclose(grad, ref, rtol=1e-5, atol=1e-5)


@jax.jit
def _per_demo_gradient_noise(mdp, features, w, demos):
    """Per-demo grad minus (empirical - expected from its start), `(N, D)`."""
    per_demo = jax.jacfwd(lambda w: log_likelihood(mdp, features.reward(w), demos))(w)
    phi = features.values
    empirical = jnp.sum(jnp.where(demos.mask[..., None], phi[demos.states, demos.actions], 0),
                        axis=1)
    policy = jnp.exp(soft_value_iteration(mdp, features.reward(w)).log_policy)
    # Expected counts from each start state: one forward pass per start (vmapped).
    from_start = jax.vmap(lambda d0: feature_expectations(mdp, phi, policy, d0))(
        jnp.eye(mdp.num_states))
    return per_demo - (empirical - from_start[demos.states[:, 0]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stochastic_gradient_identity_holds_in_expectation(seed):
    """With stochastic dynamics, grad - (empirical - expected) per demonstration is not zero,
    but it is a sum of zero-mean terms, so its mean over demonstrations is (z-test)."""
    num_states, num_actions, horizon, num_demos = 6, 3, 5, 3000
    rng, P, terminal, initial = random_problem(100 + seed, num_states, num_actions,
                                               terminal_frac=0.2)
    mdp = sparse_mdp(P, initial, terminal, seed, horizon=horizon)
    features = Features(rng.normal(size=(num_states, num_actions, 2)))
    w = jnp.asarray(rng.normal(size=2), jnp.float32)
    logpi = solve(mdp, features.reward(w), 1.0).log_policy
    demos = sample(jax.random.key(seed), mdp, logpi, num_demos=num_demos)
    noise = np.asarray(_per_demo_gradient_noise(mdp, features, w, demos))
    assert np.abs(noise).max() > 1e-2  # not an identity per demonstration
    z = noise.mean(0) / (noise.std(0) / np.sqrt(num_demos))
    assert np.all(np.abs(z) < 4.0), z


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.usefixtures("x64")
def test_discounted_gradient_matches_finite_differences(seed):
    """Implicit-diff gradient vs central differences of the dense float64 reference."""
    num_states, num_actions, discount, temperature = 6, 3, 0.9, 0.7
    rng, P, terminal, initial = random_problem(20 + seed, num_states, num_actions)
    phi = rng.normal(size=(num_states, num_actions, 3))
    w = rng.normal(size=3)
    states, actions, lengths = random_demos(rng, num_states, num_actions, 5, 6)
    mdp = TabularMDP.from_dense(P, initial, terminal, discount=discount)
    demos, features = Demonstrations(states, actions, lengths), Features(phi)

    def ref_loss(w):
        logpi = dense_discounted(P, phi @ w, terminal, discount, temperature, tol=1e-14)[2]
        return dense_log_likelihood(logpi, states, actions, lengths).sum()

    eps = 1e-5
    fd = np.array([(ref_loss(w + eps * e) - ref_loss(w - eps * e)) / (2 * eps)
                   for e in np.eye(3)])
    grad = likelihood_grad(mdp, features, jnp.asarray(w), demos, temperature)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5)
    logpi = dense_discounted(P, phi @ w, terminal, discount, temperature)[2]
    analytic = dense_gradient(P, phi, terminal, logpi, states, actions, lengths, temperature,
                              discount=discount)
    np.testing.assert_allclose(grad, analytic, rtol=1e-5, atol=1e-5)


@pytest.mark.usefixtures("x64")
def test_discounted_gradient_under_vmap_and_jit():
    rng, P, terminal, initial = random_problem(31, 5, 3)
    mdp = TabularMDP.from_dense(P, initial, terminal, discount=0.95)
    features = Features(rng.normal(size=(5, 3, 2)))
    demos = Demonstrations(*random_demos(rng, 5, 3, 4, 7))
    weights = jnp.asarray(rng.normal(size=(4, 2)))

    def loss(w):
        return log_likelihood(mdp, features.reward(w), demos, tol=1e-12).sum()

    batched = jax.jit(jax.vmap(jax.grad(loss)))(weights)
    eager = jax.grad(loss)(weights[0])
    loop = np.stack([np.asarray(likelihood_grad(mdp, features, w, demos, 1.0))
                     for w in weights])
    np.testing.assert_allclose(batched, loop, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(eager, loop[0], rtol=1e-8, atol=1e-8)
    values = np.asarray(features.values)
    for w, g in zip(np.asarray(weights), batched, strict=True):
        logpi = dense_discounted(P, values @ w, terminal, 0.95, 1.0)[2]
        ref = dense_gradient(P, values, terminal, logpi,
                             *map(np.asarray, (demos.states, demos.actions, demos.lengths)),
                             1.0, discount=0.95)
        np.testing.assert_allclose(g, ref, rtol=1e-5, atol=1e-5)


def _all_avals(jaxpr):
    """Every output aval of every equation, descending into sub-jaxprs."""
    for eqn in jaxpr.eqns:
        yield from (var.aval for var in eqn.outvars)
        for param in eqn.params.values():
            subs = param if isinstance(param, (tuple, list)) else (param,)
            for sub in subs:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from _all_avals(inner)


def test_discounted_gradient_memory_does_not_grow_with_iterations():
    """The gradient program has no scan and no array as large as the iteration count."""
    rng, P, terminal, initial = random_problem(40, 4, 2)
    mdp = TabularMDP.from_dense(P, initial, terminal, discount=0.99)
    features = Features(rng.normal(size=(4, 2, 2)))
    demos = Demonstrations(*random_demos(rng, 4, 2, 3, 5))
    iterations = 5000

    def loss(w):
        return log_likelihood(mdp, features.reward(w), demos, tol=1e-9,
                              max_iterations=iterations).sum()

    closed = jax.make_jaxpr(jax.grad(loss))(jnp.ones(2))
    assert "scan" not in str(closed)
    sizes = [int(np.prod(getattr(a, "shape", ()))) for a in _all_avals(closed.jaxpr)]
    assert max(sizes) < 100 < iterations


# ---------------------------------------------------------------------------------------------
# Numerical robustness.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs", [dict(horizon=500), dict(discount=0.999)])
@pytest.mark.parametrize("temperature", [1.0, 0.05])
def test_no_nan_or_inf_for_large_rewards_and_long_horizons(kwargs, temperature):
    """Rewards of order 1e3 (float32), 500 steps or discount 0.999: finite values and grads."""
    rng, P, terminal, initial = random_problem(7, 12, 4, terminal_frac=0.1)
    mdp = TabularMDP.from_dense(P, initial, terminal, **kwargs)
    features = Features(rng.normal(size=(12, 4, 3)))
    w = jnp.asarray(rng.normal(size=3) * 1e3, jnp.float32)
    length = 500 if "horizon" in kwargs else 50
    demos = Demonstrations(*random_demos(rng, 12, 4, 6, length))
    sol = soft_value_iteration(mdp, features.reward(w), temperature=temperature)
    for name in ("q", "v", "log_policy"):
        assert np.all(np.isfinite(getattr(sol, name))), name
    value, grad = jax.jit(jax.value_and_grad(
        lambda w: log_likelihood(mdp, features.reward(w), demos,
                                 temperature=temperature).sum()))(w)
    assert np.isfinite(value) and np.all(np.isfinite(grad))
    assert value < 0  # random actions are unlikely under a near-greedy policy
    scale = np.abs(np.asarray(sol.v)).max()
    assert scale > 1e3  # values really are large


# ---------------------------------------------------------------------------------------------
# Argument checks (issue 9, item 3): concrete values checked in NumPy, tracers untouched.
# ---------------------------------------------------------------------------------------------


def small_problem(**kwargs):
    rng, P, terminal, initial = random_problem(3, 5, 3)
    mdp = TabularMDP.from_dense(P, initial, terminal, **(kwargs or dict(horizon=4)))
    reward = jnp.asarray(rng.normal(size=(5, 3)), jnp.float32)
    demos = Demonstrations(*random_demos(rng, 5, 3, 4, 4))
    return mdp, reward, demos


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(demos=Demonstrations(np.array([[0, 5]]), np.array([[0, 0]]), np.array([2]))),
         r"demonstration states has state index 5 at \(0, 1\), but the MDP has only 5 states"),
        (dict(demos=Demonstrations(np.zeros((1, 6), int), np.zeros((1, 6), int), [6])),
         "demonstration 0 has 6 steps, more than the MDP's horizon 4"),
        (dict(temperature=-1.0), "temperature must be a finite number > 0"),
        (dict(temperature=0.0), "temperature must be a finite number > 0"),
        (dict(temperature=np.nan), "temperature must be a finite number > 0"),
        (dict(reward=jnp.zeros(6)), r"reward must have shape \(S,\) = \(5,\) or \(S, A\) = "
                                    r"\(5, 3\) for this MDP, got \(6,\)"),
        (dict(reward=jnp.zeros((5, 4))), r"got \(5, 4\)"),
        (dict(reward=np.full((5, 3), np.nan)), r"reward has a non-finite value \(nan\) at "
                                              r"index \(0, 0\)"),
        (dict(reward=np.full((5, 3), "1")), "reward must hold real numbers, got strings"),
        (dict(demos="demos"), "demos must be a Demonstrations, got str"),
        (dict(mdp="mdp"), "mdp must be a TabularMDP, got str"),
        (dict(tol=0.0), "tol must be a finite number > 0"),
        (dict(max_iterations=0), "max_iterations must be a positive integer"),
    ],
)
def test_log_likelihood_checks_its_concrete_arguments(change, message):
    mdp, reward, demos = small_problem()
    args = dict(mdp=mdp, reward=reward, demos=demos)
    kwargs = {k: v for k, v in change.items() if k not in args}
    args.update({k: v for k, v in change.items() if k in args})
    with pytest.raises(InputError, match=message):
        log_likelihood(args["mdp"], args["reward"], args["demos"], **kwargs)
    if "demos" not in change and "mdp" not in change:
        with pytest.raises(InputError, match=message):
            soft_value_iteration(args["mdp"], args["reward"], **kwargs)


def test_argument_checks_skip_tracers_and_compile_nothing_extra():
    """jit, vmap and grad still work (temperature and reward traced); a second eager call of
    the same shapes compiles nothing (the checks are NumPy)."""
    from bcirl.profiling import CompileCounter

    mdp, reward, demos = small_problem()
    eager = log_likelihood(mdp, reward, demos, temperature=0.7)
    jitted = jax.jit(lambda r, t: log_likelihood(mdp, r, demos, temperature=t))(reward, 0.7)
    np.testing.assert_allclose(jitted, eager, rtol=1e-5)
    batch = jax.vmap(lambda r: log_likelihood(mdp, r, demos))(jnp.stack([reward, 2 * reward]))
    assert batch.shape == (2, demos.num_demos)
    grad = jax.grad(lambda r: log_likelihood(mdp, r, demos).sum())(reward)
    assert np.all(np.isfinite(grad))
    # Warm up with NumPy input too (JAX compiles a staging program for a first NumPy array).
    soft_value_iteration(mdp, np.asarray(reward), temperature=0.7)
    log_likelihood(mdp, np.asarray(reward), demos, temperature=0.7)
    other = np.asarray(reward) * 2.0  # new values, same shapes
    with CompileCounter() as counter:
        log_likelihood(mdp, other, demos, temperature=0.5)
        soft_value_iteration(mdp, other, temperature=0.5)
    assert counter.compiles == 0, counter
    # A shape error under jit is still an InputError (shapes are static).
    with pytest.raises(InputError, match="reward must have shape"):
        jax.jit(lambda r: log_likelihood(mdp, r, demos))(jnp.zeros((5, 4)))


def test_log_likelihood_allows_moves_the_dynamics_cannot_make():
    """The likelihood leaves the dynamics out, so only fits refuse impossible demonstrations."""
    from bcirl.models import check_problem

    mdp = TabularMDP.from_dense(np.eye(3)[[[1, 2], [2, 0], [0, 1]]], horizon=3)
    demos = Demonstrations(np.array([[0, 0, 0]]), np.array([[0, 0, 0]]), np.array([3]))
    assert np.isfinite(log_likelihood(mdp, jnp.zeros(3), demos)).all()
    features = Features(np.ones((3, 2, 1)))
    with pytest.raises(InputError, match="a move of probability 0"):
        check_problem(mdp, features, demos)
    check_problem(mdp, features, demos, allow_impossible=True)
