"""Bayesian trajectory IRL by NUTS (inference/trajectory_bayes.py) on the linear-quadratic
case (exact likelihood), seeds 40 (data) and 41 (chains), fixed before running: the posterior
centres on the MAP with the spread of the curvature at the MAP, chains mix, ArviZ form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference.trajectory_bayes import fit_trajectory_nuts
from bcirl.inference.trajectory_maxent import make_trajectory_problem, trajectory_objective
from bcirl.models import InputError
from bcirl.models.trajectory import TrajectoryModel
from bcirl.tasks.crossing import crossing_task

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("trajectory_bayes")

LQ = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator", dt=0.5)


@pytest.fixture(scope="module")
def task():
    return crossing_task(jax.random.key(40), 24, weights=[1.0, 1.0], model=LQ, horizon=3)


@pytest.fixture(scope="module")
def fitted(task):
    fit = fit_trajectory_nuts(jax.random.key(41), LQ, task.scenes, task.controls,
                              num_chains=2, num_warmup=200, num_samples=300, prior_scale=10.0)
    return task, fit


@pytest.mark.slow  # ~40 s on a loaded 2-core machine (the NUTS program compiles)
def test_posterior_matches_the_curvature_at_the_map(fitted):
    task, fit = fitted
    assert max(fit.extras["r_hat"], 1.0) < 1.05 and fit.extras["divergences"] == 0
    problem = make_trajectory_problem(LQ, task.scenes, task.controls)
    n = 24

    def neg_log_posterior(w):
        return n * trajectory_objective(w, problem) + 0.5 * jnp.sum(w**2) / 10.0**2

    map_w = jnp.asarray(fit.extras["map_weights"])
    cov = np.linalg.inv(np.asarray(jax.hessian(neg_log_posterior)(map_w)))
    sd = np.sqrt(np.diag(cov))
    np.testing.assert_allclose(fit.extras["weights_sd"], sd, rtol=0.3)
    assert np.all(np.abs(fit.weights[0] - np.asarray(map_w)) < 0.5 * sd)
    # The truth is inside the posterior's bulk.
    assert np.all(np.abs(fit.weights[0] - np.asarray(task.weights)) < 3 * sd)


@pytest.mark.slow
def test_arviz_form(fitted):
    _, fit = fitted
    tree = fit.to_arviz()
    assert tree.posterior["weights"].shape == (2, 300, 1, 2)
    assert tree.log_likelihood["demonstrations"].shape == (2, 300, 24)
    # The common layout of every posterior (posterior_tree): named dims and feature names.
    assert tree.posterior["weights"].dims == ("chain", "draw", "cluster", "feature")
    assert list(tree.posterior["feature"].values) == list(fit.feature_names)
    assert tree.observed_data["controls"].dims[:2] == ("demo", "step")
    assert tree.attrs["inference"] == "mcmc"
    assert 1 <= fit.extras["leapfrog_steps_mean"] <= 2**8 - 1  # the tree depth is capped at 8


def test_bad_input_is_refused(task):
    with pytest.raises(InputError, match="num_chains"):
        fit_trajectory_nuts(jax.random.key(0), LQ, task.scenes, task.controls, num_chains=0)
    with pytest.raises(InputError, match="prior_scale"):
        fit_trajectory_nuts(jax.random.key(0), LQ, task.scenes, task.controls,
                            prior_scale=-1.0)
    with pytest.raises(InputError, match="improper"):
        fit_trajectory_nuts(jax.random.key(0), TrajectoryModel(
            features=("effort_velocity",), dynamics="double_integrator", dt=0.5), task.scenes,
            task.controls)
