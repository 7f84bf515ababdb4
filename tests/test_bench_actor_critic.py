"""Smoke test for benchmarks/bench_actor_critic.py (quick mode)."""

import importlib.util
import json
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_actor_critic.py"


def test_quick_benchmark_writes_results(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_actor_critic", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "actor_critic.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["ratio"] == result["ratio"]
    vec, loop = saved["vectorised"], saved["python_loop"]
    assert vec["seeds"] == 16 and vec["envs"] == 64
    assert vec["env_steps"] == 16 * 64 * 8 * vec["updates"]
    assert vec["steps_per_s"] > 0 and loop["steps_per_s"] > 0
    assert saved["ratio"] > 10  # batching beats stepping one environment from Python
