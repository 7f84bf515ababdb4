"""K-fold cross-validation by demonstration and model comparison (inference/comparison.py)."""

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp

from bcirl.inference import IRLResult, fit_em, fit_maxent
from bcirl.inference.comparison import compare, held_out_log_density, kfold, make_folds
from bcirl.models import InputError, log_likelihood
from bcirl.tasks import block_gridworld, colour_gridworld


@settings(max_examples=30, deadline=None)
@given(n=st.integers(2, 40), k=st.integers(2, 40), seed=st.integers(0, 2**31 - 1))
def test_folds_are_balanced_and_deterministic(n, k, seed):
    if k > n:
        with pytest.raises(InputError, match="num_folds"):
            make_folds(jax.random.key(seed), n, k)
        return
    folds = make_folds(jax.random.key(seed), n, k)
    sizes = np.bincount(folds, minlength=k)
    assert folds.shape == (n,) and sizes.min() >= 1 and sizes.max() - sizes.min() <= 1
    assert np.array_equal(folds, make_folds(jax.random.key(seed), n, k))


def test_stratified_folds_share_every_label():
    labels = np.repeat([0, 1, 2], [8, 8, 4])
    folds = make_folds(jax.random.key(3), 20, 4, stratify=labels)
    for label, per_fold in ((0, 2), (1, 2), (2, 1)):
        assert np.array_equal(np.bincount(folds[labels == label], minlength=4),
                              [per_fold] * 4)


def test_leave_one_out_equals_a_loop_of_refits():
    # K = N: every pointwise value is one hand-made refit without that demonstration and the
    # log-likelihood of the one left out, through models.log_likelihood directly.
    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 6)
    full = fit_maxent(task.mdp, task.features, demos)
    cv = kfold(jax.random.key(1), "maxent", task.mdp, task.features, demos, num_folds=6,
               full_fit=full)
    assert sorted(cv.folds.tolist()) == list(range(6))
    for i in range(6):
        others = np.arange(6) != i
        w = fit_maxent(task.mdp, task.features, demos.take(others)).weights[0]
        ref = log_likelihood(task.mdp, task.features.reward(w), demos.take([i]))[0]
        assert cv.pointwise[i] == pytest.approx(float(ref), rel=1e-5)
    assert cv.elpd == pytest.approx(cv.pointwise.sum())
    assert cv.se == pytest.approx(np.sqrt(6 * np.var(cv.pointwise)))
    in_sample = log_likelihood(task.mdp, task.features.reward(full.weights[0]), demos)
    assert cv.p == pytest.approx(float(in_sample.sum()) - cv.elpd, rel=1e-4)
    assert cv.p > 0  # each demonstration is less likely when it was not fitted


def test_posterior_density_averages_over_draws(three_behaviours):
    tb = three_behaviours
    density = held_out_log_density(tb.posterior, tb.mdp, tb.features, tb.queries)
    post = tb.posterior["posterior"]
    weights = np.asarray(post["weights"].values).reshape(60, 3, 3)
    mixing = np.asarray(post["mixing"].values).reshape(60, 3)
    ll = np.stack([np.stack([np.asarray(log_likelihood(tb.mdp, tb.features.reward(w), tb.queries))
                             for w in draw], axis=-1) for draw in weights])  # (M, N, K)
    ref = logsumexp(logsumexp(np.log(mixing)[:, None] + ll, axis=-1), axis=0) - np.log(60)
    np.testing.assert_allclose(density, ref, rtol=1e-4)


@pytest.mark.slow
@pytest.mark.xdist_group("small_em")
def test_the_mixture_predicts_held_out_demonstrations_better(small_em):
    # Two behaviours, 16 demonstrations in 4 stratified folds: every training set has 12, the
    # shapes of the small_em programs (one compiled EM serves all four refits).
    task = block_gridworld(jax.random.key(0), 2, size=4, block=2, reward_scale=3.0, horizon=8)
    demos, labels = task.labelled_demonstrations(jax.random.key(3), 8)
    args = (task.mdp, task.features, demos)

    def em(key, mdp, features, demos):
        return fit_em(key, mdp, features, demos, **small_em.em_kw)

    mixture = kfold(jax.random.key(0), em, *args, num_folds=4, stratify=labels)
    one = kfold(jax.random.key(0), "maxent", *args, num_folds=4, stratify=labels)
    assert np.array_equal(mixture.folds, one.folds)
    assert len(mixture.fits) == 4 and all(f.num_clusters == 2 for f in mixture.fits)
    assert mixture.elpd > one.elpd + 2 * np.sqrt(16 * np.var(mixture.pointwise - one.pointwise))
    assert mixture.p is None  # no full fit given
    table = compare({"mixture": mixture, "one reward": one})
    assert list(table.index) == ["mixture", "one reward"]
    assert table.loc["one reward", "elpd_diff"] < 0


def test_bad_input_is_named():
    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 4)
    args = (task.mdp, task.features, demos)
    with pytest.raises(InputError, match="num_folds must be an integer in"):
        kfold(jax.random.key(0), "maxent", *args, num_folds=1)
    with pytest.raises(InputError, match="folds must be"):
        kfold(jax.random.key(0), "maxent", *args, folds=[0, 1])
    with pytest.raises(InputError, match="at least two folds"):
        kfold(jax.random.key(0), "maxent", *args, folds=[0, 0, 0, 0])
    with pytest.raises(InputError, match="method must be one of"):
        kfold(jax.random.key(0), "nope", *args)
    with pytest.raises(InputError, match="method must be one of maxent, margin"):
        kfold(jax.random.key(0), "trajectory", *args)  # continuous trajectories, not tabular
    with pytest.raises(InputError, match="stratify must have shape"):
        make_folds(jax.random.key(0), 4, 2, stratify=[0, 1])
    with pytest.raises(InputError, match="fold 1 holds no demonstration"):
        kfold(jax.random.key(0), "maxent", *args, folds=[0, 0, 2, 2])
    with pytest.raises(InputError, match="max_clusters is not an option of method 'margin'"):
        kfold(jax.random.key(0), "margin", *args, num_folds=2, max_clusters=3)
    with pytest.raises(InputError, match="one PRNG key"):
        make_folds(jax.random.split(jax.random.key(0), 3), 4, 2)
    with pytest.raises(InputError, match="sortable"):
        make_folds(jax.random.key(0), 4, 2, stratify=["a", None, "b", "a"])
    with pytest.raises(InputError, match="at least two named"):
        compare({"one": None})


@pytest.mark.parametrize("temperature", [0.0, -1.0, float("nan"), True, "1"])
def test_a_bad_held_out_temperature_is_refused_by_name(temperature):
    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 4)
    point = IRLResult.from_clusters("maxent", task.features.names, np.zeros((1, 2)),
                                    np.ones(1), np.ones((4, 1)), np.zeros(4), history=[],
                                    converged=True, runtime_s=0.0, extras={})
    with pytest.raises(InputError, match="temperature must be a finite number > 0"):
        held_out_log_density(point, task.mdp, task.features, demos, temperature=temperature)
