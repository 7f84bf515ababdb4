"""SVI behaviour clustering on `dp_mixture_irl`: the annealing schedule, the starts placed in
the truncation, the statistical claims on the block gridworld (data and EM fits from the
`block_world` fixture, as in tests/test_em.py), the ArviZ posterior and bad input.

The tests start SVI from `("anneal", em_fit)`, as `bcirl fit --method svi` does: both run and
the higher ELBO wins; the EM fit is the session's (`block_world.em`).
"""

import warnings

import jax
import numpy as np
import pytest

from bcirl.inference import IRLResult, adjusted_rand_index, fit_em, fit_svi
from bcirl.inference._svi_phases import starts_from_clusters
from bcirl.inference.maxent import fit_maxent
from bcirl.inference.svi import SVISettings, annealing_schedule
from bcirl.models import Demonstrations, InputError
from bcirl.models.mixture import log_stick_breaking

# The session fixture `block_world` caches EM fits: the tests that use it stay on one xdist
# worker (group "block_world"; a module-level mark would add its group to the small EM test's,
# which xdist then schedules as a third group "block_world_small_em").
block_world_group = pytest.mark.xdist_group("block_world")

def test_annealing_schedule_is_geometric_then_flat():
    beta = np.asarray(annealing_schedule(10, 0.5, 0.01))
    assert beta.shape == (10,)
    assert beta[0] == pytest.approx(0.01) and beta[4] == pytest.approx(1.0)
    assert np.all(np.diff(beta[:5]) > 0) and np.all(beta[5:] == 1.0)
    assert np.asarray(annealing_schedule(4, 0.0, 0.5)).tolist() == [1.0] * 4


def test_a_fitted_clustering_is_placed_in_the_first_slots():
    settings = SVISettings(truncation=5, prior_mean=0.5)
    weights = np.array([[1.0, -1.0], [2.0, 0.0]])
    values = starts_from_clusters(weights, np.array([0.25, 0.75]), settings)
    assert np.asarray(values["weights"])[:2] == pytest.approx(weights)
    assert np.asarray(values["weights"])[2:] == pytest.approx(np.full((3, 2), 0.5))
    pi = np.exp(np.asarray(log_stick_breaking(values["beta"])))
    assert pi[:2] == pytest.approx((1 - 1e-3) * np.array([0.25, 0.75]), rel=1e-4)
    assert pi[2:] == pytest.approx(np.full(3, 1e-3 / 3), rel=1e-3)
    with pytest.raises(InputError, match="more than max_clusters=5"):
        starts_from_clusters(np.zeros((6, 2)), np.full(6, 1 / 6), settings)


@pytest.fixture(scope="module")
def svi_fits(block_world):
    """SVI fits, from the annealed start and the session's EM fit, per seed."""
    cache = {}

    def get(seed):
        if seed not in cache:
            labels, task, demos, em = block_world.em(seed)
            cache[seed] = (labels, task, demos, fit_svi(
                jax.random.key(seed), task.mdp, task.features, demos, max_clusters=10,
                alpha=1.0, prior_scale=block_world.scale, init=("anneal", em)))
        return cache[seed]

    return get


# Three of the five seeds of tests/test_em.py, whose EM fits are checked on all five (3000 SVI
# steps cost ~16 s a seed in the suite).
@block_world_group
@pytest.mark.slow
@pytest.mark.parametrize("seed", (0, 1, 2))
def test_svi_finds_the_three_behaviours(svi_fits, block_world, seed):
    labels, task, demos, result = svi_fits(seed)
    assert result.num_clusters == 3
    assert np.sum(np.asarray(result.extras["expected_mass"]) >= result.extras["min_mass"]) == 3
    assert adjusted_rand_index(labels, result.assignments) >= 0.9
    candidates = result.extras["candidates"]
    assert [c["init"] for c in candidates] == ["anneal", "em"]  # a start is named by its method
    assert result.extras["init"] == max(candidates, key=lambda c: c["elbo"])["init"]
    if seed == 0:  # (tests/test_em.py compares with MaxEnt on every seed)
        single = fit_maxent(task.mdp, task.features, demos, l2=1.0 / block_world.scale**2)
        assert result.log_likelihood > single.log_likelihood


