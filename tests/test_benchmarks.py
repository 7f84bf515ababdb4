"""Smoke test for benchmarks/bench_soft_bellman.py (quick mode, tiny grids)."""

import importlib.util
import json
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_soft_bellman.py"


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_soft_bellman", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_quick_benchmark_writes_results_and_agrees_with_dense(tmp_path):
    bench = load_bench()
    out = tmp_path / "soft_bellman.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["rows"] == result["rows"]
    assert [r["states"] for r in saved["rows"]] == [16, 64]
    for row in saved["rows"]:
        assert row["jax_s"] > 0 and row["dense_s"] > 0 and np.isfinite(row["value"])
        # Same likelihood and gradient as the dense NumPy implementation run in float64.
        assert row["value_rel_err"] < 1e-5 and row["grad_rel_err"] < 1e-4
    assert np.isfinite(saved["loglog_slope_all"])


def test_dense_baseline_gradient_matches_finite_differences():
    """The baseline itself is right: its gradient is a derivative of its value (float64)."""
    bench = load_bench()
    rng = np.random.default_rng(0)
    num_states, num_actions, horizon = 6, 3, 5
    P = np.zeros((num_states, num_actions, num_states))
    succ = rng.integers(0, num_states, (num_states, num_actions))
    P[np.arange(num_states)[:, None], np.arange(num_actions), succ] = 1.0
    phi = rng.normal(size=(num_states, num_actions, 2))
    w = rng.normal(size=2)
    # Demonstrations consistent with the deterministic dynamics, full length.
    states = np.zeros((4, horizon), int)
    actions = rng.integers(0, num_actions, (4, horizon))
    states[:, 0] = rng.integers(0, num_states, 4)
    for t in range(1, horizon):
        states[:, t] = succ[states[:, t - 1], actions[:, t - 1]]
    lengths = np.full(4, horizon)
    _, grad = bench.dense_value_and_grad(P, phi, w, states, actions, lengths)
    eps = 1e-6
    fd = [(bench.dense_value_and_grad(P, phi, w + eps * e, states, actions, lengths)[0]
           - bench.dense_value_and_grad(P, phi, w - eps * e, states, actions, lengths)[0])
          / (2 * eps) for e in np.eye(2)]
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6)


def test_loglog_slope():
    bench = load_bench()
    s = np.array([1e2, 1e3, 1e4])
    assert abs(bench.loglog_slope(s, 3e-6 * s) - 1.0) < 1e-9
    assert abs(bench.loglog_slope(s, 1e-9 * s**2) - 2.0) < 1e-9
