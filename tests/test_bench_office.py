"""Smoke test for benchmarks/bench_office.py (quick mode: coffee, 4 runs, CRM and the
actor-critic with the reach-avoid prior)."""

import json

import pytest

pytestmark = pytest.mark.xdist_group("office_ac")  # shares test_actor_critic_eval's program


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_office")
    out = tmp_path / "office.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["eval_key"] == bench.EVAL_KEY == 2026
    assert sorted(saved["learners"]) == ["ac_init", "crm"]
    prior = saved["learners"]["ac_init"]
    assert len(prior["all_tasks"]["per_run"]) == 4 and prior["budget_steps"] == 16_384
    # the prior critic finds the delivery on every run within 16k steps (8-16k in
    # development); CRM needs far more than that
    assert prior["all_tasks"]["reached"] == 1.0
    assert saved["learners"]["crm"]["all_tasks"]["reached"] < 1.0
    assert result["learners"]["ac_init"]["all_tasks"] == prior["all_tasks"]
