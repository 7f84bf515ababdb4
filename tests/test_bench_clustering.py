"""Smoke test for benchmarks/bench_clustering.py (quick mode)."""

import json

import numpy as np
import pytest

# Shares the small EM problem's compiled programs (tests/conftest.py SMALL_EM).
pytestmark = pytest.mark.xdist_group("small_em")


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_clustering")
    out = tmp_path / "clustering.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and len(saved["rows"]) == len(result["rows"]) == 1
    row = saved["rows"][0]
    assert row["states"] == 16 and row["demos"] == 12 and row["truncation"] == 4
    assert 0.0 <= row["oracle_ari"] <= 1.0
    for method in ("em", "svi"):
        assert row[method]["seconds"] > 0 and row[method]["num_clusters"] >= 1
        assert np.isfinite(row[method]["log_likelihood"])
    it = row["iteration"]
    # The vmapped and looped iterations compute the same thing.
    assert it["max_abs_diff"] < 1e-3 and it["vmap"] > 0 and it["python_loop"] > 0
