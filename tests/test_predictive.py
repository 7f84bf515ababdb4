"""Uncertainty-aware prediction (issue 11, items 5-6) on a tiny three-behaviour world.

The posteriors here are fixed synthetic draws (known weights plus noise, put in the common
DataTree layout: `conftest.ThreeBehaviours`), or exact posteriors by
sampling-importance-resampling from the prior, so no test pays for NUTS: the tests are about
prediction, not sampling. One world (4x4 grid, S = 16, D = 3, horizon 8) and one set of
shapes throughout, so each compiled program is built once.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

from bcirl.inference.prediction import (
    PosteriorDraws,
    PredictionModel,
    draw_log_likelihoods,
    posterior_draws,
    predict_behaviours,
    predict_clusters,
    prediction_model,
)
from bcirl.inference.predictive import (
    posterior_predictive_demonstrations,
    predict_next_action,
    predict_occupancy,
)
from bcirl.inference.results import IRLResult
from bcirl.models import Demonstrations, InputError, log_policy
from bcirl.tasks.gridworld import expert_demonstrations

pytestmark = pytest.mark.xdist_group("three_behaviours")

PER = 10  # demonstrations per behaviour (conftest.ThreeBehaviours.per)
PRIOR_SCALE = 5.0  # conftest.ThreeBehaviours.prior_scale
SPACING = 1.0  # of the brute-force grid


@pytest.fixture(scope="module")
def world(three_behaviours):
    return three_behaviours


@pytest.fixture(scope="module")
def fitted(world):
    """The synthetic posterior's prediction for the 40 query demonstrations."""
    draws = posterior_draws(world.posterior)
    model = PredictionModel(alpha=1.0, num_demos=world.train.num_demos,
                            prior_scale=PRIOR_SCALE)
    pred = predict_behaviours(jax.random.key(0), world.mdp, world.features, world.queries,
                              draws, model)
    return world.posterior, draws, model, world.queries, world.labels, pred


def test_held_out_demos_get_their_behaviour_and_unseen_ones_a_new_behaviour(fitted):
    tree, draws, model, queries, labels, pred = fitted
    known = labels < 3
    # P(true behaviour | a learned one): every held-out demonstration above 0.9
    resp = pred.responsibilities[np.arange(len(labels)), np.minimum(labels, 2)]
    assert resp[known].min() > 0.9, resp[known]
    # with the new-behaviour option in the denominator, 0.9 on average (an 8-step
    # demonstration that wanders is sometimes fitted better by a fresh reward)
    joint = resp * (1 - pred.new_behaviour_probability)
    assert joint[known].mean() > 0.9, joint[known]
    new = pred.new_behaviour_probability
    assert new[~known].min() > new[known].max(), (new[~known], new[known].max())
    # intervals bracket the mean and are proper quantiles
    assert np.all(pred.responsibilities_low <= pred.responsibilities + 1e-12)
    assert np.all(pred.responsibilities <= pred.responsibilities_high + 1e-12)
    assert np.all(pred.new_behaviour_low <= pred.new_behaviour_high)
    assert pred.interval == (0.05, 0.95) and pred.inference == "mcmc"
    assert pred.evidence.ess.min() > 20  # the importance sampler did not collapse


def test_new_behaviour_evidence_matches_brute_force_integration(world, fitted):
    # An independent reference: the integral of the likelihood over the Gaussian prior by a
    # Riemann sum on a 3-D grid of weights (spacing 1 over +-4 prior sds; the integrand is
    # smooth and negligible outside), for one demonstration of each behaviour.
    *_, queries, labels, pred = fitted
    pick = np.array([0, PER, 2 * PER, 3 * PER, 3 * PER + 1])
    subset = queries.take(pick)
    axis = np.arange(-20.0, 20.0 + 1e-9, SPACING)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(
        len(axis), -1, 3)
    grid_draws = PosteriorDraws(grid, np.ones(grid.shape[:2]), "point")
    ll = draw_log_likelihoods(world.mdp, world.features, subset, grid_draws)  # (41, N, 41^2)
    ll = ll.transpose(1, 0, 2).reshape(len(pick), -1)
    w = grid.reshape(-1, 3)
    log_prior = -np.sum(w**2, 1) / (2 * PRIOR_SCALE**2) - 1.5 * np.log(
        2 * np.pi * PRIOR_SCALE**2)
    reference = logsumexp(ll + log_prior, axis=1) + 3 * np.log(SPACING)
    estimate = pred.evidence.log_evidence[pick]
    se = pred.evidence.relative_se[pick]
    # within 4 estimated standard errors (plus the grid's own error, well under 0.02)
    assert np.all(np.abs(estimate - reference) < 4 * se + 0.02), (estimate, reference, se)


