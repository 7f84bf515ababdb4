"""Smoke test for benchmarks/bench_thesis10.py (quick mode: 4 runs, 200k steps)."""

import json


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_thesis10")
    out = tmp_path / "thesis10.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["eval_key"] == 2027 and saved["grid"] == "10x10"
    assert saved["optimal_moves"] == 20
    prior, plain = saved["learners"]["prior"], saved["learners"]["no_prior"]
    assert prior["reached"] == 4 and len(plain["final_success_rate"]) == 4
    assert result["learners"]["prior"]["per_run"] == prior["per_run"]
