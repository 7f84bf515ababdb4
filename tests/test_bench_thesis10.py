"""Smoke test for benchmarks/bench_thesis10.py (quick mode: the 10 x 10 thesis grid, 4 runs
of 200k steps per learner, key 2027)."""

import json

import numpy as np
import pytest


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_thesis10")
    out = tmp_path / "thesis10.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved == json.loads(json.dumps(result))  # what it returns is what it wrote
    assert saved["quick"] is True and saved["eval_key"] == bench.EVAL_KEY == 2027
    assert saved["runs"] == 4 and saved["steps_per_run"] >= 200_000
    assert saved["grid"] == "10x10" and saved["optimal_moves"] == 20
    # exact: a uniformly random policy succeeds with probability 9.8e-4 (README)
    assert saved["random_policy_success"] == pytest.approx(9.8e-4, rel=0.01)
    assert sorted(saved["learners"]) == ["no_prior", "prior"]
    for row in saved["learners"].values():
        assert len(row["per_run"]) == 4 and len(row["final_success_rate"]) == 4
        assert all(0 <= r <= b <= 1 for r, b in zip(row["final_success_rate"],
                                                    row["best_success_rate"], strict=True))
    # the prior learner reaches 90% on every run within the budget (52-64k steps in
    # development; median 50k in the full benchmark), the other on none this early
    prior = saved["learners"]["prior"]
    assert prior["reached"] == 4 and prior["steps_to_90"]["median"] < 150_000
    assert np.min(prior["final_success_rate"]) > 0.9
    assert saved["learners"]["no_prior"]["reached"] < 4
