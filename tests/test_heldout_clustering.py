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


def test_quick_occam_run_fits_under_both_curvatures(tmp_path, load_benchmark):
    """benchmarks/heldout_occam.py on the small EM problem: the default pipeline under the
    empirical Fisher and the exact Hessian, each row scored against the oracle."""
    script = load_benchmark("heldout_occam")
    out = tmp_path / "occam.json"
    assert script.main(["--quick", "--out", str(out)]) == 0
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["held_out"] is False
    (row,) = saved["rows"]
    for occam in ("fisher", "hessian"):
        fit = row[occam]
        assert fit["occam"] == occam  # what the fit used, from its own extras
        assert -1 <= fit["ari"] <= 1 and fit["num_clusters"] >= 1
        assert fit["within_tolerance"] == (fit["ari"] >= row["oracle_ari"] - 0.05)
    assert saved["decision"]["within_tolerance"] == {
        c: int(row[c]["within_tolerance"]) for c in ("fisher", "hessian")}
    with pytest.raises(SystemExit):
        script.main(["--quick", "--ninth"])  # one seed set at a time


def test_occam_rule_fails_on_each_clause_alone(load_benchmark):
    """The pre-registered rule of heldout_occam.py: every clause can fail by itself."""
    decide = load_benchmark("heldout_occam").decide

    def row(fisher, hessian, seconds=(1.0, 1.0), oracle=1.0):
        return {"oracle_ari": oracle, **{
            c: {"ari": a, "within_tolerance": a >= oracle - 0.05, "seconds": s}
            for c, a, s in (("fisher", fisher, seconds[0]), ("hessian", hessian, seconds[1]))}}

    good = [row(0.9, 1.0), row(1.0, 1.0)]
    assert decide(good)["hessian_default"] is True
    tie = [row(1.0, 1.0), row(0.9, 0.9)]
    assert decide(tie)["clauses"] == {"more_within_tolerance": False,
                                       "at_most_one_lower": True, "time_ratio_ok": True}
    two_lower = [row(0.9, 1.0), row(0.9, 1.0), row(0.9, 1.0), row(0.8, 0.7), row(0.8, 0.7)]
    assert decide(two_lower)["clauses"]["at_most_one_lower"] is False
    assert decide(two_lower)["hessian_default"] is False
    slow = [row(0.9, 1.0, seconds=(1.0, 1.6))]
    assert decide(slow)["clauses"] == {"more_within_tolerance": True,
                                        "at_most_one_lower": True, "time_ratio_ok": False}


def test_quick_refit_run_compares_both_optimisers(tmp_path, load_benchmark):
    """benchmarks/heldout_refit.py on the small EM problem: the default pipeline with the new
    L-BFGS refit and with optax's, one process each, scored against the oracle."""
    script = load_benchmark("heldout_refit")
    out = tmp_path / "refit.json"
    assert script.main(["--quick", "--out", str(out)]) == 0
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["held_out"] is False
    for variant in ("lbfgs", "optax"):
        (fit,) = saved["rows"][variant]
        assert fit["refit"] == variant  # what the fit used, from its own extras
        assert -1 <= fit["ari"] <= 1 and fit["num_clusters"] >= 1
        assert fit["within_tolerance"] == (fit["ari"] >= fit["oracle_ari"] - 0.05)
    assert not list(tmp_path.glob("*.part"))
    with pytest.raises(SystemExit):
        script.main(["--quick", "--twelfth"])


def test_refit_rule_fails_on_each_clause_alone(load_benchmark):
    """The pre-registered rule of heldout_refit.py: each clause can fail by itself."""
    decide = load_benchmark("heldout_refit").decide

    def rows(new, old, oracle=1.0):
        return {v: [{"ari": a, "within_tolerance": a >= oracle - 0.05, "seconds": 1.0}
                    for a in aris] for v, aris in (("lbfgs", new), ("optax", old))}

    assert decide(rows([1.0, 0.9], [1.0, 0.9]))["keep_lbfgs"] is True
    fewer = decide(rows([1.0, 0.94, 0.9], [1.0, 1.0, 0.9]))
    assert fewer["clauses"] == {"at_least_as_many_within_tolerance": False,
                                "at_most_one_lower": True}
    two_lower = decide(rows([1.0, 1.0, 0.7, 0.7], [0.9, 0.9, 0.8, 0.8]))
    assert two_lower["clauses"] == {"at_least_as_many_within_tolerance": True,
                                    "at_most_one_lower": False}
