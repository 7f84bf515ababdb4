"""Continuous-trajectory fits on degenerate input (inference/relent.py,
inference/trajectory_maxent.py, models/trajectory*.py, tasks/crossing.py): each gives one
clear `InputError` or an honest status, never a meaningless fit reported as converged."""

import jax
import numpy as np
import pytest

from bcirl.inference import fit_relent, fit_trajectory_maxent
from bcirl.models import InputError, save_trajectories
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


@pytest.mark.parametrize("scale", [1e-30, 1e-6, 5e-3])
def test_relent_refuses_a_proposal_negligible_against_the_controls(scale):
    # perturbations far below the controls' size never leave the demonstrations: log Z is
    # the proposal's normaliser (on 12 crossing scenes of 20 steps sd 1e-30 gave weights
    # (-0.04, 0.46, 1.00, 1.00), log-likelihood +32,344, "converged", median ESS 2.5 as at
    # sd 1), so the sd must be at least 1% of the controls' RMS (here 1: at least 0.01)
    scenes, _ = _still_scenes()
    controls = np.ones((2, 3, 2))
    with pytest.raises(InputError, match=rf"scale {scale:g} is negligible against the "
                                         r"demonstrations' controls \(RMS 1 .* at least 0.01"):
        fit_relent(jax.random.key(0), LQ2, scenes, controls, scale=scale)


def test_relent_refuses_perturbations_lost_to_rounding():
    # zero controls have no size to compare with; sd 1e-30 around them changes no feature
    # in float32 (the squares underflow), so the dual is flat and its start was the answer
    scenes, controls = _still_scenes()
    with pytest.raises(InputError, match="change no feature of any demonstration"):
        fit_relent(jax.random.key(0), LQ2, scenes, controls, scale=1e-30)


def test_cli_refuses_a_negligible_proposal_scale_in_one_line(tmp_path, one_line_error):
    scenes, _ = _still_scenes()
    save_trajectories(tmp_path / "t.npz", LQ2, scenes, np.ones((2, 3, 2)))
    line = one_line_error(["fit", "--trajectories", str(tmp_path / "t.npz"), "--method",
                           "trajectory", "--partition", "importance", "--proposal-scale",
                           "1e-30", "--out", str(tmp_path / "o")])
    assert "proposal_scale (--proposal-scale) 1e-30 is negligible" in line
    assert not (tmp_path / "o").exists()


def _lonely(n=3, steps=4):
    """Scenes whose one other agent is padding (mask 0): proximity is exactly 0 everywhere."""
    rng = np.random.default_rng(5)
    zeros = np.zeros
    scenes = Scene(zeros((n, 4)), np.ones((n, 2)), zeros((n, 1, steps + 1, 2)), zeros((n, 1)))
    return scenes, rng.normal(size=(n, steps, 2))


PROX = TrajectoryModel(features=("goal", "effort", "proximity", "predicted_proximity"),
                       dynamics="double_integrator")


def test_laplace_fit_refuses_features_that_never_vary():
    # the proximity weights do not enter the likelihood: they stayed at their start (1.0)
    # and were reported as learned, "converged"
    scenes, controls = _lonely()
    with pytest.raises(InputError, match=r"feature\(s\) \['proximity', 'predicted_proximity'\] "
                                         r"do not vary with the controls at any demonstration"):
        fit_trajectory_maxent(PROX, scenes, controls)
    fit = fit_trajectory_maxent(LQ2, scenes, controls)  # without them: a proper fit
    assert fit.converged


def test_relent_refuses_features_that_never_vary():
    scenes, controls = _lonely()
    with pytest.raises(InputError, match=r"\['proximity', 'predicted_proximity'\] do not vary "
                                         r"with the controls in any of the sampled"):
        fit_relent(jax.random.key(0), PROX, scenes, controls)


