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
    assert row["verdict"] == script.verdict(row["oracle_ari"], row["best_reachable_ari"],
                                            row["true_evidence"], path[-1])
    assert script.verdict(1.0, 0.96, -10.0, -11.0) == "search"
    assert script.verdict(1.0, 0.90, -12.0, -11.0) == "objective"
    assert script.verdict(1.0, 0.90, -10.0, -11.0) == "unresolved"


def test_occam_probe_scores_both_occam_factors(tmp_path, load_benchmark):
    """benchmarks/occam_probe.py --quick: both differences are finite, and where EM's
    partition is the true one (up to labels) both are 0."""
    script = load_benchmark("occam_probe")
    out = tmp_path / "probe.json"
    assert script.main(["--quick", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert np.isfinite(row["truth_minus_em_fisher"]) and np.isfinite(row["truth_minus_em_exact"])
    if row["em_ari"] == 1.0:
        assert abs(row["truth_minus_em_fisher"]) < 1e-3 and abs(row["truth_minus_em_exact"]) < 1e-3