@block_world_group
@pytest.mark.slow
def test_svi_posterior_goes_to_arviz(svi_fits):
    import arviz

    _, _, demos, result = svi_fits(0)
    assert np.all(np.isfinite(result.history)) and result.history.shape == (3000,)
    data = result.to_arviz()
    assert data["log_likelihood"]["demonstrations"].shape[-1] == demos.num_demos
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.isfinite(float(arviz.loo(data).elpd))
        # the guide's draws carry log p and log q, so PSIS-LOO can correct for the guide
        stats = data["sample_stats"]
        assert stats["lp"].dims == ("chain", "draw") and stats["log_q"].shape == stats["lp"].shape
        corrected = arviz.loo_approximate_posterior(data, stats["lp"], stats["log_q"])
        assert np.isfinite(float(corrected.elpd))


@block_world_group
@pytest.mark.slow
def test_one_behaviour_gives_one_cluster_with_the_map_guide(block_world):
    task, demos, _ = block_world.data(0, num_experts=1, n=3 * block_world.per_expert)
    one = fit_svi(jax.random.key(1), task.mdp, task.features, demos, max_clusters=10,
                  prior_scale=block_world.scale, guide="delta")
    assert one.num_clusters == 1 and one.posterior is None
    assert one.extras["init"] == "anneal"


@pytest.mark.xdist_group("small_em")
def test_two_starts_are_deterministic_per_key(small_em):
    # The small EM problem and short phases (as in bench_clustering --quick): ("anneal", an EM
    # fit) end to end, twice.
    task, demos, _ = small_em.data(7)
    em = fit_em(jax.random.key(4), task.mdp, task.features, demos, **small_em.em_kw)
    kw = dict(max_clusters=4, prior_scale=3.0, num_steps=40, vi_steps=20, restarts=2,
              num_samples=5, init=("anneal", em))
    first = fit_svi(jax.random.key(3), task.mdp, task.features, demos, **kw)
    again = fit_svi(jax.random.key(3), task.mdp, task.features, demos, **kw)
    assert [c["init"] for c in first.extras["candidates"]] == ["anneal", "em"]
    assert np.array_equal(first.weights, again.weights)
    assert np.array_equal(first.history, again.history)
    assert first.summary()["method"] == "svi"
    assert np.asarray(first.responsibilities).sum(axis=1) == pytest.approx(np.ones(12),
                                                                            rel=1e-5)
    # The guide draws as the common DataTree: the reported clusters only, in summary order.
    tree = first.to_arviz()
    assert tree.attrs["inference"] == tree["posterior"].attrs["inference"] == "variational"
    weights = tree["posterior"]["weights"]
    assert weights.dims == ("chain", "draw", "cluster", "feature")
    assert weights.shape == (1, 5, first.num_clusters, 4)
    assert list(weights["feature"].values) == list(task.features.names)
    assert len(first.extras["slots"]) == first.num_clusters
    np.testing.assert_allclose(tree["posterior"]["mixing"].values.sum(axis=-1), 1.0, rtol=1e-6)
    assert tree["log_likelihood"]["demonstrations"].dims == ("chain", "draw", "demo")
    np.testing.assert_array_equal(tree["observed_data"]["states"].values, demos.states)


