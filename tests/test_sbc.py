"""Simulation-based calibration of `fit_nuts(model="bayes")` (Talts et al. 2018).

Weights are drawn from the prior, demonstrations simulated from them (soft-optimal, the
likelihood's own model), and the posterior sampled; if the sampler is calibrated, the rank of
the true weight among (thinned) posterior draws is uniform. A chi-square test over rank bins
must pass for the posterior and fail for a deliberately miscalibrated one, the likelihood
raised to the power 2 (too narrow). The seeds (prior draws 2026, demonstrations and sampler
keys from 50_000) were fixed before the test was first run.
"""

import jax
import numpy as np
import pytest
from scipy import stats

from bcirl.inference import fit_nuts
from bcirl.tasks import colour_gridworld
from bcirl.tasks.gridworld import expert_demonstrations

pytestmark = pytest.mark.slow

SIMULATIONS = 150          # x 2 weights = 300 ranks per test
THIN = 10                  # 90 draws of one chain thinned to 9: ranks 0..9, 5 bins of 2


def _ranks(likelihood_scale: float) -> np.ndarray:
    task = colour_gridworld(4, 4, regions={"red": (0, 3, 1, 4), "yellow": (1, 0, 3, 4)},
                            horizon=8)
    phi = np.asarray(task.features.values)[:, 0, :]
    rng = np.random.default_rng(2026)
    ranks = []
    for r in range(SIMULATIONS):
        w = rng.standard_normal(2)  # the prior, N(0, 1) per weight
        demos = expert_demonstrations(jax.random.key(50_000 + r), task.mdp,
                                      (phi @ w).astype(np.float32), 8)
        fit = fit_nuts(jax.random.key(100_000 + r), task.mdp, task.features, demos,
                       model="bayes", num_chains=1, num_warmup=150, num_samples=90,
                       prior_scale=1.0, likelihood_scale=likelihood_scale,
                       progress_bar=False)
        draws = fit.posterior["posterior"]["weights"].values[0, ::THIN, 0, :]  # (9, 2)
        ranks.append((draws < w).sum(axis=0))
    return np.concatenate(ranks)


def _uniformity_p_value(ranks: np.ndarray) -> float:
    counts = np.bincount(ranks // 2, minlength=5)
    return float(stats.chisquare(counts).pvalue)


def test_posterior_ranks_are_uniform():
    assert _uniformity_p_value(_ranks(1.0)) > 0.01


def test_a_too_narrow_posterior_fails_the_same_check():
    assert _uniformity_p_value(_ranks(2.0)) < 0.01
