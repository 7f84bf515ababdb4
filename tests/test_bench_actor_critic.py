"""Smoke test for benchmarks/bench_actor_critic.py (quick mode)."""

import json


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_actor_critic")
    out = tmp_path / "actor_critic.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["ratio"] == result["ratio"]
    vec, loop = saved["vectorised"], saved["python_loop"]
    assert vec["seeds"] == 16 and vec["envs"] == 64
    assert vec["env_steps"] == 16 * 64 * 8 * vec["updates"]
    assert vec["steps_per_s"] > 0 and loop["steps_per_s"] > 0
    assert saved["ratio"] > 10  # batching beats stepping one environment from Python
