"""Smoke test for benchmarks/bench_trajectory.py (quick mode: 10-step scenes)."""

import json

import numpy as np
import pytest


@pytest.mark.slow  # ~90 s on a loaded 2-core machine (each fit shape and subset compiles)
def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_trajectory")
    out = tmp_path / "trajectory.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["by_scenes"] == json.loads(json.dumps(
        result["by_scenes"]))
    assert [r["scenes"] for r in saved["by_scenes"]] == [4, 8]
    assert [r["agents"] for r in saved["by_agents"]] == [2, 3]
    for row in saved["by_scenes"] + saved["by_agents"]:
        assert row["second"]["compiles"] == 0  # other data, same shapes
        assert row["converged"] and row["cosine"] > 0.9
    assert all(row["first"]["compiles"] > 0 for row in saved["by_scenes"])
    assert all(r["gradients_per_s"] > 0 for r in saved["gradient_rate"])
    assert np.isfinite(saved["loglog_slope_second_call_vs_scenes"])
    assert [r["name"] for r in saved["study"]][0] == "all" and saved["study"][0]["converged"]
    assert (tmp_path / "trajectory_study.png").stat().st_size > 0
