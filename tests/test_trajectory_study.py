"""The feature-set study (inference/trajectory_study.py) on 8 crossing scenes of 20 steps,
seed 0 (fixed before running): which subsets fit, why the others cannot, the table.

Slow (~50 s on a loaded 2-core machine: five fits of five shapes, each compiled)."""

import jax
import numpy as np
import pytest

from bcirl.inference.trajectory_maxent import make_trajectory_problem
from bcirl.inference.trajectory_study import STUDY_SUBSETS, feature_set_study, study_table
from bcirl.models.trajectory import FEATURES, TrajectoryModel
from bcirl.tasks.crossing import crossing_task

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("trajectory_study")]


@pytest.fixture(scope="module")
def study():
    task = crossing_task(jax.random.key(0), 8, num_agents=3, horizon=20)
    return task, feature_set_study(task.scenes, task.controls, max_iterations=60)


def test_subsets_with_both_control_costs_converge_and_the_others_are_improper(study):
    task, rows = study
    by_name = {row.name: row for row in rows}
    assert list(by_name) == list(STUDY_SUBSETS)
    for name in ("all", "no_prediction"):
        assert by_name[name].converged and np.isfinite(by_name[name].final_nll)
        assert np.all(np.diff(by_name[name].history) <= 1e-6 * np.abs(by_name[name].history[1:]))
    # Without a cost on a control channel the fit is improper (no start gives a finite
    # likelihood) or, where the prediction term happens to curve the last control, fits far
    # worse than the full model.
    for name in ("velocity_control", "heading_control", "no_control"):
        row = by_name[name]
        assert row.status == "improper" or row.final_nll > 1.1 * by_name["all"].final_nll, row
        if row.status == "improper":
            assert not row.converged and row.iterations == 1 and row.final_nll == np.inf
    assert by_name["no_control"].status == "improper"
    # Proximity now and one step ahead are nearly collinear: without the prediction term,
    # the proximity weight takes (about) the sum of the two.
    both = by_name["all"].weights[2:].sum()
    np.testing.assert_allclose(by_name["no_prediction"].weights[2], both, rtol=0.1)
    table = study_table(rows)
    assert table.count("\n") == len(rows) + 1 and "improper" in table


def test_the_last_control_is_seen_only_by_its_effort_and_the_prediction_term(study):
    """The structural reason for the improper fits, checked on the feature Hessians: the last
    acceleration (index d - 2) and turn rate (d - 1) have zero curvature under the goal and
    proximity features."""
    task, _ = study
    model = TrajectoryModel(features=FEATURES)
    hess = np.asarray(make_trajectory_problem(model, task.scenes, task.controls)
                      .expansion.hessians)[:8]  # (N, D, d, d)
    d = hess.shape[-1]
    for k, name in enumerate(FEATURES):
        for j, channel in ((d - 2, "effort_velocity"), (d - 1, "effort_heading")):
            seen = np.abs(hess[:, k, j, :]).max()
            if name in ("goal", "proximity") or (name.startswith("effort_")
                                                 and name != channel):
                assert seen < 1e-6, (name, j, seen)
            if name in ("effort", channel):
                np.testing.assert_allclose(hess[:, k, j, j], -0.2, rtol=1e-5)
