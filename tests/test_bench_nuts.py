"""Smoke test for benchmarks/bench_nuts.py (quick mode)."""

import json

import numpy as np


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_nuts")
    out = tmp_path / "nuts.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and len(saved["rows"]) == len(result["rows"]) == 1
    row = saved["rows"][0]
    assert row["states"] == 16 and row["features"] == 4
    for name in ("bcirl", "numpyro_dense"):
        r = row[name]
        assert r["seconds"] > 0 and r["first_call_s"] > 0 and r["ess_bulk_min"] > 0
        assert r["leapfrog_steps"] >= 2 * 20  # at least one step per kept draw and chain
        assert len(r["posterior_mean"]) == 4
    assert np.isclose(row["ratio_ess_per_s"], row["bcirl"]["ess_per_s"]
                      / row["numpyro_dense"]["ess_per_s"])
    assert row["numpyro_dense_warm"]["seconds"] > 0 and row["ratio_ess_per_s_warm"] > 0
    mixture = saved["mixture"]
    assert mixture["clusters"] == 3 and mixture["states"] == 16
    for name in ("bcirl", "numpyro_dense"):
        r = mixture[name]
        assert r["ess_bulk_min"] > 0 and 1 <= r["kept_clusters"] <= 3 and r["seconds"] > 0


def test_the_dense_likelihood_is_the_library_one(load_benchmark):
    import jax
    import jax.numpy as jnp

    from bcirl.models import log_likelihood

    bench = load_benchmark("bench_nuts")
    task = bench.task_of(5, 7)
    demos = task.demonstrations(jax.random.key(3), 4)
    P, phi = bench.dense_tensors(task)
    assert np.allclose(np.asarray(P).sum(axis=-1), 1.0)
    w = jnp.array([0.5, -1.0, 2.0, 0.3])
    ours = float(jnp.sum(log_likelihood(task.mdp, task.features.reward(w), demos)))
    theirs = float(bench.dense_log_likelihood(P, phi, w, jnp.asarray(demos.states),
                                              jnp.asarray(demos.actions),
                                              jnp.asarray(demos.lengths)))
    assert np.isclose(ours, theirs, rtol=1e-5)
