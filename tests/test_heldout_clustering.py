"""Smoke test for benchmarks/heldout_clustering.py (quick mode: one small seed)."""

import json

import pytest

# Shares the small EM problem's compiled programs (tests/conftest.py SMALL_EM).
pytestmark = pytest.mark.xdist_group("small_em")


def test_quick_run_records_oracle_and_em_ari(tmp_path, load_benchmark):
    script = load_benchmark("heldout_clustering")
    out = tmp_path / "heldout.json"
    assert script.main(["--quick", "--out", str(out)]) == 0
    saved = json.loads(out.read_text())
    (row,) = saved["rows"]
    assert row["seed"] == 100 and -1 <= row["em_ari"] <= 1 and -1 <= row["oracle_ari"] <= 1
    assert row["within_tolerance"] == (row["em_ari"] >= row["oracle_ari"] - 0.05)
    assert saved["met"] is False  # quick runs never claim the held-out result


def test_quick_refined_run_records_both_aris(tmp_path, load_benchmark):
    script = load_benchmark("heldout_clustering")
    out = tmp_path / "heldout.json"
    assert script.main(["--quick", "--refine", "--out", str(out)]) == 0
    saved = json.loads(out.read_text())
    (row,) = saved["rows"]
    refined = row["refined"]
    assert -1 <= refined["ari"] <= 1 and refined["score"] >= refined["start_score"]
    assert refined["within_tolerance"] == (refined["ari"] >= row["oracle_ari"] - 0.05)
    assert saved["refined_met"] is False  # quick runs never claim the held-out result
