"""`fit_nuts` and `bcirl fit --method bayes|nuts` on tiny gridworlds (4x4, two colour
features, horizon 8, 20 demonstrations, 2 chains x 150 warmup x 150 draws).

Two fits are shared by every test (module fixtures, one xdist worker): one reward
(`model="bayes"`) and a two-slot DP mixture of two behaviours started from the prior mean,
whose chains label the behaviours differently. The CLI tests run the same configurations on
the same shapes, so they reuse the compiled samplers (each costs 10-20 s to compile here).
"""

import json

import arviz
import jax
import numpy as np
import pytest
import scipy.stats

from bcirl import cli
from bcirl.inference import IRLResult, adjusted_rand_index
from bcirl.inference.nuts import fit_nuts
from bcirl.models import Demonstrations, InputError, log_likelihood, save_demos, save_mdp
from bcirl.profiling import CompileCounter
from bcirl.tasks import colour_gridworld
from bcirl.tasks.gridworld import expert_demonstrations

pytestmark = pytest.mark.xdist_group("nuts")

SAMPLER = dict(num_chains=2, num_warmup=150, num_samples=150, prior_scale=3.0,
               progress_bar=False)
CLI_SAMPLER = ["--prior-scale", "3", "--num-chains", "2", "--num-warmup", "150",
               "--num-samples", "150"]
MIXTURE_WEIGHTS = np.array([[2.0, -1.0], [-1.0, 2.0]])  # (red, yellow) of two behaviours


@pytest.fixture(scope="module")
def one_reward():
    """`(task, demos)`: red corner +1, yellow band -0.5, both well identified by the data."""
    task = colour_gridworld(4, 4, regions={"red": (0, 3, 1, 4), "yellow": (1, 0, 3, 4)},
                            weights={"red": 1.0, "yellow": -0.5}, horizon=8)
    return task, task.demonstrations(jax.random.key(0), 20)


@pytest.fixture(scope="module")
def bayes_fit(one_reward):
    task, demos = one_reward
    return fit_nuts(jax.random.key(1), task.mdp, task.features, demos, model="bayes", **SAMPLER)


@pytest.fixture(scope="module")
def two_behaviours():
    """`(task, demos, labels)`: 10 demonstrations each of MIXTURE_WEIGHTS' two behaviours."""
    task = colour_gridworld(4, 4, regions={"red": (0, 2, 2, 4), "yellow": (2, 0, 4, 2)},
                            horizon=8)
    phi = np.asarray(task.features.values)[:, 0, :]
    demos = Demonstrations.concatenate([
        expert_demonstrations(jax.random.key(10 + e), task.mdp, phi @ w, 10)
        for e, w in enumerate(MIXTURE_WEIGHTS)])
    return task, demos, np.repeat([0, 1], 10)


@pytest.fixture(scope="module")
def dp_fit(two_behaviours):
    task, demos, _ = two_behaviours
    # Key 0: the chains settle on opposite labellings (checked in the relabelling test).
    return fit_nuts(jax.random.key(0), task.mdp, task.features, demos, model="dp",
                    max_clusters=2, **SAMPLER)


def test_the_posterior_mean_recovers_one_reward(bayes_fit, one_reward):
    task, _ = one_reward
    draws = bayes_fit.posterior["posterior"]["weights"].values  # (2, 150, 1, 2)
    mean, sd = draws.mean(axis=(0, 1))[0], draws.std(axis=(0, 1))[0]
    np.testing.assert_allclose(bayes_fit.weights[0], mean)
    assert np.all(np.abs(mean - task.true_weights) < 2.5 * sd), (mean, sd)
    assert np.all(sd < 0.4)  # the data, not the N(0, 3^2) prior, decide
    assert bayes_fit.method == "bayes" and bayes_fit.num_clusters == 1
    assert bayes_fit.extras["r_hat_max"] < 1.05 and bayes_fit.extras["ess_bulk_min"] > 100
    assert bayes_fit.converged == (bayes_fit.extras["r_hat_max"] < 1.01)


