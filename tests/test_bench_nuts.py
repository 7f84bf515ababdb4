"""Smoke test for benchmarks/bench_nuts.py (quick mode)."""

import json
from pathlib import Path

import numpy as np
import pytest

#: what every sampler's entry holds (a mixture's adds `kept_clusters`)
ENTRY = {"keys", "first_call_s", "second_call", "seconds", "ess_bulk_min", "ess_per_s",
         "leapfrog_steps", "gradient_evaluations_per_s", "posterior_mean", "posterior_sd"}

#: the largest gap of centred posterior means, in posterior sds, between two samplers of one
#: posterior (seeds 0, 10 and 20 gave at most 0.14; a dense prior scale of 1 instead of 3
#: gives 0.84)
MEAN_GAP_SD = 0.3


#: bcirl's entry adds its sampler's own time
BCIRL_ENTRY = ENTRY | {"sampling_s", "sampling_ess_per_s"}


def check_entry(entry, sampler, size=None):
    assert entry["keys"] == [0, 1] and entry["second_call"] is True
    assert entry["seconds"] > 0 and entry["first_call_s"] > 0 and entry["ess_bulk_min"] > 0
    assert np.isclose(entry["ess_per_s"], entry["ess_bulk_min"] / entry["seconds"])
    # At least one leapfrog step per kept draw and chain.
    assert entry["leapfrog_steps"] >= sampler["num_chains"] * sampler["num_samples"]
    if size is not None:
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
    baselines = ("numpyro_dense", "numpyro_dense_warm", "numpyro_bcirl_model")
    assert set(row["bcirl"]) == BCIRL_ENTRY
    for name in ("bcirl", *baselines):
        assert set(row[name]) <= BCIRL_ENTRY and ENTRY <= set(row[name]), name
        check_entry(row[name], row, 4)
    for name, suffix in bench.BASELINES.items():
        assert np.isclose(row["ratio_ess_per_s" + suffix],
                          row["bcirl"]["ess_per_s"] / row[name]["ess_per_s"])
    # bcirl's and the warm baselines' second calls compile nothing (NumPyro's `run` alone
    # would); bcirl's sampler is part of its call.
    for name in ("bcirl", "numpyro_dense_warm", "numpyro_bcirl_model"):
        assert row[name]["seconds"] < 0.5 * row[name]["first_call_s"], name
    assert 0 < row["bcirl"]["sampling_s"] < row["bcirl"]["seconds"]
    # One posterior: NumPyro on the dense model and on bcirl's program agree with bcirl.
    for name in ("numpyro_dense", "numpyro_bcirl_model"):
        assert centred_gap(row["bcirl"], row[name]).max() < MEAN_GAP_SD, name

    mixture = saved["mixture"]
    assert mixture["clusters"] == 3 and mixture["states"] == 16
    assert mixture["seeds"] == {"task": 0, "demonstrations": 1000,
                                "likelihood_check": [200, 201]}
    assert set(mixture["bcirl"]) == BCIRL_ENTRY | {"kept_clusters"}
    # The quick mixture row skips the cold NumPyro run (the size row covers that path).
    assert "numpyro_dense" not in mixture and "ratio_ess_per_s" not in mixture
    assert np.isclose(mixture["ratio_ess_per_s_warm"], mixture["bcirl"]["ess_per_s"]
                      / mixture["numpyro_dense_warm"]["ess_per_s"])
    for name in ("bcirl", "numpyro_dense_warm"):
        assert ENTRY | {"kept_clusters"} <= set(mixture[name]), name
        check_entry(mixture[name], mixture)
    for name in ("bcirl", "numpyro_dense_warm"):
        assert mixture[name]["seconds"] < 0.5 * mixture[name]["first_call_s"], name
    assert "numpyro_bcirl_model" not in mixture and "ratio_ess_per_s_bcirl_model" not in mixture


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


def test_the_mixture_target_check_passes_and_can_fail(load_benchmark):
    import jax
    import pytest

    from bcirl.tasks import block_gridworld

    bench = load_benchmark("bench_nuts")
    task = block_gridworld(jax.random.key(0), 3, size=4, block=2, reward_scale=3.0, horizon=6)
    demos, _ = task.labelled_demonstrations(jax.random.key(1), 2)
    args = bench.dense_args(task, demos)
    bench.check_mixture_target(task, demos, args, seeds=(200,))
    wrong = (args[0], 2.0 * args[1], *args[2:])  # a reward of twice the features
    with pytest.raises(AssertionError, match="dense mixture log-likelihoods differ"):
        bench.check_mixture_target(task, demos, wrong, seeds=(200,))


def test_a_resized_mixture_row_is_checked_and_never_overwrites_the_results(load_benchmark):
    bench = load_benchmark("bench_nuts")
    args = bench.parse_args(["--rows", "mixture", "--mixture", "6", "10", "15"])
    assert Path(args.out).name == "nuts_mixture_6_10_15.json"
    for bad in (["--rows", "mixture", "--mixture", "7", "10", "15"],
                ["--rows", "mixture", "--mixture", "6", "0", "15"],
                ["--rows", "small", "--mixture", "6", "10", "15"],
                ["--quick", "--mixture", "6", "10", "15"]):
        with pytest.raises(SystemExit):
            bench.parse_args(bad)
