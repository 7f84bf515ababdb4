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
    assert script.main(["--quick", "--refine", "--shortlist", "2", "--merge",
                        "--out", str(out)]) == 0
    saved = json.loads(out.read_text())
    (row,) = saved["rows"]
    for name in ("refined", "screened", "merged"):  # exhaustive, screened, screened + merges
        refined = row[name]
        assert -1 <= refined["ari"] <= 1 and refined["score"] >= refined["start_score"]
        assert refined["within_tolerance"] == (refined["ari"] >= row["oracle_ari"] - 0.05)
    assert saved["shortlist"] == 2
    # Quick runs never claim the held-out result.
    assert not (saved["refined_met"] or saved["screened_met"] or saved["merged_met"])
    with pytest.raises(SystemExit):
        script.main(["--quick", "--merge"])  # --merge needs --shortlist


def test_quick_large_refinement_records_every_search(tmp_path, load_benchmark):
    """benchmarks/refine_large.py on the small EM problem: each search's row."""
    script = load_benchmark("refine_large")
    out = script.main(["--quick", "--rounds", "2", "--exhaustive",
                       "--out", str(tmp_path / "r.json")])
    assert json.loads((tmp_path / "r.json").read_text())["quick"] is True
    assert set(out["searches"]) == {"screened", "screened_merges", "exhaustive"}
    for row in out["searches"].values():
        assert row["score"] >= row["start_score"] and len(row["steps"]) <= 2
        assert row["true_minus_score"] == pytest.approx(out["true_evidence"] - row["score"])
