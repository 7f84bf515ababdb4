"""An inferred rationality temperature (issue 11, item 1): `temperature_scale` in the NumPyro
programs, `fit_nuts`, prediction and the command line.

The likelihood depends on `weights / temperature` only (the soft-Bellman policy is
homogeneous); the tests check that identity against the dense NumPy reference, the sampler's
log joint against one written out by hand (priors, the log-transform's Jacobian and the
likelihood at `w / T`), calibration by SBC of the joint (weights, temperature) model, and that
prediction from the draws reproduces the fit's own per-demonstration densities.
"""

from __future__ import annotations

import functools
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpyro.handlers import seed, trace
from scipy import stats
from scipy.special import logsumexp
from test_soft_bellman import mdp_and_log_policy, random_demos, random_problem

from bcirl.cli import main
from bcirl.inference import fit_nuts
from bcirl.inference.comparison import held_out_log_density
from bcirl.inference.prediction import (
    PosteriorDraws,
    draw_log_likelihoods,
    new_behaviour_evidence,
    posterior_draws,
    predict_behaviours,
    prediction_model,
)
from bcirl.models import Demonstrations, InputError, bayesian_irl, log_likelihood, save_mdp
from bcirl.outputs import write_json
from bcirl.tasks import colour_gridworld
from bcirl.tasks.gridworld import expert_demonstrations

# the module's world and fit are built once, on one worker
pytestmark = pytest.mark.xdist_group("temperature")

PRIOR_SCALE = 1.0
TEMPERATURE_SCALE = 0.5
#: the fixture's prior median of the temperature (not 1, so that a missing T0 factor shows)
T0 = 0.5


@functools.partial(jax.jit, static_argnames=("lapse",))
def likelihood(mdp, reward, demos, temperature, lapse):
    return log_likelihood(mdp, reward, demos, temperature=temperature, tol=1e-12, lapse=lapse)


@settings(max_examples=8, deadline=None)
@given(seed_=st.integers(0, 2**31 - 1), discounted=st.booleans(),
       temperature=st.sampled_from([0.2, 0.7, 3.0]), lapse=st.sampled_from([0.0, 0.1]))
@pytest.mark.usefixtures("x64")
def test_the_likelihood_depends_on_the_reward_over_the_temperature(seed_, discounted,
                                                                   temperature, lapse):
    """`log p(demo | r, T) = log p(demo | r / T, 1)`, and both equal the dense reference."""
    num_states, num_actions, horizon = 6, 3, 5
    rng, P, terminal, initial = random_problem(seed_, num_states, num_actions)
    R = rng.normal(size=(num_states, num_actions)) * 2
    demos = Demonstrations(*random_demos(rng, num_states, num_actions, 5, horizon))
    mdp, logpi = mdp_and_log_policy(P, R / temperature, terminal, initial, seed_, horizon,
                                    1.0, discounted)
    at_t = likelihood(mdp, jnp.asarray(R), demos, temperature, lapse)
    at_one = likelihood(mdp, jnp.asarray(R / temperature), demos, 1.0, lapse)
    np.testing.assert_allclose(at_t, at_one, rtol=1e-9, atol=1e-9)
    table = logpi if logpi.ndim == 3 else np.broadcast_to(logpi, (horizon,) + logpi.shape)
    steps = np.arange(horizon)[None] < np.asarray(demos.lengths)[:, None]
    p = np.exp(table[np.arange(horizon)[None], np.asarray(demos.states),
                     np.asarray(demos.actions)])
    dense = np.where(steps, np.log((1 - lapse) * p + lapse / num_actions), 0.0).sum(axis=1)
    np.testing.assert_allclose(at_t, dense, rtol=1e-7, atol=1e-9)


def _world():
    return colour_gridworld(4, 4, regions={"red": (0, 3, 1, 4), "yellow": (1, 0, 3, 4)},
                            horizon=8)


