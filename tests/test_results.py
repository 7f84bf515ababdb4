"""IRLResult: the summary.json contract."""

import json

import numpy as np
import pytest

from bcirl.inference.results import IRLResult

CONTRACT = {"method", "num_clusters", "feature_names", "weights", "mixing", "responsibilities",
            "assignments", "log_likelihood", "per_demo_log_likelihood", "runtime_s"}


def test_summary_has_contract_fields_and_round_trips(tmp_path):
    resp = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4]])
    result = IRLResult("em", np.arange(6.0).reshape(2, 3), np.array([0.5, 0.5]), resp,
                       np.array([-1.0, -2.0, -3.5]), ("a", "b", "c"), runtime_s=1.5)
    path = result.save(tmp_path / "fit")
    with open(path) as f:
        summary = json.load(f)
    assert CONTRACT <= set(summary)
    assert summary["num_clusters"] == 2
    assert summary["assignments"] == [0, 1, 0]
    assert summary["log_likelihood"] == -6.5
    assert np.array(summary["weights"]).shape == (2, 3)
    assert np.array(summary["responsibilities"]).shape == (3, 2)


def test_to_arviz_and_predict(tmp_path):
    import jax

    from bcirl.models import InputError
    from bcirl.tasks import block_gridworld

    task = block_gridworld(jax.random.key(0), 2)
    demos = task.demonstrations(jax.random.key(1), 3, expert=0)
    n = demos.num_demos
    point = IRLResult("em", np.asarray(task.true_weights), np.array([0.5, 0.5]),
                      np.full((n, 2), 0.5), np.zeros(n), task.features.names)
    with pytest.raises(InputError, match="point estimate"):
        point.to_arviz()
    pred = point.predict(task.mdp, task.features, demos)
    assert np.array(pred["responsibilities"]).shape == (n, 2)
    draws = {"posterior": {"w": np.zeros((2, 5, 2, 16))},
             "log_likelihood": {"demos": np.zeros((2, 5, n))}}
    bayes = IRLResult("svi", point.weights, point.mixing, point.responsibilities,
                      point.per_demo_log_likelihood, point.feature_names, posterior=draws)
    tree = bayes.to_arviz()
    tree.to_netcdf(tmp_path / "posterior.nc")
    assert "log_likelihood" in tree.children and (tmp_path / "posterior.nc").exists()