def test_recorded_densities_match_a_hand_computation(bayes_fit, one_reward):
    # At a few draws: the pointwise log-likelihood is soft_bellman.log_likelihood on the
    # unpadded demonstrations, and lp (the sampler's log joint; weights are unconstrained)
    # is it summed plus the N(0, 3^2) log prior of scipy, so the padding contributes nothing.
    task, demos = one_reward
    tree = bayes_fit.posterior
    picks = [(0, 0), (0, 77), (1, 3), (1, 149)]
    w = np.stack([tree["posterior"]["weights"].values[c, s, 0] for c, s in picks])
    by_hand = np.asarray(jax.vmap(lambda x: log_likelihood(
        task.mdp, task.features.reward(x), demos))(w))
    recorded = np.stack([tree["log_likelihood"]["demonstrations"].values[c, s]
                         for c, s in picks])
    np.testing.assert_allclose(recorded, by_hand, rtol=1e-5, atol=1e-5)
    lp = np.array([tree["sample_stats"]["lp"].values[c, s] for c, s in picks])
    prior = scipy.stats.norm(0.0, 3.0).logpdf(w).sum(axis=1)
    np.testing.assert_allclose(lp, by_hand.sum(axis=1) + prior, rtol=1e-5)
    # The fit's per-demonstration log-likelihood is the log pointwise predictive density.
    pointwise = tree["log_likelihood"]["demonstrations"].values.reshape(-1, demos.num_demos)
    np.testing.assert_allclose(bayes_fit.per_demo_log_likelihood,
                               np.log(np.mean(np.exp(pointwise), axis=0)), rtol=1e-6)


def test_a_second_fit_compiles_nothing(bayes_fit, one_reward):
    task, demos = one_reward
    fewer = demos.take(np.arange(19))  # 19 demonstrations: padded to 24 as well
    with CompileCounter() as counter:
        again = fit_nuts(jax.random.key(2), task.mdp, task.features, fewer, model="bayes",
                         **SAMPLER)
    assert counter.compiles == 0
    assert again.responsibilities.shape == (19, 1)
    assert not np.array_equal(again.weights, bayes_fit.weights)


def test_chains_that_disagree_on_labels_are_relabelled(dp_fit, two_behaviours):
    _, _, labels = two_behaviours
    report = dp_fit.extras["relabel"]
    # Before: the chains hold the behaviours in opposite slots, so r_hat is far above 1.
    assert report["r_hat_max_before"] > 1.5
    assert sorted(report["permuted_draws"])[0] <= 5 and max(report["permuted_draws"]) >= 145
    # After, recomputed by ArviZ from the fit's DataTree.
    rhat = arviz.rhat(dp_fit.posterior)["weights"].values
    assert rhat.max() < 1.05 and rhat.max() == pytest.approx(dp_fit.extras["r_hat_max"])
    assert dp_fit.extras["ess_bulk_min"] > 50
    assert dp_fit.num_clusters == 2 and report["dropped_slots"] == 0
    assert adjusted_rand_index(labels, dp_fit.assignments) == 1.0
    # Each learned cluster prefers the colour its behaviour prefers.
    for k in range(2):
        behaviour = int(np.bincount(labels[dp_fit.assignments == k]).argmax())
        assert np.argmax(dp_fit.weights[k]) == np.argmax(MIXTURE_WEIGHTS[behaviour])
    slots = dp_fit.posterior["sample_stats"]["slot"].values  # (chain, draw, cluster)
    assert np.all(slots[0, :, 0] != slots[1, :, 0]) or report["r_hat_max_before"] < 1.5
    np.testing.assert_allclose(dp_fit.responsibilities.sum(axis=1), 1.0, rtol=1e-6)