@pytest.fixture(scope="module")
def tempered_fit():
    """A one-reward NUTS fit with the temperature inferred (prior median T0 = 0.5), on
    demonstrations of a known reward at temperature 0.5 (2 chains, 200 + 200 iterations)."""
    task = _world()
    phi = np.asarray(task.features.values)[:, 0, :]
    demos = expert_demonstrations(jax.random.key(7), task.mdp,
                                  (phi @ np.array([1.5, -1.0]) / 0.5).astype(np.float32), 30)
    fit = fit_nuts(jax.random.key(8), task.mdp, task.features, demos, model="bayes",
                   num_chains=2, num_warmup=200, num_samples=200, prior_scale=PRIOR_SCALE,
                   temperature=T0, temperature_scale=TEMPERATURE_SCALE, progress_bar=False)
    return task, demos, fit


def test_the_sampler_targets_the_joint_of_weights_and_temperature(tempered_fit):
    """Each draw's recorded log joint (`sample_stats.lp`, unconstrained space) is the sum,
    written out here, of the weights' Gaussian prior, the temperature's log-normal prior, the
    log-transform's Jacobian `log T` and the likelihood of the demonstrations at `w / T`."""
    task, demos, fit = tempered_fit
    post, stats_ = fit.posterior["posterior"], fit.posterior["sample_stats"]
    weights = post["weights"].values[:, :, 0]  # (C, S, D)
    temperature = post["temperature"].values  # (C, S)
    lp = stats_["lp"].values
    picks = [(0, 0), (0, 57), (1, 111), (1, 199)]
    for c, s in picks:
        w, t = weights[c, s], temperature[c, s]
        reward = task.features.reward(jnp.asarray(w / t, jnp.float32))
        ll = float(np.sum(log_likelihood(task.mdp, reward, demos)))
        expected = (stats.norm.logpdf(w, 0.0, PRIOR_SCALE).sum()
                    + stats.lognorm.logpdf(t, TEMPERATURE_SCALE, scale=T0) + math.log(t) + ll)
        np.testing.assert_allclose(lp[c, s], expected, rtol=2e-5, atol=2e-3)
    # the tree's identified weights are the draws' w * T0 / T (T0, the prior median)
    scaled = weights * T0 / temperature[..., None]
    np.testing.assert_allclose(post["scaled_weights"].values[:, :, 0], scaled, rtol=1e-6)
    np.testing.assert_allclose(fit.weights[0], scaled.mean(axis=(0, 1)), rtol=1e-6)
    assert fit.extras["temperature_scale"] == TEMPERATURE_SCALE
    assert fit.extras["temperature_r_hat"] > 0 and np.isfinite(fit.extras["temperature_mean"])


def test_prediction_from_the_draws_reproduces_the_fits_own_densities(tempered_fit, tmp_path):
    """Prediction scores a draw through its scaled weights at the fixed temperature T0;
    on the training demonstrations it must give the fit's log pointwise predictive density,
    and so must the draws read back from netCDF, and the held-out density of K-fold (which
    reads T0 from the fit). The raw draws at T0 would not."""
    task, demos, fit = tempered_fit
    model = prediction_model(fit)
    assert model.temperature == T0
    np.testing.assert_allclose(held_out_log_density(fit, task.mdp, task.features, demos,
                                                    max_draws=400),
                               fit.per_demo_log_likelihood, rtol=1e-5, atol=1e-4)
    for source in (fit, _round_trip(fit.posterior, tmp_path / "posterior.nc")):
        draws = posterior_draws(source, max_draws=400)
        pred = predict_behaviours(jax.random.key(0), task.mdp, task.features, demos, draws,
                                  model)
        np.testing.assert_allclose(pred.log_likelihood, fit.per_demo_log_likelihood,
                                   rtol=1e-5, atol=1e-4)
    raw_weights = fit.posterior["posterior"]["weights"].values
    raw = PosteriorDraws(raw_weights.reshape((-1,) + raw_weights.shape[2:]),
                         np.ones((raw_weights.shape[0] * raw_weights.shape[1], 1)), "mcmc")
    raw_pred = predict_behaviours(jax.random.key(0), task.mdp, task.features, demos, raw, model)
    assert np.abs(raw_pred.log_likelihood - fit.per_demo_log_likelihood).max() > 0.05


