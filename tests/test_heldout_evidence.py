"""Smoke test for benchmarks/heldout_evidence.py (quick mode: one small seed)."""

import json

import numpy as np
import pytest

# Shares the small EM problem's compiled programs (tests/conftest.py SmallEM).
pytestmark = pytest.mark.xdist_group("small_em")


def test_quick_run_scores_the_partitions_and_gives_a_verdict(tmp_path, load_benchmark):
    script = load_benchmark("heldout_evidence")
    out = tmp_path / "evidence.json"
    assert script.main(["--quick", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["seed"] == 100 and np.isfinite(row["true_evidence"])
    path = [row["em_partition_evidence"]] + [step["evidence"] for step in row["greedy"]]
    assert all(np.diff(path) > 0)  # greedy: every step raises it
    assert row["best_reachable_evidence"] == pytest.approx(path[-1])
    assert row["true_minus_best_reachable"] == pytest.approx(row["true_evidence"] - path[-1])
    assert row["verdict"] == ("objective" if row["true_minus_best_reachable"] <= 0
                              else "search")


def test_candidate_partitions_are_one_step_from_the_given_one(load_benchmark):
    script = load_benchmark("heldout_evidence")
    labels = np.array([0, 0, 0, 1, 1, 2])
    loglik = np.log(np.array([[.8, .1, .1], [.7, .2, .1], [.2, .7, .1], [.1, .8, .1],
                              [.3, .6, .1], [.1, .2, .7]]))
    dissolved = dict(script.dissolves(labels, loglik, np.log(np.full(3, 1 / 3))))
    # Cluster 2's one demonstration goes to cluster 1, which explains it better than 0.
    assert dissolved[(2,)].tolist() == [0, 0, 0, 1, 1, 1]
    assert set(np.unique(dissolved[(0,)])) <= {1, 2}
    moved = dict(script.moves(labels, loglik))
    # From cluster 0 to 1, the member that 1 explains best (the third) moves first.
    assert moved[(0, 1, 1)].tolist() == [0, 0, 1, 1, 1, 2]
    assert (2, 0, 1) not in moved  # a one-member cluster has no proper part to move
    assert len(moved) == 2 * 2 + 1 * 2  # (|k| - 1) per (k, j): 2 for k = 0 and 1 for k = 1
