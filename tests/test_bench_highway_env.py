"""Smoke test for benchmarks/bench_highway_env.py (quick mode: 4-step episodes, no SVI)."""

import json

import numpy as np
import pytest


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_highway_env")
    out = tmp_path / "highway_env.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["duration"] == 4
    assert saved["throughput"][0]["workers"] == 1 and saved["throughput"][0]["steps"] > 0
    row = saved["rows"][0]
    assert row == result["rows"][0] and row["seed"] == bench.SEEDS[0] and row["demos"] == 5
    assert sum(row["cluster_sizes"]) == 5 and -1 <= row["ari"] <= 1
    assert [sum(m) for m in row["members"]] == row["cluster_sizes"]
    assert saved["no_ops"] == "mask"
    assert np.isfinite(row["held_out_log_likelihood"]["em"])
    assert set(row["aggressive_weights"]) == {"speed", "speed_squared", "headway",
                                              "lane_change", "right_lane", "collision"}
    assert saved["svi"] is None  # the quick run skips SVI


def test_negative_seeds_are_refused_with_one_line_before_any_simulation(capsys, load_benchmark):
    bench = load_benchmark("bench_highway_env")
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["--seeds", "301", "-3"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "--seeds must be whole numbers >= 0" in err
    assert "Traceback" not in err


def test_split_description_counts_the_recorded_steps(load_benchmark):
    """`highway_splits.describe` against a direct count over one quick data set's drivers."""
    from bcirl.tasks.highway import SimulatorConfig, generate_highway

    splits = load_benchmark("highway_splits")
    data = generate_highway(3, (2, 2, 1), 0, SimulatorConfig(duration=4), workers=1)
    rows = np.array([0, 2, 4])
    got = splits.describe(data, rows)
    states = np.asarray(data.demos.states)[rows]
    actions = np.asarray(data.demos.actions)[rows]
    live = [(i, t) for i, n in zip(range(3), np.asarray(data.demos.lengths)[rows], strict=True)
            for t in range(n) if states[i, t] != data.abstraction.crashed]
    assert got["drivers"] == 3 and got["steps"] == len(live)
    for name, a in splits.ACTIONS.items():
        assert got["action_share"][name] == pytest.approx(
            np.mean([actions[i, t] == a for i, t in live]))
    lanes = [data.abstraction.decode(states[i, t])[0] for i, t in live]
    assert got["mean_lane"] == pytest.approx(np.mean(lanes))
    assert sum(got["action_share"].values()) == pytest.approx(1.0)