def _round_trip(tree, path):
    import xarray

    tree.to_netcdf(path)
    return xarray.open_datatree(path).load()


#: the mixtures' fits: T0 = 0.5 (the weights' prior sd 1 is then 2 in w / T), demonstrations
#: of w / T = (3, -3) at T = 1, queries of it and of an unseen (-3, 3)
MIXTURE_T0 = 0.5


@pytest.mark.parametrize("model", ["mixture", "dp"])
def test_mixtures_infer_the_temperature_and_a_dp_predicts_a_new_behaviour(model, tmp_path):
    """Both mixtures sample the temperature; the DP's new-behaviour option integrates the base
    measure at each draw's own temperature: the unseen behaviour's demonstrations get it,
    the seen one's do not, and the command line writes it."""
    task = _world()
    phi = np.asarray(task.features.values)[:, 0, :]

    def demos_of(weights, key, n):
        return expert_demonstrations(jax.random.key(key), task.mdp,
                                     (phi @ np.array(weights)).astype(np.float32), n)

    demos = demos_of([3.0, -3.0], 3, 10)
    fit = fit_nuts(jax.random.key(4), task.mdp, task.features, demos, model=model,
                   max_clusters=2, num_chains=1, num_warmup=50, num_samples=50,
                   temperature=MIXTURE_T0, temperature_scale=0.3, progress_bar=False)
    post = fit.posterior["posterior"]
    assert post["temperature"].shape == (1, 50)
    np.testing.assert_allclose(post["scaled_weights"].values,
                               post["weights"].values * MIXTURE_T0
                               / post["temperature"].values[..., None, None], rtol=1e-6)
    prediction = prediction_model(fit)
    assert prediction.temperature == MIXTURE_T0
    draws = posterior_draws(fit)
    np.testing.assert_array_equal(draws.temperatures, post["temperature"].values.ravel())
    broken = fit.to_arviz().copy(deep=True)
    broken["posterior"] = broken["posterior"].to_dataset().drop_vars("temperature")
    with pytest.raises(InputError, match="scaled_weights but no temperature"):
        posterior_draws(broken)
    pred = predict_behaviours(jax.random.key(0), task.mdp, task.features, demos, draws,
                              prediction)
    # The DP's draws keep only its occupied slots (mixing renormalised), while the fit's
    # pointwise density also counts the emptied slot's small share (measured: 0.05-0.09 nats
    # here); the mixture keeps both slots.
    np.testing.assert_allclose(pred.log_likelihood, fit.per_demo_log_likelihood, rtol=1e-5,
                               atol=1e-4 if model == "mixture" else 0.15)
    np.testing.assert_allclose(pred.responsibilities.sum(axis=1), 1.0, rtol=1e-6)
    if model == "mixture":
        assert prediction.alpha is None and pred.new_behaviour_probability is None
        return
    queries = Demonstrations.concatenate([demos_of([3.0, -3.0], 10, 5),
                                          demos_of([-3.0, 3.0], 9, 5)])
    pred = predict_behaviours(jax.random.key(0), task.mdp, task.features, queries, draws,
                              prediction)
    # each draw's evidence is the base measure's at that draw's temperature, row by row
    evidence = new_behaviour_evidence(jax.random.key(0), task.mdp, task.features, queries,
                                      prior_scale=PRIOR_SCALE, temperature=draws.temperatures)
    np.testing.assert_array_equal(pred.evidence.log_evidence, evidence.log_evidence)
    # P(new) per draw by hand: alpha Z_m against N sum_k pi_mk p(demo | w_mk T0 / T_m at T0)
    ll = draw_log_likelihoods(task.mdp, task.features, queries, draws, MIXTURE_T0)
    learned = np.log(10) + logsumexp(np.log(draws.mixing)[:, None] + ll, axis=-1)
    new = 1 / (1 + np.exp(learned - (np.log(prediction.alpha) + evidence.log_evidence)))
    np.testing.assert_allclose(pred.new_behaviour_probability, new.mean(axis=0), rtol=1e-5)
    # Measured: 0.010-0.025 for the seen behaviour, 0.997-1.0 for the unseen one.
    assert pred.new_behaviour_probability[:5].max() < 0.1
    assert pred.new_behaviour_probability[5:].min() > 0.9
    # The command line: the fit folder as `bcirl fit` writes it, then `bcirl predict`.
    folder = tmp_path / "fit"
    folder.mkdir()
    write_json(folder / "summary.json", fit.summary())
    save_mdp(folder / "mdp.npz", task.mdp, task.features)
    fit.to_arviz().to_netcdf(folder / "posterior.nc")
    queries.save(tmp_path / "queries.npz")
    assert main(["predict", "--fit", str(folder), "--demos", str(tmp_path / "queries.npz"),
                 "--out", str(tmp_path / "pred")]) == 0
    written = json.loads((tmp_path / "pred" / "prediction.json").read_text())
    assert len(written["new_behaviour_probability"]) == 10
    assert max(written["new_behaviour_probability"][:5]) < 0.1
    assert min(written["new_behaviour_probability"][5:]) > 0.9
    # per demonstration: the evidence averaged over the draws, the smallest ESS, largest error
    np.testing.assert_allclose(written["new_behaviour_log_evidence"],
                               logsumexp(evidence.log_evidence, axis=0) - np.log(50),
                               rtol=1e-4)
    np.testing.assert_allclose(written["new_behaviour_evidence_ess"], evidence.ess.min(axis=0),
                               rtol=1e-5)
    np.testing.assert_allclose(written["new_behaviour_evidence_relative_se"],
                               evidence.relative_se.max(axis=0), rtol=1e-5)


