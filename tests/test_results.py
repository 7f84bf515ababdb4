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


def _features(d=2):
    from bcirl.models import Features

    return Features(np.zeros((3, 2, d)), tuple("ab"[:d]))


@pytest.mark.parametrize("text, message", [
    ("", "not valid JSON"),
    ('{"weights": [[1, 2]], "mix', "not valid JSON"),
    ("[1, 2]", "must hold a JSON object"),
    ('{"mixing": [1]}', "'weights' is missing"),
    ('{"weights": [[1, 2]]}', "'mixing' is missing"),
    ('{"weights": [["1", 2]], "mixing": [1]}', "weights must be a list of lists"),
    ('{"weights": [[true, 2]], "mixing": [1]}', "weights must be a list of lists"),
    ('{"weights": [1, 2], "mixing": [1]}', "weights must be a list of lists"),
    ('{"weights": [[1, 2], [3]], "mixing": [0.5, 0.5]}', "rows of one length"),
    ('{"weights": [], "mixing": []}', "at least one cluster"),
    ('{"weights": [[NaN, 2]], "mixing": [1]}', "token NaN"),
    ('{"weights": [[1e400, 2]], "mixing": [1]}', "overflows"),
    ('{"weights": [[1e39, 2]], "mixing": [1]}', "weights must be finite"),
    ('{"weights": [[1, 2, 3]], "mixing": [1]}', r"shape \(K, 2\)"),
    ('{"weights": [[1, 2]], "mixing": [0]}', "summing to 1"),
    ('{"weights": [[1, 2], [3, 4]], "mixing": [1.5, -0.5]}', "non-negative"),
    ('{"weights": [[1, 2]], "mixing": [0.5, 0.5]}', "mixing must be 1"),
    ('{"weights": [[1, 2]], "mixing": [1], "num_clusters": 2}', "num_clusters is 2"),
    ('{"weights": [[1, 2]], "mixing": [1], "feature_names": ["x", "y"]}', "feature_names"),
])
def test_load_summary_names_the_broken_field(tmp_path, text, message):
    from bcirl.inference.results import load_summary
    from bcirl.models import InputError

    (tmp_path / "summary.json").write_text(text)
    with pytest.raises(InputError, match=message):
        load_summary(tmp_path, _features())


def test_load_summary_reads_a_saved_result(tmp_path):
    from bcirl.inference.results import load_summary
    from bcirl.models import InputError

    result = IRLResult("em", np.array([[1.0, -1.0], [0.5, 2.0]]), np.array([0.25, 0.75]),
                       np.full((3, 2), 0.5), np.array([-1.0, -2.0, -3.5]), ("a", "b"))
    summary = load_summary(result.save(tmp_path / "fit"), _features())
    np.testing.assert_array_equal(summary["weights"], result.weights)
    np.testing.assert_array_equal(summary["mixing"], result.mixing)
    with pytest.raises(InputError, match="no fit found"):
        load_summary(tmp_path / "nowhere")


def test_non_finite_fits_are_not_saved_and_diagnostics_become_null(tmp_path):
    from bcirl.models import InputError

    args = (np.array([[1.0, -1.0]]), np.ones(1), np.ones((3, 1)), np.array([-1.0, -2, -3]),
            ("a", "b"))
    bad = IRLResult("maxent", np.array([[np.nan, 1.0]]), *args[1:])
    with pytest.raises(InputError, match=r"non-finite weights \(nan at \[0, 0\]\)"):
        bad.save(tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
    odd = IRLResult("em", *args, history=np.array([-5.0, np.nan]),
                    extras={"restart_scores": [1.0, -np.inf]})
    summary = json.loads(open(odd.save(tmp_path / "odd")).read())
    assert summary["history"] == [-5.0, None] and summary["restart_scores"] == [1.0, None]


def test_from_clusters_sorts_clusters_by_mass_and_renormalises_the_mixing():
    resp = np.array([[0.9, 0.1], [0.2, 0.8], [0.1, 0.9]])
    result = IRLResult.from_clusters(
        "em", ("a", "b"), np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([1.0, 3.0]), resp,
        np.array([-1.0, -2.0, -3.0]), history=[-7.0, -6.0], converged=True, runtime_s=0.5,
        extras={})
    assert result.weights.tolist() == [[0.0, 1.0], [1.0, 0.0]]  # the heavier cluster first
    assert result.mixing.tolist() == [0.75, 0.25]
    assert result.responsibilities.tolist() == resp[:, ::-1].tolist()
    assert result.assignments.tolist() == [1, 0, 0] and result.log_likelihood == -6.0
    assert result.feature_names == ("a", "b") and result.method == "em"