def test_cli_refuses_features_that_never_vary_in_one_line(tmp_path, one_line_error):
    scenes, controls = _lonely()
    save_trajectories(tmp_path / "t.npz", PROX, scenes, controls)
    for partition in ("laplace", "importance"):
        line = one_line_error(["fit", "--trajectories", str(tmp_path / "t.npz"), "--method",
                               "trajectory", "--partition", partition, "--out",
                               str(tmp_path / "o")])
        assert "['proximity', 'predicted_proximity'] do not vary with the controls" in line


@pytest.mark.parametrize("kwargs, match", [
    (dict(dt=1e20), r"dt must be a positive number of seconds in \[1e-06, 1e\+06\]"),
    (dict(dt=1e-30), r"dt must be a positive number of seconds in \[1e-06, 1e\+06\]"),
    (dict(radius=1e20), r"radius must be a positive length in \[1e-06, 1e\+06\]"),
    (dict(radius=1e-20), r"radius must be a positive length in \[1e-06, 1e\+06\]"),
])
def test_model_scales_outside_float32s_reach_are_refused(kwargs, match):
    # dt^2 and 1 / radius^2 overflowed float32, and the fits called the data "improper"
    with pytest.raises(InputError, match=match):
        TrajectoryModel(**kwargs)


def _scaled(coordinates=1.0, controls=1.0, n=2, steps=3):
    rng = np.random.default_rng(2)
    scenes = Scene(rng.normal(size=(n, 4)) * coordinates, rng.normal(size=(n, 2)) * coordinates,
                   rng.normal(size=(n, 1, steps + 1, 2)) * coordinates, np.ones((n, 1)))
    return scenes, rng.normal(size=(n, steps, 2)) * controls


@pytest.mark.parametrize("dynamics", ["double_integrator", "unicycle"])
@pytest.mark.parametrize("coordinates, controls, match", [
    (1e20, 1.0, r"its feature 'goal' overflows float32 .* coordinates up to [0-9.]+e\+20"),
    (1e15, 1.0, r"its feature 'goal' is -[0-9.]+e\+2[89] \(beyond 1e\+06"),  # sat at the start
    (1.0, 1e20, r"its feature 'goal' is .*beyond 1e\+06.* controls up to [0-9.]+e\+20"),
])
def test_features_beyond_float32s_range_name_the_scales_not_improperness(
        dynamics, coordinates, controls, match):
    scenes, u = _scaled(coordinates, controls)
    model = TrajectoryModel(features=("goal", "effort", "proximity"), dynamics=dynamics)
    for fit in (lambda: fit_trajectory_maxent(model, scenes, u),
                lambda: fit_relent(jax.random.key(0), model, scenes, u)):
        with pytest.raises(InputError, match="demonstration 0: " + match) as err:
            fit()
        assert "improper" not in str(err.value)


def test_scene_values_beyond_float32_are_refused_before_the_cast():
    scenes, u = _scaled()
    scenes = scenes._replace(goal=np.full((2, 2), 1e40))  # finite in float64, inf in float32
    with pytest.raises(InputError, match=r"scenes.goal has 1e\+40 at index \(0, 0\), beyond the "
                                         r"float32 range"):
        fit_trajectory_maxent(LQ2, scenes, u)


def test_cli_names_the_scale_in_one_line(tmp_path, one_line_error):
    scenes, u = _scaled(coordinates=1e20)
    save_trajectories(tmp_path / "far.npz", LQ2, scenes, u)
    line = one_line_error(["fit", "--trajectories", str(tmp_path / "far.npz"), "--method",
                           "trajectory", "--out", str(tmp_path / "o")])
    assert "overflows float32" in line and "coordinates up to" in line
    assert "improper" not in line
    with np.load(tmp_path / "far.npz") as f:
        arrays = dict(f)
    np.savez(tmp_path / "slow.npz", **(arrays | {"dt": np.array(1e20)}))
    line = one_line_error(["fit", "--trajectories", str(tmp_path / "slow.npz"), "--method",
                           "trajectory", "--out", str(tmp_path / "o")])
    assert "dt must be a positive number of seconds in [1e-06, 1e+06]" in line