def test_the_new_behaviour_evidence_at_several_temperatures_is_the_integral_at_each():
    """`new_behaviour_evidence` at an array of temperatures (one likelihood evaluation per
    importance draw, at the median) against an independent reference at each: the integral
    of `p(demo | w, T) N(w; 0.5, 1)` over w by a Riemann sum on a grid (spacing 0.05 over
    +-5 prior sds), the likelihood evaluated at T itself."""
    task = _world()
    phi = np.asarray(task.features.values)[:, 0, :]
    demos = Demonstrations.concatenate([
        expert_demonstrations(jax.random.key(10), task.mdp,
                              (phi @ np.array(w)).astype(np.float32), 2)
        for w in ([3.0, -3.0], [-3.0, 3.0])])
    temperatures = np.array([0.5, 1.0, 2.0])
    mean, scale, spacing = 0.5, 1.0, 0.05
    estimate = new_behaviour_evidence(jax.random.key(1), task.mdp, task.features, demos,
                                      prior_mean=mean, prior_scale=scale,
                                      temperature=temperatures)
    assert estimate.log_evidence.shape == estimate.ess.shape == (3, 4)
    axis = np.arange(mean - 5 * scale, mean + 5 * scale + 1e-9, spacing)
    grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(len(axis), -1, 2)
    w = grid.reshape(-1, 2)
    log_prior = -np.sum((w - mean) ** 2, 1) / (2 * scale**2) - np.log(2 * np.pi * scale**2)
    for row, temperature in enumerate(temperatures):
        ll = draw_log_likelihoods(task.mdp, task.features, demos,
                                  PosteriorDraws(grid, np.ones(grid.shape[:2]), "point"),
                                  temperature=float(temperature))
        ll = ll.transpose(1, 0, 2).reshape(demos.num_demos, -1)
        reference = logsumexp(ll + log_prior, axis=1) + 2 * np.log(spacing)
        se = estimate.relative_se[row]
        # Measured: at most 1.95 estimated standard errors off (ESS 51-160 of 256).
        assert np.all(np.abs(estimate.log_evidence[row] - reference) < 4 * se + 0.02), (
            temperature, estimate.log_evidence[row], reference, se)
    # one temperature in an array is the scalar call, row for row
    one = new_behaviour_evidence(jax.random.key(1), task.mdp, task.features, demos,
                                 prior_mean=mean, prior_scale=scale, temperature=[1.0])
    scalar = new_behaviour_evidence(jax.random.key(1), task.mdp, task.features, demos,
                                    prior_mean=mean, prior_scale=scale, temperature=1.0)
    assert one.log_evidence.shape == (1, 4) and scalar.log_evidence.shape == (4,)
    np.testing.assert_array_equal(one.log_evidence[0], scalar.log_evidence)
    for bad in ([], [[1.0]], [1.0, float("nan")], [1.0, -1.0], [1.0, 0.0], "warm", [True],
                ["1", "2"], [1e-4, 1.0]):
        with pytest.raises(InputError, match="temperature must (be|span)"):
            new_behaviour_evidence(jax.random.key(1), task.mdp, task.features, demos,
                                   temperature=bad)
    with pytest.raises(InputError, match="temperature is not a rectangular array"):
        new_behaviour_evidence(jax.random.key(1), task.mdp, task.features, demos,
                               temperature=[[1.0], [1.0, 2.0]])


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "0.5", True])
def test_a_bad_temperature_scale_is_refused_by_name(bad):
    task = _world()
    demos = Demonstrations(np.zeros((2, 3), np.int32), np.zeros((2, 3), np.int32), [3, 3])
    with pytest.raises(InputError, match="temperature_scale"):
        fit_nuts(jax.random.key(0), task.mdp, task.features, demos, model="bayes",
                 num_chains=1, num_warmup=1, num_samples=1, temperature_scale=bad,
                 progress_bar=False)
    with pytest.raises(InputError, match="temperature_scale"):
        seed(bayesian_irl, 0)(task.mdp, task.features, demos, temperature_scale=bad)


