"""Smoke test for benchmarks/bench_highway_clustering.py (quick mode)."""

import json

import numpy as np


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_highway_clustering")
    out = tmp_path / "highway_clustering.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["states"] == 3072 and saved["features"] == 6
    assert len(saved["rows"]) == len(result["rows"]) == 1
    row = saved["rows"][0]
    assert row["demos"] == 6 and 1 <= row["num_clusters"] <= 3
    assert -1.0 <= row["ari"] <= 1.0 and -1.0 <= row["oracle_ari"] <= 1.0
    assert row["first_call_s"] > 0 and row["second_call_s"] > 0
    assert np.isfinite(row["log_likelihood"]) and sum(row["cluster_sizes"]) == 6
