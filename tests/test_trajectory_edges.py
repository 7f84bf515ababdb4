"""Continuous-trajectory fits on degenerate input (inference/relent.py,
inference/trajectory_maxent.py, models/trajectory*.py, tasks/crossing.py): each gives one
clear `InputError` or an honest status, never a meaningless fit reported as converged."""

import jax
import numpy as np

from bcirl.inference import fit_relent, fit_trajectory_maxent
from bcirl.models.trajectory import Scene, TrajectoryModel

LQ2 = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator")


def _still_scenes(n=2, steps=3):
    """Zero controls at the goal: the exact optimum, so every perturbation is worse."""
    zeros = np.zeros
    return Scene(zeros((n, 4)), zeros((n, 2)), zeros((n, 1, steps + 1, 2)), zeros((n, 1))), \
        zeros((n, steps, 2))


def test_relent_reports_a_run_away_fit_as_diverged_not_converged():
    # every perturbation of an optimal demonstration has more effort and more distance to
    # the goal: the sampled likelihood grows without bound and L-BFGS runs to |w| ~ 1e16,
    # which the dual's tolerance called converged
    scenes, controls = _still_scenes()
    fit = fit_relent(jax.random.key(1), LQ2, scenes, controls)
    assert fit.extras["status"] == "diverged" and not fit.converged
    assert np.max(np.abs(fit.weights)) > 1e6
    bounded = fit_relent(jax.random.key(1), LQ2, scenes, controls, l2=10.0, scale=0.5)
    assert bounded.extras["status"] == "converged" and bounded.converged


def test_laplace_fit_reports_weights_still_doubling_as_diverged():
    # effort the only feature at zero controls: the likelihood rises forever with its
    # weight, the gradient shrinks like 1 / w, and the tolerance stopped at w ~ 5e5
    scenes, controls = _still_scenes()
    model = TrajectoryModel(features=("effort",), dynamics="double_integrator")
    fit = fit_trajectory_maxent(model, scenes, controls)
    assert fit.extras["status"] == "diverged" and not fit.converged