def test_the_fit_tree_has_the_named_layout(dp_fit, two_behaviours):
    _, demos, _ = two_behaviours
    tree = dp_fit.posterior
    assert tree is dp_fit.to_arviz()
    assert set(tree.children) == {"posterior", "log_likelihood", "sample_stats",
                                  "observed_data"}
    assert tree.attrs["inference"] == tree["posterior"].attrs["inference"] == "mcmc"
    weights = tree["posterior"]["weights"]
    assert weights.dims == ("chain", "draw", "cluster", "feature")
    assert list(weights["feature"].values) == ["red", "yellow"]
    assert weights.shape == (2, 150, 2, 2)
    np.testing.assert_allclose(weights.values.mean(axis=(0, 1)), dp_fit.weights)
    np.testing.assert_allclose(tree["posterior"]["mixing"].values.mean(axis=(0, 1)),
                               dp_fit.mixing, rtol=1e-6)
    assert tree["log_likelihood"]["demonstrations"].dims == ("chain", "draw", "demo")
    stats = tree["sample_stats"]
    for name in ("diverging", "energy", "lp", "n_steps", "tree_depth", "step_size",
                 "acceptance_rate", "slot"):
        assert stats[name].dims[:2] == ("chain", "draw"), name
    n_steps, depth = stats["n_steps"].values, stats["tree_depth"].values
    assert np.all((2 ** (depth - 1) <= n_steps) & (n_steps < 2**depth))
    assert int(stats["diverging"].values.sum()) == dp_fit.extras["divergences"]
    # The sampler's own time is part of the fit's (which adds relabelling and diagnostics).
    assert 0 < dp_fit.extras["sampling_s"] < dp_fit.runtime_s
    np.testing.assert_array_equal(tree["observed_data"]["states"].values, demos.states)
    np.testing.assert_array_equal(tree["observed_data"]["lengths"].values, demos.lengths)
    assert np.isfinite(float(arviz.loo(tree).elpd))


def test_the_netcdf_round_trip_of_a_fit_is_exact(dp_fit, tmp_path):
    dp_fit.posterior.to_netcdf(tmp_path / "posterior.nc")
    back = arviz.from_netcdf(tmp_path / "posterior.nc")
    assert back.attrs == dp_fit.posterior.attrs
    for group in dp_fit.posterior.children:
        assert back[group].to_dataset().identical(dp_fit.posterior[group].to_dataset()), group


def write_problem(folder, task, demos):
    save_mdp(folder / "mdp.npz", task.mdp, task.features)
    save_demos(folder / "demos.npz", demos)
    return ["--mdp", str(folder / "mdp.npz"), "--demos", str(folder / "demos.npz")]


