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


def test_overlap_components_count_demonstrations_that_share_no_feature(load_benchmark):
    from types import SimpleNamespace

    bench = load_benchmark("bench_clustering")
    # 4 states, one feature each; demonstrations 0-1 share state 1, 2 and 3 are alone.
    features = SimpleNamespace(values=np.eye(4)[:, None, :])
    demos = SimpleNamespace(states=np.array([[0, 1, 0], [1, 1, 0], [2, 2, 0], [3, 0, 0]]),
                            lengths=np.array([2, 2, 1, 1]))
    # Padding past a length (state 0 in rows 2 and 3) is not a visit.
    out = bench.overlap_components(SimpleNamespace(features=features), demos,
                                   np.array([0, 0, 1, 1]))
    assert out["components"] == 3 and out["expert_components"] == [1, 2]
    assert out["features_per_demo"] == pytest.approx((2 + 1 + 1 + 1) / 4)
