"""IRLResult: the summary.json contract."""

import json

import numpy as np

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
