"""Smoke test for benchmarks/bench_nuts.py (quick mode)."""

import json
from pathlib import Path

import numpy as np

#: what every sampler's entry holds (a mixture's adds `kept_clusters`)
ENTRY = {"keys", "first_call_s", "second_call", "seconds", "ess_bulk_min", "ess_per_s",
         "leapfrog_steps", "gradient_evaluations_per_s", "posterior_mean", "posterior_sd"}

#: the largest gap of centred posterior means, in posterior sds, between two samplers of one
#: posterior (seeds 0, 10 and 20 gave at most 0.14; a dense prior scale of 1 instead of 3
#: gives 0.84)
MEAN_GAP_SD = 0.3


def check_entry(entry, sampler, size):
    assert entry["keys"] == [0, 1] and entry["second_call"] is True
    assert entry["seconds"] > 0 and entry["first_call_s"] > 0 and entry["ess_bulk_min"] > 0
    assert np.isclose(entry["ess_per_s"], entry["ess_bulk_min"] / entry["seconds"])
    # At least one leapfrog step per kept draw and chain.
    assert entry["leapfrog_steps"] >= sampler["num_chains"] * sampler["num_samples"]
    assert len(entry["posterior_mean"]) == len(entry["posterior_sd"]) == size


def centred_gap(ours, theirs):
    """Per weight, |difference of the posterior means| over the pooled posterior sd, each mean
    less its average over the weights: the colour features are one-hot, so adding a constant
    to every weight changes no policy, and only the prior fixes that direction (sd 3/2)."""
    a, b = np.asarray(ours["posterior_mean"]), np.asarray(theirs["posterior_mean"])
    sd = np.sqrt((np.square(ours["posterior_sd"]) + np.square(theirs["posterior_sd"])) / 2)
    return np.abs((a - a.mean()) - (b - b.mean())) / sd


def test_quick_benchmark_writes_results(tmp_path, load_benchmark):
    bench = load_benchmark("bench_nuts")
    out = tmp_path / "nuts.json"
    result = bench.main(["--quick", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["quick"] is True and saved["seed"] == 0
    assert len(saved["rows"]) == len(result["rows"]) == 1
    row = saved["rows"][0]
    assert row["states"] == 16 and row["features"] == 4
    assert row["seeds"] == {"demonstrations": 4, "likelihood_check": [100, 101, 102]}
    samplers = ("bcirl", "numpyro_dense", "numpyro_dense_warm", "numpyro_bcirl_model")
    for name in samplers:
        assert set(row[name]) == ENTRY, name
        check_entry(row[name], row, 4)
    for name, suffix in bench.BASELINES.items():
        assert np.isclose(row["ratio_ess_per_s" + suffix],
                          row["bcirl"]["ess_per_s"] / row[name]["ess_per_s"])
    # The warm baselines' second call compiles nothing (NumPyro's `run` alone would).
    for name in ("numpyro_dense_warm", "numpyro_bcirl_model"):
        assert row[name]["seconds"] < 0.5 * row[name]["first_call_s"], name
    # One posterior: NumPyro on the dense model and on bcirl's program agree with bcirl.
    for name in ("numpyro_dense", "numpyro_bcirl_model"):
        assert centred_gap(row["bcirl"], row[name]).max() < MEAN_GAP_SD, name

    mixture = saved["mixture"]
    assert mixture["clusters"] == 3 and mixture["states"] == 16
    assert mixture["seeds"] == {"task": 0, "demonstrations": 1000}
    for name in samplers[:3]:
        entry = mixture[name]
        assert set(entry) == ENTRY | {"kept_clusters"}, name
        assert 1 <= entry["kept_clusters"] <= 3
        check_entry(entry, mixture, entry["kept_clusters"] * mixture["features"])
    assert mixture["numpyro_dense_warm"]["seconds"] < \
        0.5 * mixture["numpyro_dense_warm"]["first_call_s"]
    assert mixture["ratio_ess_per_s_warm"] > 0 and "ratio_ess_per_s_bcirl_model" not in mixture


def test_quick_never_writes_the_measured_results(load_benchmark):
    bench = load_benchmark("bench_nuts")
    assert Path(bench.parse_args(["--quick"]).out).name == "nuts_quick.json"
    assert Path(bench.parse_args([]).out).name == "nuts.json"
    assert bench.parse_args(["--quick", "--out", "x.json"]).out == "x.json"
    assert bench.parse_args([]).rows == ["small", "mixture", "large"]
    assert bench.parse_args(["--rows", "small"]).rows == ["small"]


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
