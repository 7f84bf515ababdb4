"""Smoke test for benchmarks/bench_fit_overhead.py (quick mode, tiny sizes)."""

import json

import pytest


@pytest.mark.slow
@pytest.mark.xdist_group("small_em")  # its EM fit is the small_em fixture's program
def test_quick_benchmark_splits_compile_from_execute(tmp_path, load_benchmark):
    bench = load_benchmark("bench_fit_overhead")
    out = tmp_path / "fit_overhead.json"
    assert bench.main(["--quick", "--out", str(out)]) == 0
    saved = json.loads(out.read_text())
    methods = {r["method"]: r for r in saved["methods"]}
    assert set(methods) == {"maxent", "margin", "em"}
    for row in methods.values():
        assert 0 <= row["second_compile_s"] <= row["second_wall_s"]
    # The quick EM fit is the small_em fixture's program, which an earlier test in this
    # process may have compiled already; the MaxEnt and margin shapes are the benchmark's own.
    assert methods["maxent"]["first_compiles"] > 0 and methods["margin"]["first_compiles"] > 0
    # A second fit of the same shapes compiles nothing.
    for name in methods:
        assert methods[name]["second_compiles"] == 0, name
    assert saved["cli"][0]["cold_s"] > 0 and saved["cli"][0]["warm_s"] > 0
    # With irl-maxent installed (the bench extra), both bcirl fits are compared with it.
    for row in saved["versus_irl_maxent"].get("rows", []):
        assert row["seed"] == 0 and row["development_seed"] is True
        for name in ("irl_maxent.irl", "irl_maxent.irl_causal", "bcirl.fit_maxent",
                     "bcirl.fit_maxent_map"):
            assert -1 <= row[name]["correlation"] <= 1, name
        assert row["bcirl.fit_maxent_map"]["l2"] == bench.MAP_L2
        assert row["bcirl.fit_maxent_map"]["second_compile_s"] <= row[
            "bcirl.fit_maxent_map"]["seconds"]
