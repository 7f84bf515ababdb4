"""The epsilon-Boltzmann (lapse) likelihood: `log((1 - eps) pi(a|s) + eps / A)` per step.

Checked against the dense NumPy soft-Bellman reference of `test_soft_bellman`, against the
identity its gradient must satisfy, and through the fits that take it (MaxEnt, EM,
prediction), with its bad values refused by name.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st
from test_soft_bellman import (
    mdp_and_log_policy,
    random_demos,
    random_problem,
    sparse_mdp,
)

from bcirl.inference import fit_em, fit_maxent, fit_nuts, fit_svi
from bcirl.inference._new_behaviour import new_behaviour_evidence
from bcirl.inference.comparison import held_out_log_density
from bcirl.inference.evidence import partition_evidence
from bcirl.inference.prediction import PosteriorDraws, draw_log_likelihoods, predict_clusters
from bcirl.models import Demonstrations, Features, InputError, TabularMDP, log_likelihood
from bcirl.models.sampling import sample_demonstrations
from bcirl.models.soft_bellman import lapsed_log_policy, soft_value_iteration
from bcirl.tasks.gridworld import grid_mdp

# the module's fixtures (the lapsing experts' data, one EM fit) are built once, on one worker
pytestmark = pytest.mark.xdist_group("lapse")


@functools.partial(jax.jit, static_argnames=("lapse",))
def likelihood(mdp, reward, demos, temperature, lapse):
    return log_likelihood(mdp, reward, demos, temperature=temperature, tol=1e-12, lapse=lapse)


def dense_lapse_log_likelihood(logpi, states, actions, lengths, lapse):
    """`sum_t log((1 - lapse) pi_t(a_t|s_t) + lapse / A)`, one step at a time."""
    num_actions = logpi.shape[-1]
    out = np.zeros(len(lengths))
    for n in range(len(lengths)):
        for t in range(lengths[n]):
            table = logpi[t] if logpi.ndim == 3 else logpi
            p = np.exp(table[states[n, t], actions[n, t]])
            out[n] += np.log((1 - lapse) * p + lapse / num_actions)
    return out


@pytest.mark.parametrize("lapse", [1e-4, 0.05, 0.5, 0.99])
@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), horizon=st.sampled_from([1, 5]),
       discounted=st.booleans(), temperature=st.sampled_from([1.0, 0.3]))
@pytest.mark.usefixtures("x64")
def test_lapse_likelihood_matches_dense_reference(lapse, seed, horizon, discounted,
                                                  temperature):
    num_states, num_actions = 6, 3
    rng, P, terminal, initial = random_problem(seed, num_states, num_actions)
    R = rng.normal(size=(num_states, num_actions)) * 3
    states, actions, lengths = random_demos(rng, num_states, num_actions, 5, horizon)
    demos = Demonstrations(states, actions, lengths)
    mdp, logpi = mdp_and_log_policy(P, R, terminal, initial, seed, horizon, temperature,
                                    discounted)
    ll = likelihood(mdp, jnp.asarray(R), demos, temperature, lapse)
    np.testing.assert_allclose(
        ll, dense_lapse_log_likelihood(logpi, states, actions, lengths, lapse),
        rtol=1e-7, atol=1e-9)


@pytest.mark.usefixtures("x64")
def test_the_lapse_likelihood_tends_to_the_boltzmann_one_and_lapse_zero_is_it():
    """The first-order term at 0: a small lapse eps moves each step's log-probability by
    `log(1 - eps + eps / (A pi)) ~ eps (1 / (A pi) - 1)`; a lapse of 0 returns the
    log-policy itself (no extra operation in the program), and the smallest positive float
    is a valid lapse (log(eps) - log(A), not log(eps / A), which would be log 0)."""
    rng, P, terminal, initial = random_problem(3, 6, 3)
    mdp = sparse_mdp(P, initial, terminal, 3, horizon=4)
    states, actions, lengths = random_demos(rng, 6, 3, 5, 4)
    demos = Demonstrations(states, actions, lengths)
    reward = jnp.asarray(rng.normal(size=(6, 3)))
    eps = 1e-7
    change = np.asarray(log_likelihood(mdp, reward, demos, lapse=eps)) - np.asarray(
        log_likelihood(mdp, reward, demos))
    logpi = np.asarray(soft_value_iteration(mdp, reward).log_policy)
    first_order = [sum(eps * (np.exp(-logpi[t, states[n, t], actions[n, t]]) / 3 - 1)
                       for t in range(lengths[n])) for n in range(len(lengths))]
    np.testing.assert_allclose(change, first_order, rtol=1e-3, atol=1e-13)
    assert lapsed_log_policy(reward, 0.0, 3) is reward
    assert np.all(np.isfinite(lapsed_log_policy(reward, 5e-324, 3)))


@pytest.mark.parametrize("discounted", [False, True])
@pytest.mark.usefixtures("x64")
def test_lapse_gradient_is_the_non_lapse_posterior_weighted_policy_gradient(discounted):
    """d/dw log((1 - eps) pi + eps / A) = rho * d/dw log pi, with rho = (1 - eps) pi /
    ((1 - eps) pi + eps / A) the posterior probability that the step was not a lapse. The
    right side is built from the full `(T, S, A)` policy of `soft_value_iteration` (another
    code path than the likelihood's scan) and its Jacobian."""
    lapse, seed = 0.2, 5
    rng, P, terminal, initial = random_problem(seed, 7, 3)
    kw = dict(discount=0.8) if discounted else dict(horizon=5)
    mdp = TabularMDP.from_dense(P, initial, terminal, **kw)
    features = Features(rng.normal(size=(7, 3, 4)))
    states, actions, lengths = random_demos(rng, 7, 3, 6, 5)
    demos = Demonstrations(states, actions, lengths)
    w = jnp.asarray(rng.normal(size=4))

    def total(v):
        return log_likelihood(mdp, features.reward(v), demos, lapse=lapse, tol=1e-12).sum()

    def logpi_of(v):
        return soft_value_iteration(mdp, features.reward(v), tol=1e-12).log_policy

    logpi, dlogpi = np.asarray(logpi_of(w)), np.asarray(jax.jacrev(logpi_of)(w))
    expected = np.zeros(4)
    for n in range(len(lengths)):
        for t in range(lengths[n]):
            idx = (t, states[n, t], actions[n, t]) if not discounted else (states[n, t],
                                                                           actions[n, t])
            p = (1 - lapse) * np.exp(logpi[idx])
            expected += p / (p + lapse / 3) * dlogpi[idx]
    np.testing.assert_allclose(jax.grad(total)(w), expected, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("lapse, message", [
    (-0.1, r"lapse must be a probability in \[0, 1\)"),
    (1.0, "at 1 the demonstrations say nothing about the reward"),
    (float("nan"), r"lapse must be a probability in \[0, 1\)"),
    (float("inf"), r"lapse must be a probability in \[0, 1\)"),
    (1.5, r"lapse must be a probability in \[0, 1\)"),
    ("0.1", "lapse must be a probability"),
    (True, "lapse must be"),
    (np.array([0.1, 0.2]), "lapse must be"),
])
def test_bad_lapse_is_refused_by_name(lapse, message):
    rng, P, terminal, initial = random_problem(0, 4, 2)
    mdp = sparse_mdp(P, initial, terminal, 0, horizon=3)
    demos = Demonstrations(*random_demos(rng, 4, 2, 2, 3))
    features = Features(rng.normal(size=(4, 2, 2)))
    with pytest.raises(InputError, match=message):
        log_likelihood(mdp, jnp.zeros(4), demos, lapse=lapse)
    with pytest.raises(InputError, match=message):
        fit_maxent(mdp, features, demos, lapse=lapse)
    with pytest.raises(InputError, match=message):
        fit_em(jax.random.key(0), mdp, features, demos, lapse=lapse)
    with pytest.raises(InputError, match=message):
        lapsed_log_policy(jnp.zeros((4, 2)), lapse, 2)
    with pytest.raises(InputError, match=message):
        new_behaviour_evidence(jax.random.key(0), mdp, features, demos, lapse=lapse)
    draws = PosteriorDraws(np.zeros((1, 1, 2)), np.ones((1, 1)), "point")
    with pytest.raises(InputError, match=message):
        draw_log_likelihoods(mdp, features, demos, draws, lapse=lapse)


def test_lapse_needs_the_causal_likelihood():
    rng, P, terminal, initial = random_problem(0, 4, 2)
    mdp = sparse_mdp(P, initial, terminal, 0, horizon=3)
    demos = Demonstrations(*random_demos(rng, 4, 2, 2, 3))
    with pytest.raises(InputError, match="causal likelihood only"):
        log_likelihood(mdp, jnp.zeros(4), demos, lapse=0.1, causal=False)
    with pytest.raises(InputError, match="causal model only"):
        fit_maxent(mdp, Features(np.ones((4, 2, 1))), demos, lapse=0.1, model="trajectory")


@pytest.fixture(scope="module")
def lapsing_experts():
    """A 5x5 gridworld whose experts take a uniformly random action 30% of the time, and
    data sets from two of its rewards (goal corners apart)."""
    mdp = grid_mdp(5, 5, horizon=12)
    num_actions = mdp.num_actions
    rng = np.random.default_rng(0)
    state_features = rng.normal(size=(25, 4))
    features = Features(np.repeat(state_features[:, None, :], num_actions, axis=1))
    truths = [rng.normal(size=features.num_features) * 2 for _ in range(2)]
    sets = []
    for i, w in enumerate(truths):
        logpi = soft_value_iteration(mdp, features.reward(jnp.asarray(w))).log_policy
        lapsed = lapsed_log_policy(logpi, 0.3, num_actions)
        sets.append(sample_demonstrations(jax.random.key(i), mdp, lapsed, num_demos=150))
    return mdp, features, truths, sets


def _correlation(a, b):
    return float(np.corrcoef(np.ravel(a), np.ravel(b))[0, 1])


def test_maxent_with_the_true_lapse_recovers_the_reward_better(lapsing_experts):
    """Demonstrations of a 30%-lapsing expert: the lapse-aware fit's weights are closer to the
    truth (correlation and scale) than the Boltzmann fit's, which explains the random steps by
    a flatter reward."""
    mdp, features, truths, sets = lapsing_experts
    aware = fit_maxent(mdp, features, sets[0], lapse=0.3)
    naive = fit_maxent(mdp, features, sets[0])
    truth = truths[0]
    assert aware.extras["lapse"] == 0.3 and naive.extras["lapse"] == 0.0
    assert _correlation(aware.weights, truth) > _correlation(naive.weights, truth)
    err_aware = np.linalg.norm(aware.weights[0] - truth)
    err_naive = np.linalg.norm(naive.weights[0] - truth)
    assert err_aware < 0.7 * err_naive, (err_aware, err_naive)
    # the reported per-demonstration log-likelihood is the lapse likelihood at the fit
    np.testing.assert_allclose(
        aware.per_demo_log_likelihood,
        log_likelihood(mdp, features.reward(jnp.asarray(aware.weights[0])), sets[0],
                       lapse=0.3), rtol=1e-5)


@pytest.fixture(scope="module")
def lapse_em_fit(lapsing_experts):
    mdp, features, _, sets = lapsing_experts
    demos = Demonstrations.concatenate([sets[0].take(np.arange(30)),
                                        sets[1].take(np.arange(30))])
    fit = fit_em(jax.random.key(1), mdp, features, demos, max_clusters=4, restarts=1,
                 max_iterations=20, min_iterations=10, refine_rounds=0, lapse=0.3,
                 prior_scale=5.0)
    return demos, fit


def test_em_with_a_lapse_uses_it_everywhere_it_reports(lapsing_experts, lapse_em_fit):
    """EM's reported responsibilities and per-demonstration log-likelihoods are those of the
    lapse likelihood at its clusters (`predict_clusters` with the same lapse), not of the
    Boltzmann one; the Laplace evidence of a partition depends on the lapse."""
    mdp, features, _, _ = lapsing_experts
    demos, fit = lapse_em_fit
    assert fit.extras["lapse"] == 0.3
    again = predict_clusters(mdp, features, demos, fit.weights, fit.mixing, lapse=0.3)
    np.testing.assert_allclose(fit.per_demo_log_likelihood, again["log_likelihood"],
                               rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(fit.responsibilities, again["responsibilities"], atol=1e-4)
    boltzmann = predict_clusters(mdp, features, demos, fit.weights, fit.mixing)
    assert np.abs(boltzmann["log_likelihood"] - again["log_likelihood"]).max() > 1.0
    np.testing.assert_allclose(fit.predict(mdp, features, demos)["log_likelihood"],
                               again["log_likelihood"], rtol=1e-6)
    # K-fold's held-out density scores under the refit's own lapse
    np.testing.assert_allclose(held_out_log_density(fit, mdp, features, demos),
                               again["log_likelihood"], rtol=1e-5, atol=1e-4)
    # the M-step and polish maximised the lapse objective: its gradient at the reported
    # weights is near 0, the Boltzmann objective's is not
    def gradient(w, r, lapse):
        def objective(v):
            ll = log_likelihood(mdp, features.reward(v), demos, lapse=lapse)
            return jnp.sum(r * ll) - jnp.sum(v**2) / (2 * 5.0**2)
        return np.linalg.norm(jax.grad(objective)(jnp.asarray(w, jnp.float32)))

    for k in range(fit.num_clusters):
        r = jnp.asarray(fit.responsibilities[:, k], jnp.float32)
        aware, plain = gradient(fit.weights[k], r, 0.3), gradient(fit.weights[k], r, 0.0)
        assert aware < 0.1 * plain, (k, aware, plain)
    labels = np.repeat([0, 1], 30)
    with_lapse = partition_evidence(mdp, features, demos, labels, max_clusters=4,
                                    prior_scale=5.0, lapse=0.3)
    without = partition_evidence(mdp, features, demos, labels, max_clusters=4,
                                 prior_scale=5.0)
    # the data were made with lapses: their evidence is higher under the lapse model
    assert with_lapse.score > without.score + 10, (with_lapse.score, without.score)


def test_svi_with_a_lapse_reports_the_lapse_likelihood(lapsing_experts, lapse_em_fit):
    """SVI from the lapse EM fit: its reported log-likelihoods are the lapse likelihood's at
    its clusters; a start fitted under another lapse is refused by name."""
    mdp, features, _, _ = lapsing_experts
    demos, em = lapse_em_fit
    svi = fit_svi(jax.random.key(2), mdp, features, demos, max_clusters=4, init=em,
                  prior_scale=5.0, lapse=0.3, num_steps=30, vi_steps=30, num_samples=8)
    assert svi.extras["lapse"] == 0.3
    again = predict_clusters(mdp, features, demos, svi.weights, svi.mixing, lapse=0.3)
    np.testing.assert_allclose(svi.per_demo_log_likelihood, again["log_likelihood"],
                               rtol=1e-4, atol=1e-3)
    with pytest.raises(InputError, match="init was fitted with lapse=0.3, but this fit has "
                                         "lapse=0.0"):
        fit_svi(jax.random.key(2), mdp, features, demos, max_clusters=4, init=em,
                prior_scale=5.0, num_steps=30, vi_steps=30, num_samples=8)


def test_nuts_samples_the_lapse_posterior(lapsing_experts, lapse_em_fit):
    """`fit_nuts(model="bayes", lapse=...)`: the log joint density the sampler moved on
    (`sample_stats.lp`) and the pointwise log-likelihoods it stores are the lapse model's at
    its draws (the prior `N(0, 5^2)` plus the summed lapse likelihood); a start fitted under
    another lapse is refused by name before any sampling."""
    mdp, features, _, sets = lapsing_experts
    demos = sets[0].take(np.arange(20))
    fit = fit_nuts(jax.random.key(3), mdp, features, demos, model="bayes", lapse=0.3,
                   prior_scale=5.0, num_chains=1, num_warmup=20, num_samples=4)
    assert fit.extras["lapse"] == 0.3
    tree = fit.to_arviz()
    w = np.asarray(tree["posterior"]["weights"]).reshape(-1, features.num_features)
    pointwise = np.asarray(tree["log_likelihood"]["demonstrations"]).reshape(len(w), -1)
    lp = np.asarray(tree["sample_stats"]["lp"]).reshape(-1)
    for draw in (0, len(w) - 1):
        ll = np.asarray(log_likelihood(
            mdp, features.reward(jnp.asarray(w[draw], jnp.float32)), demos, lapse=0.3))
        np.testing.assert_allclose(pointwise[draw], ll, rtol=1e-4, atol=1e-3)
        log_prior = scipy.stats.norm(0.0, 5.0).logpdf(w[draw]).sum()
        np.testing.assert_allclose(lp[draw], log_prior + ll.sum(), rtol=1e-4, atol=1e-2)
    _, em = lapse_em_fit
    with pytest.raises(InputError, match="init was fitted with lapse=0.3"):
        fit_nuts(jax.random.key(3), mdp, features, demos, model="dp", init=em,
                 max_clusters=4, num_chains=1, num_warmup=2, num_samples=2)