def test_the_program_samples_a_log_normal_temperature_only_when_asked():
    task = _world()
    demos = Demonstrations(np.zeros((2, 3), np.int32), np.zeros((2, 3), np.int32), [3, 3])
    fixed = trace(seed(bayesian_irl, 0)).get_trace(task.mdp, task.features, demos,
                                                   temperature=2.0)
    assert "temperature" not in fixed
    sampled = trace(seed(bayesian_irl, 0)).get_trace(task.mdp, task.features, demos,
                                                     temperature=2.0, temperature_scale=0.3)
    site = sampled["temperature"]["fn"]
    assert float(site.loc) == pytest.approx(math.log(2.0)) and float(site.scale) == 0.3


def test_cli_bayes_with_an_inferred_temperature_round_trips_through_predict(tmp_path, capsys):
    task = _world()
    phi = np.asarray(task.features.values)[:, 0, :]
    demos = expert_demonstrations(jax.random.key(5), task.mdp,
                                  (phi @ np.array([2.0, -1.0])).astype(np.float32), 12)
    save_mdp(tmp_path / "mdp.npz", task.mdp, task.features)
    demos.save(tmp_path / "demos.npz")
    args = ["fit", "--mdp", str(tmp_path / "mdp.npz"), "--demos", str(tmp_path / "demos.npz"),
            "--method", "bayes", "--num-chains", "1", "--num-warmup", "100",
            "--num-samples", "100"]
    assert main(args + ["--temperature-scale", "0.5", "--out", str(tmp_path / "fit")]) == 0
    summary = json.loads((tmp_path / "fit" / "summary.json").read_text())
    assert summary["temperature_scale"] == 0.5 and "temperature_mean" in summary
    assert main(["predict", "--fit", str(tmp_path / "fit"), "--demos",
                 str(tmp_path / "demos.npz"), "--out", str(tmp_path / "pred")]) == 0
    pred = json.loads((tmp_path / "pred" / "prediction.json").read_text())
    np.testing.assert_allclose(pred["log_likelihood"], summary["per_demo_log_likelihood"],
                               rtol=1e-5, atol=1e-4)
    capsys.readouterr()
    (tmp_path / "fit" / "posterior.nc").unlink()
    assert main(["predict", "--fit", str(tmp_path / "fit"), "--demos",
                 str(tmp_path / "demos.npz"), "--out", str(tmp_path / "pred2")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "inferred its temperature" in err, err
    for bad in (["--method", "bayes", "--temperature-scale", "0"],
                ["--method", "em", "--temperature-scale", "0.5"]):
        assert main(args[:5] + bad + ["--out", str(tmp_path / "refused")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--temperature-scale" in err, err


# ---------------------------------------------------------------------------------------------
# Simulation-based calibration of the joint (weights, temperature) posterior. Seeds (prior
# draws 2027, demonstrations 60_000 + r, sampler 110_000 + r) fixed before the first run.
# ---------------------------------------------------------------------------------------------

SIMULATIONS = 120
THIN = 10  # 90 draws of one chain thinned to 9: ranks 0..9, 5 bins of 2


def _sbc_p_values(fit_temperature_scale: float) -> tuple[float, float]:
    """Chi-square p-values of the weights' and the temperature's ranks; the simulations draw
    the temperature with `TEMPERATURE_SCALE`, the fits assume `fit_temperature_scale`."""
    task = _world()
    phi = np.asarray(task.features.values)[:, 0, :]
    rng = np.random.default_rng(2027)
    weight_ranks, temperature_ranks = [], []
    for r in range(SIMULATIONS):
        w = rng.standard_normal(2) * PRIOR_SCALE
        t = float(np.exp(rng.standard_normal() * TEMPERATURE_SCALE))  # median 1
        demos = expert_demonstrations(jax.random.key(60_000 + r), task.mdp,
                                      (phi @ w / t).astype(np.float32), 8)
        fit = fit_nuts(jax.random.key(110_000 + r), task.mdp, task.features, demos,
                       model="bayes", num_chains=1, num_warmup=150, num_samples=90,
                       prior_scale=PRIOR_SCALE, temperature_scale=fit_temperature_scale,
                       progress_bar=False)
        post = fit.posterior["posterior"]
        weight_ranks.append((post["weights"].values[0, ::THIN, 0] < w).sum(axis=0))
        temperature_ranks.append((post["temperature"].values[0, ::THIN] < t).sum())
    return tuple(float(stats.chisquare(np.bincount(ranks // 2, minlength=5)).pvalue)
                 for ranks in (np.concatenate(weight_ranks), np.asarray(temperature_ranks)))


@pytest.mark.slow
def test_ranks_of_the_true_weights_and_temperature_are_uniform():
    # measured at these seeds: p = 0.89 (weights), 0.059 (temperature)
    assert min(_sbc_p_values(TEMPERATURE_SCALE)) > 0.01


@pytest.mark.slow
def test_a_too_narrow_temperature_prior_fails_the_same_check():
    # the fits believe log T has sd 0.15 while the simulations draw it with 0.5
    weights_p, temperature_p = _sbc_p_values(0.15)
    assert temperature_p < 1e-6 and weights_p < 0.01


def test_thinned_draws_keep_each_draws_own_temperature():
    """`posterior_draws(max_draws=...)` thins the temperatures with the weights' indices: a
    synthetic posterior (2 chains x 150 draws) whose scaled weights encode their draw's
    temperature, thinned to 200."""
    from bcirl.inference.posterior_tree import posterior_tree

    rng = np.random.default_rng(0)
    temperature = rng.lognormal(0.0, 0.5, size=(2, 150))
    scaled = np.broadcast_to(temperature[..., None, None], (2, 150, 1, 2)).copy()
    demos = Demonstrations(np.zeros((3, 4), np.int32), np.zeros((3, 4), np.int32), [4, 4, 4])
    tree = posterior_tree(weights=scaled * temperature[..., None, None],
                          log_likelihood=np.zeros((2, 150, 3)), feature_names=("a", "b"),
                          demos=demos, inference="mcmc",
                          more_posterior={"temperature": temperature, "scaled_weights": scaled},
                          attrs={"temperature": 1.0})
    draws = posterior_draws(tree, max_draws=200)
    assert draws.weights.shape == (200, 1, 2) and draws.temperatures.shape == (200,)
    np.testing.assert_array_equal(draws.weights[:, 0, 0], draws.temperatures)
    assert len(np.unique(draws.temperatures)) == 200  # evenly spaced over both chains