@block_world_group
def test_bad_input_raises_named_errors(block_world):
    task, demos, _ = block_world.data(0, n=2)
    args = (jax.random.key(0), task.mdp, task.features, demos)
    with pytest.raises(InputError, match="max_clusters"):
        fit_svi(*args, max_clusters=0)
    with pytest.raises(InputError, match="alpha must be a positive number"):
        fit_svi(*args, alpha=0.0)
    with pytest.raises(InputError, match="guide must be"):
        fit_svi(*args, guide="laplace")
    with pytest.raises(InputError, match="alpha_prior"):
        fit_svi(*args, alpha_prior=(1.0, -2.0))
    for kw, message in ((dict(restarts=0), "restarts must be an integer >= 1"),
                        (dict(num_steps=2.5), "num_steps must be an integer >= 1"),
                        (dict(vi_steps=-1), "vi_steps must be an integer >= 0"),
                        (dict(vi_learning_rate=float("nan")), "vi_learning_rate must be positive"),
                        (dict(init="kmeans"), "init must be 'anneal', a fitted IRLResult"),
                        (dict(init=[]), "at least one start"),
                        (dict(init=("anneal", 3)), "got int"),
                        (dict(init=("anneal", "anneal"), guide="delta"),
                         "ranked by their AutoNormal")):
        with pytest.raises(InputError, match=message):
            fit_svi(*args, **kw)
    wrong_d = IRLResult("em", np.zeros((2, 3)), np.array([0.5, 0.5]), np.full((4, 2), 0.5),
                        np.zeros(4), ("a", "b", "c"))
    with pytest.raises(InputError, match="features have D=16"):
        fit_svi(*args, init=wrong_d)
    bad = Demonstrations(np.asarray(demos.states), np.full_like(demos.actions, 7),
                         demos.lengths)
    with pytest.raises(InputError, match="action index 7"):
        fit_svi(jax.random.key(0), task.mdp, task.features, bad)


def test_guide_draws_carry_the_log_joint_and_the_guide_density(small_em):
    """`vi_phase`'s per-draw `log p(theta, demos)` and `log q(theta)` against scipy: the prior
    (Normal weights, Beta(1, alpha) stick fractions) plus the pointwise log-likelihoods, and
    the AutoNormal densities (a Normal on the weights, a logit-Normal on the stick fractions,
    with the logit's Jacobian). Their difference is what `arviz.loo_approximate_posterior`
    needs; it runs on them."""
    import scipy.stats

    from bcirl.inference._svi_phases import SVISettings, starts_from_clusters, vi_phase

    task, demos, _ = small_em.data(1)
    settings = SVISettings(truncation=3, alpha=0.7, prior_scale=2.0, vi_steps=60,
                           num_samples=16)
    point = starts_from_clusters(np.array([[1.0, -1.0, 0.5, 0.0], [0.0, 1.0, -0.5, 1.0]]),
                                 np.array([0.5, 0.5]), settings)
    (_, _, _, _, _, pointwise, log_p, log_q, params, draws) = vi_phase(
        jax.random.key(3), point, task.mdp, task.features, demos, settings)
    w, beta = np.asarray(draws["weights"], float), np.asarray(draws["beta"], float)
    prior = (scipy.stats.norm(0.0, 2.0).logpdf(w).sum(axis=(1, 2))
             + scipy.stats.beta(1.0, 0.7).logpdf(beta).sum(axis=1))
    np.testing.assert_allclose(np.asarray(log_p), prior + np.asarray(pointwise).sum(axis=1),
                               rtol=1e-5)
    p = {k: np.asarray(v, float) for k, v in params.items()}
    logit = np.log(beta) - np.log1p(-beta)
    guide = (scipy.stats.norm(p["weights_auto_loc"], p["weights_auto_scale"]).logpdf(w)
             .sum(axis=(1, 2))
             + (scipy.stats.norm(p["beta_auto_loc"], p["beta_auto_scale"]).logpdf(logit)
                - np.log(beta) - np.log1p(-beta)).sum(axis=1))
    np.testing.assert_allclose(np.asarray(log_q), guide, rtol=1e-5)
    assert not np.allclose(np.asarray(log_p), np.asarray(log_q))  # they are not one number