def _sir_posterior(world, key, demos, num_prior=4096, num_draws=100):
    """Exact-in-the-limit posterior draws of one reward: prior draws resampled in
    proportion to their likelihood (sampling-importance-resampling)."""
    k_prior, k_pick = jax.random.split(key)
    prior = PRIOR_SCALE * np.asarray(jax.random.normal(k_prior, (num_prior // 256, 256, 3)))
    cand = PosteriorDraws(prior, np.ones(prior.shape[:2]), "point")
    ll = draw_log_likelihoods(world.mdp, world.features, demos, cand).sum(axis=1).ravel()
    pick = np.asarray(jax.random.categorical(k_pick, jnp.asarray(ll), shape=(num_draws,)))
    ess = np.exp(2 * logsumexp(ll) - logsumexp(2 * ll))
    return PosteriorDraws(prior.reshape(-1, 3)[pick][:, None], np.ones((num_draws, 1)),
                          "mcmc"), ess


def test_next_action_and_occupancy_intervals_cover_the_truth(world):
    # Simulation-based: true weights from the prior, 10 short training demonstrations and 10
    # prefixes (4 steps, the query state at step 4) from them, the exact posterior by SIR;
    # the 90% intervals of next-action probabilities and 3-step occupancy must cover the
    # truth about 90% of the time. The same check with draws shrunk to a fifth of their
    # spread (an over-confident posterior) must fall clearly short, so the test can fail.
    coverage = {"action": [], "occupancy": [], "action_tight": [], "occupancy_tight": []}
    sir_ess = []
    for case in range(12):
        key = jax.random.key(100 + case)
        w_true = PRIOR_SCALE * np.asarray(jax.random.normal(key, (3,)))
        reward = jnp.asarray(world.values @ w_true, jnp.float32)
        seen = expert_demonstrations(jax.random.fold_in(key, 1), world.mdp, reward, PER)
        demos = Demonstrations(seen.states[:5, :3], seen.actions[:5, :3], jnp.full(5, 3))
        full = expert_demonstrations(jax.random.fold_in(key, 2), world.mdp, reward, PER)
        prefixes = Demonstrations(full.states[:, :5], full.actions[:, :5], jnp.full(PER, 5))
        draws, ess = _sir_posterior(world, jax.random.fold_in(key, 3), demos)
        sir_ess.append(ess)
        mean = draws.weights.mean(axis=0)
        tight = draws._replace(weights=mean + 0.2 * (draws.weights - mean))
        truth_pi = np.exp(np.asarray(log_policy(world.mdp, reward)))[4, np.asarray(
            full.states[:, 4])]  # (N, A)
        # the truth as 100 identical draws: the same shapes as the posterior, so the same
        # compiled program
        same = draws._replace(weights=np.broadcast_to(w_true, draws.weights.shape))
        truth_occ = predict_occupancy(world.mdp, world.features, prefixes, same, 3).occupancy
        for name, d in (("", draws), ("_tight", tight)):
            act = predict_next_action(world.mdp, world.features, prefixes, d)
            occ = predict_occupancy(world.mdp, world.features, prefixes, d, 3)
            for kind, low, high, truth in (("action", act.low, act.high, truth_pi),
                                           ("occupancy", occ.occupancy_low,
                                            occ.occupancy_high, truth_occ)):
                live = high - low > 1e-3  # degenerate entries (unreachable states) say nothing
                inside = (low - 1e-6 <= truth) & (truth <= high + 1e-6)
                coverage[kind + name].extend(inside[live].tolist())
    rates = {k: float(np.mean(v)) for k, v in coverage.items()}
    assert min(sir_ess) > 50, sir_ess
    assert 0.8 <= rates["action"] <= 0.98, rates
    assert 0.8 <= rates["occupancy"] <= 0.98, rates
    assert rates["action_tight"] < 0.7 and rates["occupancy_tight"] < 0.7, rates


def test_point_estimate_has_no_interval_and_matches_predict_clusters(world, fitted):
    *_, model, queries, labels, _ = fitted
    fit = IRLResult(method="em", weights=world.true[:3], mixing=np.ones(3) / 3,
                    responsibilities=np.ones((30, 3)) / 3, per_demo_log_likelihood=np.zeros(30),
                    feature_names=world.features.names,
                    extras={"alpha": 1.0, "nonparametric": True, "prior_scale": PRIOR_SCALE})
    draws = posterior_draws(fit)
    assert draws.inference == "point" and draws.weights.shape == (1, 3, 3)
    model = prediction_model(fit)
    assert model == PredictionModel(alpha=1.0, num_demos=30, prior_scale=PRIOR_SCALE)
    # no DP/CRP prior (a finite EM mixture, one reward): no new-behaviour option
    assert prediction_model(dataclasses.replace(fit, extras={"alpha": 1.0, "nonparametric":
                                                             False})).alpha is None
    assert prediction_model(dataclasses.replace(fit, method="maxent")).alpha is None
    pred = predict_behaviours(jax.random.key(0), world.mdp, world.features, queries, draws,
                              model)
    old = predict_clusters(world.mdp, world.features, queries, fit.weights, fit.mixing)
    for name in ("responsibilities", "log_likelihood", "cluster_log_likelihood"):
        np.testing.assert_allclose(getattr(pred, name), old[name], rtol=1e-5, atol=1e-6)
    assert pred.responsibilities_low is None and pred.new_behaviour_low is None
    assert pred.interval is None and pred.new_behaviour_probability.shape == (4 * PER,)
    # the next action of a point estimate is the responsibility-weighted mixture of the
    # clusters' policies at the query (a NumPy computation)
    prefixes = Demonstrations(queries.states[:, :5], queries.actions[:, :5],
                              jnp.full(4 * PER, 5))
    act = predict_next_action(world.mdp, world.features, prefixes, draws)
    before = Demonstrations(queries.states[:, :4], queries.actions[:, :4],
                            jnp.full(4 * PER, 4))  # the steps before the query
    resp = predict_clusters(world.mdp, world.features, before, fit.weights,
                            fit.mixing)["responsibilities"]
    s = np.asarray(queries.states[:, 4])
    pis = np.stack([np.exp(np.asarray(log_policy(world.mdp, jnp.asarray(
        world.values @ w, jnp.float32))))[4, s] for w in fit.weights], axis=1)  # (N, K, A)
    np.testing.assert_allclose(act.probabilities, np.einsum("nk,nka->na", resp, pis),
                               atol=1e-5)
    assert act.low is None


LAPSE = 0.2


def test_a_fit_with_a_lapse_predicts_with_it(world, fitted):
    """A point fit whose extras record a lapse: `prediction_model` carries it, behaviour
    probabilities equal `predict_clusters` under it, the next action is the lapse-mixed
    policy `(1 - eps) pi + eps / A` weighted by the lapse responsibilities (NumPy), and the
    new-behaviour evidence (modified Newton start) matches brute-force integration of the
    lapse likelihood over the prior."""
    *_, queries, labels, _ = fitted
    fit = IRLResult(method="em", weights=world.true[:3], mixing=np.ones(3) / 3,
                    responsibilities=np.ones((30, 3)) / 3, per_demo_log_likelihood=np.zeros(30),
                    feature_names=world.features.names,
                    extras={"alpha": 1.0, "nonparametric": True, "prior_scale": PRIOR_SCALE,
                            "lapse": LAPSE})
    draws, model = posterior_draws(fit), prediction_model(fit)
    assert model.lapse == LAPSE
    with pytest.raises(InputError, match="lapse must be a probability"):
        prediction_model(dataclasses.replace(fit, extras={**fit.extras, "lapse": 1.0}))
    pred = predict_behaviours(jax.random.key(0), world.mdp, world.features, queries, draws,
                              model)
    old = predict_clusters(world.mdp, world.features, queries, fit.weights, fit.mixing,
                           lapse=LAPSE)
    plain = predict_clusters(world.mdp, world.features, queries, fit.weights, fit.mixing)
    assert np.abs(old["log_likelihood"] - plain["log_likelihood"]).max() > 0.1
    for name in ("responsibilities", "log_likelihood", "cluster_log_likelihood"):
        np.testing.assert_allclose(getattr(pred, name), old[name], rtol=1e-5, atol=1e-6)
    prefixes = Demonstrations(queries.states[:, :5], queries.actions[:, :5],
                              jnp.full(4 * PER, 5))
    act = predict_next_action(world.mdp, world.features, prefixes, draws, lapse=LAPSE)
    before = Demonstrations(queries.states[:, :4], queries.actions[:, :4],
                            jnp.full(4 * PER, 4))
    resp = predict_clusters(world.mdp, world.features, before, fit.weights, fit.mixing,
                            lapse=LAPSE)["responsibilities"]
    s = np.asarray(queries.states[:, 4])
    num_actions = world.mdp.num_actions
    pis = np.stack([(1 - LAPSE) * np.exp(np.asarray(log_policy(world.mdp, jnp.asarray(
        world.values @ w, jnp.float32))))[4, s] + LAPSE / num_actions
        for w in fit.weights], axis=1)  # (N, K, A)
    np.testing.assert_allclose(act.probabilities, np.einsum("nk,nka->na", resp, pis),
                               atol=1e-5)
    # the evidence of a new behaviour, against a Riemann sum as in the test above
    pick = np.array([0, PER, 3 * PER])
    axis = np.arange(-20.0, 20.0 + 1e-9, SPACING)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(
        len(axis), -1, 3)
    grid_draws = PosteriorDraws(grid, np.ones(grid.shape[:2]), "point")
    ll = draw_log_likelihoods(world.mdp, world.features, queries.take(pick), grid_draws,
                              lapse=LAPSE).transpose(1, 0, 2).reshape(len(pick), -1)
    w = grid.reshape(-1, 3)
    log_prior = -np.sum(w**2, 1) / (2 * PRIOR_SCALE**2) - 1.5 * np.log(
        2 * np.pi * PRIOR_SCALE**2)
    reference = logsumexp(ll + log_prior, axis=1) + 3 * np.log(SPACING)
    estimate, se = pred.evidence.log_evidence[pick], pred.evidence.relative_se[pick]
    assert np.all(np.isfinite(estimate)) and pred.evidence.ess[pick].min() > 20
    assert np.all(np.abs(estimate - reference) < 4 * se + 0.02), (estimate, reference, se)


def test_posterior_predictive_replicas(world, fitted):
    tree, draws, *_ = fitted
    out = posterior_predictive_demonstrations(jax.random.key(3), world.mdp, world.features,
                                              draws, PER, num_replicas=3)
    again = posterior_predictive_demonstrations(jax.random.key(3), world.mdp, world.features,
                                                draws, PER, num_replicas=3)
    np.testing.assert_array_equal(out.demos.states, again.demos.states)
    assert out.demos.states.shape == (3 * PER, 8) and out.replica.tolist() == \
        np.repeat(np.arange(3), PER).tolist()
    # each trajectory ends nearer its own cluster's corner than the others, on average
    final = np.asarray(out.demos.states[:, -1])
    closeness = world.values[final]  # (R * N, 3)
    assert np.mean(np.argmax(closeness, axis=1) == out.cluster) > 0.8


def test_bad_input_is_named(world, fitted):
    tree, draws, model, queries, *_ = fitted
    with pytest.raises(InputError, match="before the horizon"):
        predict_next_action(world.mdp, world.features, queries, draws,
                            query_states=np.zeros(4 * PER, int),
                            query_steps=np.full(4 * PER, 8))
    with pytest.raises(InputError, match="interval"):
        predict_behaviours(jax.random.key(0), world.mdp, world.features, queries, draws,
                           model, interval=(0.9, 0.1))
    with pytest.raises(InputError, match="posterior group"):
        posterior_draws({"nothing": 1})
    with pytest.raises(InputError, match="num_steps"):
        predict_occupancy(world.mdp, world.features, queries, draws, 0)


@pytest.mark.parametrize("temperature", [0, -1.0, float("nan"), float("inf"), True, "1"])
def test_a_bad_temperature_is_refused_by_name(world, fitted, temperature):
    queries = fitted[3]
    with pytest.raises(InputError, match="temperature must be a finite number > 0"):
        predict_next_action(world.mdp, world.features, queries, fitted[1],
                            query_states=np.zeros(4 * PER, int),
                            query_steps=np.zeros(4 * PER, int), temperature=temperature)
    with pytest.raises(InputError, match="temperature must be a finite number > 0"):
        predict_occupancy(world.mdp, world.features, queries, fitted[1], 3,
                          temperature=temperature)
