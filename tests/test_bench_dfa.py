"""Smoke test for benchmarks/bench_dfa.py (quick mode)."""

import json


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_dfa")
    out = tmp_path / "dfa.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["rows"] == result["rows"] and saved["quick"] is True
    assert [r["goals"] for r in saved["rows"]] == [2, 3, 4]
    assert [r["dfa_states"] for r in saved["rows"]] == [4, 5, 6]
    assert saved["linear_states"] is True
    assert all(r["labels"] == 2 ** r["atoms"] for r in saved["rows"])
    assert all(r["to_dfa_ms"] < 1000 for r in saved["rows"])