def test_cli_bayes_writes_the_posterior(tmp_path, one_reward, bayes_fit):
    files = write_problem(tmp_path, *one_reward)
    out = tmp_path / "fit"
    assert cli.main(["fit", *files, "--method", "bayes", "--seed", "1", *CLI_SAMPLER,
                     "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "bayes" and summary["num_chains"] == 2
    # The same key, data and settings as the fixture's fit: the same draws.
    np.testing.assert_allclose(summary["weights"], bayes_fit.weights, rtol=1e-6)
    tree = arviz.from_netcdf(out / "posterior.nc")
    assert tree.attrs["inference"] == "mcmc" and tree["posterior"]["weights"].shape == (
        2, 150, 1, 2)


def test_cli_nuts_starts_from_an_em_fit(tmp_path, monkeypatch, two_behaviours, dp_fit):
    # EM is replaced by its answer (the true clusters) so the test pays for no EM compile;
    # NUTS runs for real, on the fixture's configuration and shapes.
    from bcirl.inference import methods

    task, demos, labels = two_behaviours
    seen = {}

    def em(key, mdp, features, demos, **options):
        seen.update(options)
        n = demos.num_demos
        resp = np.eye(2)[labels[:n]]
        return IRLResult("em", MIXTURE_WEIGHTS, np.array([0.5, 0.5]), resp, np.zeros(n),
                         features.names)

    monkeypatch.setattr(methods, "fit_em", em)
    files = write_problem(tmp_path, task, demos)
    out = tmp_path / "fit"
    assert cli.main(["fit", *files, "--method", "nuts", "--max-clusters", "2", *CLI_SAMPLER,
                     "--out", str(out)]) == 0
    assert seen["prior_scale"] == 3.0 and seen["max_clusters"] == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "nuts" and summary["init"] == "em"
    assert summary["num_clusters"] == 2 and summary["relabel"]["dropped_slots"] == 0
    assert adjusted_rand_index(labels, np.array(summary["assignments"])) == 1.0
    tree = arviz.from_netcdf(out / "posterior.nc")
    assert tree["posterior"]["weights"].dims == ("chain", "draw", "cluster", "feature")
    # Both chains started at the EM labelling, so (almost) nothing needed relabelling.
    assert max(summary["relabel"]["permuted_draws"]) <= 5


def test_bad_input_raises_named_errors(one_reward):
    task, demos = one_reward
    args = (jax.random.key(0), task.mdp, task.features, demos)
    for kw, message in ((dict(model="laplace"), "model must be one of"),
                        (dict(chain_method="sequential"), "chain_method must be one of"),
                        (dict(num_chains=0), "num_chains must be an integer >= 1"),
                        (dict(num_warmup=-1), "num_warmup must be an integer >= 0"),
                        (dict(target_accept_prob=1.0), "target_accept_prob must lie"),
                        (dict(prior_scale=0.0), "prior_scale must be a positive"),
                        (dict(init="em"), "init must be a fitted IRLResult"),
                        (dict(init_spread=-1.0), "init_spread must be positive"),
                        (dict(likelihood_scale="2"), "likelihood_scale must be positive"),
                        (dict(likelihood_scale=True), "likelihood_scale must be positive")):
        with pytest.raises(InputError, match=message):
            fit_nuts(*args, **kw)
    two = IRLResult("em", np.zeros((2, 2)), np.full(2, 0.5), np.full((20, 2), 0.5),
                    np.zeros(20), ("red", "yellow"))
    with pytest.raises(InputError, match=r"more than one reward \(model='bayes'\)"):
        fit_nuts(*args, model="bayes", init=two)
    wrong_d = IRLResult("em", np.zeros((1, 3)), np.ones(1), np.ones((20, 1)), np.zeros(20),
                        ("a", "b", "c"))
    with pytest.raises(InputError, match="features have D=2"):
        fit_nuts(*args, model="dp", init=wrong_d)


@pytest.mark.slow
def test_four_chains_mix_with_r_hat_below_1_01_and_ess_above_400(one_reward, two_behaviours):
    # Key 31 was fixed before this test's first run.
    kw = dict(num_chains=4, num_warmup=500, num_samples=500, prior_scale=3.0,
              progress_bar=False)
    task, demos = one_reward
    one = fit_nuts(jax.random.key(31), task.mdp, task.features, demos, model="bayes", **kw)
    draws = one.posterior["posterior"]["weights"].values  # (4, 500, 1, 2)
    mean, sd = draws.mean(axis=(0, 1))[0], draws.std(axis=(0, 1))[0]
    assert one.extras["r_hat_max"] < 1.01 and one.extras["ess_bulk_min"] > 400, one.extras
    assert np.all(np.abs(mean - task.true_weights) < 2.5 * sd), (mean, sd)
    task, demos, labels = two_behaviours
    mix = fit_nuts(jax.random.key(31), task.mdp, task.features, demos, model="mixture",
                   max_clusters=2, **kw)
    # After relabelling (the chains' labellings are matched first).
    assert mix.extras["r_hat_max"] < 1.01 and mix.extras["ess_bulk_min"] > 400, mix.extras
    assert adjusted_rand_index(labels, mix.assignments) == 1.0
