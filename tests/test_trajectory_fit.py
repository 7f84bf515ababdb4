"""Trajectory MaxEnt IRL (inference/trajectory_maxent.py): recovery of known weights, the
L-BFGS objective never increasing, the exact linear-quadratic case, compile-once, bad input.

Seeds fixed before running: crossing recovery 0, 1, 2; linear-quadratic 10."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference.trajectory_maxent import (
    fit_trajectory_maxent,
    make_trajectory_problem,
    select_features,
    trajectory_objective,
)
from bcirl.models import InputError
from bcirl.models.trajectory import FEATURES, TrajectoryModel
from bcirl.profiling import CompileCounter
from bcirl.tasks.crossing import crossing_task

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("trajectory_fit")


def _cosine(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def tasks():
    """16 scenes of 3 agents for each of the seeds 0, 1, 2 (one compiled demonstrator)."""
    return {seed: crossing_task(jax.random.key(seed), 16, num_agents=3) for seed in (0, 1, 2)}


@pytest.mark.slow  # ~40 s on a loaded 2-core machine (three 50-step data sets)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_the_demonstrators_weights(tasks, seed):
    task = tasks[seed]
    fit = fit_trajectory_maxent(task.model, task.scenes, task.controls)
    assert fit.converged
    assert _cosine(fit.weights[0], task.weights) > 0.95
    # The goal and effort weights (well identified) within 15 %.
    np.testing.assert_allclose(fit.weights[0, :2], task.weights[:2], rtol=0.15)
    history = fit.history
    assert np.all(np.isfinite(history)) and len(history) == fit.extras["iterations"]
    assert np.all(np.diff(history) <= 1e-6 * np.abs(history[1:])), history
    # The history is the objective at the recorded weights.
    problem = make_trajectory_problem(task.model, task.scenes, task.controls)
    w_hist = np.asarray(fit.extras["weight_history"])
    assert w_hist.shape == (len(history), 4)
    np.testing.assert_allclose(float(trajectory_objective(jnp.asarray(w_hist[-1]), problem)),
                               history[-1], rtol=1e-5)


def test_linear_quadratic_fit_is_consistent():
    """Double integrator, quadratic features: the Laplace likelihood is exact, so the fit is
    the maximum-likelihood estimate and lands within a few standard errors of the truth."""
    model = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator")
    w = np.array([1.5, 0.5])
    task = crossing_task(jax.random.key(10), 48, weights=w, model=model, horizon=20)
    fit = fit_trajectory_maxent(model, task.scenes, task.controls)
    assert fit.converged
    np.testing.assert_allclose(fit.weights[0], w, rtol=0.1)


@pytest.mark.slow
def test_second_fit_of_the_same_shapes_compiles_nothing(tasks):
    a, b = tasks[0], tasks[1]
    fit_trajectory_maxent(a.model, a.scenes, a.controls, max_iterations=30)
    # 13 other scenes pad to the same bucket (16); another cap.
    fewer = jax.tree.map(lambda x: np.asarray(x)[:13], b.scenes)
    with CompileCounter() as counter:
        fit_trajectory_maxent(b.model, fewer, np.asarray(b.controls)[:13], max_iterations=40)
    assert counter.compiles == 0, f"{counter.compiles} programs compiled"


def test_bad_input_is_refused():
    task = crossing_task(jax.random.key(0), 2, num_agents=2, horizon=10)
    model, scenes, controls = task.model, task.scenes, np.asarray(task.controls)
    with pytest.raises(InputError, match=r"controls must have shape \(N, T, 2\)"):
        fit_trajectory_maxent(model, scenes, controls[:, :5])
    bad = controls.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(InputError, match=r"controls has a non-finite value \(nan\) at index "
                                         r"\(1, 3, 0\)"):
        fit_trajectory_maxent(model, scenes, bad)
    with pytest.raises(InputError, match=r"init_weights must have shape \(4,\)"):
        fit_trajectory_maxent(model, scenes, controls, init_weights=[1.0])
    with pytest.raises(InputError, match="model must be a TrajectoryModel"):
        fit_trajectory_maxent("unicycle", scenes, controls)
    with pytest.raises(InputError, match="max_iterations"):
        fit_trajectory_maxent(model, scenes, controls, max_iterations=0)
    with pytest.raises(InputError, match="l2"):
        fit_trajectory_maxent(model, scenes, controls, l2=-1.0)


def test_problem_without_derivatives_keeps_the_features():
    task = crossing_task(jax.random.key(0), 2, num_agents=2, horizon=10)
    full = make_trajectory_problem(task.model, task.scenes, task.controls)
    bare = make_trajectory_problem(task.model, task.scenes, task.controls, derivatives=False)
    np.testing.assert_array_equal(bare.expansion.features, full.expansion.features)
    assert bare.expansion.jacobian.shape == (2, 4, 0)
    assert full.expansion.hessians.shape == (2, 4, 20, 20)


def test_selected_features_are_the_problem_of_the_smaller_model():
    """`select_features` (the feature-set study's shared expansion) gives the problem that
    `make_trajectory_problem` builds for the subset model itself, in the subset's order."""
    task = crossing_task(jax.random.key(0), 2, num_agents=2, horizon=10)
    full = TrajectoryModel(features=FEATURES)
    sub = TrajectoryModel(features=("predicted_proximity", "goal", "effort_heading"))
    got = select_features(make_trajectory_problem(full, task.scenes, task.controls), full, sub)
    want = make_trajectory_problem(sub, task.scenes, task.controls)
    for a, b in zip(got.expansion, want.expansion, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    with pytest.raises(InputError, match="lacks"):
        select_features(want, sub, full)
    with pytest.raises(InputError, match="more than features"):
        select_features(got, full, TrajectoryModel(features=sub.features, dt=0.2))
