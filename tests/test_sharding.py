"""Demonstrations split across devices (inference/sharding.py): the same numbers as on one.

Two CPU devices need XLA_FLAGS before JAX starts, so that check runs in a subprocess."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
from jax.sharding import Mesh

from bcirl.inference import fit_em
from bcirl.inference.base import make_problem
from bcirl.inference.sharding import shard_problem
from bcirl.models import InputError
from bcirl.tasks import colour_gridworld


def run_on_two_devices(script: str) -> list[str]:
    """Run `script` in a Python subprocess that sees two CPU devices (XLA reads the flag at
    start-up), check that it printed "ok" last, and return its lines of output."""
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env=env, timeout=600)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()


FITS_TWO_DEVICES = textwrap.dedent("""
    import json

    import jax, numpy as np
    from bcirl.inference import fit_em, fit_maxent
    from bcirl.inference.base import make_problem, run
    from bcirl.inference.maxent import MaxEntConfig, maxent
    from bcirl.inference.sharding import demo_mesh, shard_problem
    from bcirl.models.mixture import cluster_log_likelihoods
    from bcirl.tasks import block_gridworld, colour_gridworld

    assert len(jax.devices()) == 2, jax.devices()
    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 5)
    # The problem split by hand: layout, the likelihood matrix, a driver run.
    plain = make_problem(task.mdp, task.features, demos)
    split = shard_problem(plain)  # 5 demonstrations -> bucket 6 -> 3 per device
    assert split.demos.states.shape[0] == 6
    assert split.demos.states.sharding.shard_shape((6, 6)) == (3, 6)
    weights = jax.random.normal(jax.random.key(1), (3, task.features.num_features))
    matrix = jax.jit(lambda p, w: cluster_log_likelihoods(p.mdp, p.features, p.demos, w))
    a, b = np.asarray(matrix(plain, weights)), np.asarray(matrix(split, weights))
    assert len(matrix(split, weights).sharding.device_set) == 2
    np.testing.assert_allclose(a, b, rtol=1e-6)
    fit = maxent(MaxEntConfig(l2=1.0))
    one = run(fit, jax.random.key(0), plain, max_iterations=50).state
    two = run(fit, jax.random.key(0), split, max_iterations=50).state
    np.testing.assert_allclose(one.weights, two.weights, rtol=1e-5)
    assert bool(one.converged) and bool(two.converged)
    # The fits' mesh option.
    one = fit_maxent(task.mdp, task.features, demos, l2=1.0)
    two = fit_maxent(task.mdp, task.features, demos, l2=1.0, mesh=demo_mesh())
    np.testing.assert_allclose(one.weights, two.weights, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(one.per_demo_log_likelihood, two.per_demo_log_likelihood,
                               rtol=1e-5)
    assert two.per_demo_log_likelihood.shape == (5,)
    # The small EM problem of the quick tests (tests/conftest.py SmallEM), 11 demonstrations:
    # padded to 12, 6 per device. Its one-device fit runs in the test's own process, on the
    # program the small_em tests compiled; this prints the two-device fit for it.
    task = block_gridworld(jax.random.key(0), 2, size=4, block=2, reward_scale=3.0, horizon=8)
    demos, labels = task.labelled_demonstrations(jax.random.key(1), 6)
    demos = demos.take(np.arange(11))
    kw = SMALL_EM_KW  # filled in by the test: tests/conftest.py SmallEM.em_kw
    two = fit_em(jax.random.key(0), task.mdp, task.features, demos, mesh=demo_mesh(), **kw)
    print(json.dumps(dict(weights=np.asarray(two.weights).tolist(),
                          assignments=np.asarray(two.assignments).tolist(),
                          responsibilities=np.asarray(two.responsibilities).shape)))
    print("ok")
""")


@pytest.mark.xdist_group("small_em")
def test_split_problems_and_fits_with_a_mesh_give_the_numbers_of_one_device(small_em):
    """One subprocess (two CPU devices) for the problem split by hand (its layout, the
    likelihood matrix, a driver run) and the fits' `mesh` option (MaxEnt, EM)."""
    script = FITS_TWO_DEVICES.replace("SMALL_EM_KW", repr(small_em.em_kw))
    two = json.loads([line for line in run_on_two_devices(script) if line.startswith("{")][-1])
    task, demos, _ = small_em.data(1)
    one = fit_em(jax.random.key(0), task.mdp, task.features, demos.take(np.arange(11)),
                 **small_em.em_kw)
    assert one.num_clusters == len(two["weights"])
    assert np.array_equal(one.assignments, two["assignments"])
    np.testing.assert_allclose(one.weights, two["weights"], rtol=1e-3, atol=1e-3)
    assert two["responsibilities"] == [11, one.num_clusters]


def test_one_device_and_bad_mesh():
    task = colour_gridworld(4, 4, horizon=6)
    plain = make_problem(task.mdp, task.features, task.demonstrations(jax.random.key(0), 5))
    split = shard_problem(plain, Mesh(np.asarray(jax.devices()[:1]), ("demos",)))
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(split), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(InputError, match="axis named 'demos'"):
        shard_problem(plain, Mesh(np.asarray(jax.devices()[:1]), ("chains",)))


NUTS_TWO_DEVICES = textwrap.dedent("""
    import jax, numpy as np
    from bcirl.inference.nuts import fit_nuts
    from bcirl.tasks import colour_gridworld

    assert len(jax.devices()) == 2, jax.devices()
    task = colour_gridworld(4, 4, regions={"red": (0, 3, 1, 4), "yellow": (1, 0, 3, 4)},
                            weights={"red": 1.0, "yellow": -0.5}, horizon=8)
    demos = task.demonstrations(jax.random.key(0), 12)
    args = (jax.random.key(1), task.mdp, task.features, demos)
    # Without warmup the draws are the same to rounding (same keys, starts and kernel); after
    # a few warmup iterations (step-size and mass adaptation run per chain on each device)
    # they differ by rounding only. (NUTS trajectories amplify rounding: after 60 warmup
    # iterations the two runs' draws differ by O(1) while following the same distribution.)
    # Each case compiles its own programs, so each model is checked in one case: the strict
    # one on the DP's stick-breaking start, adaptation (shared code) on one reward.
    for model, kw, warmup, tol in (("dp", dict(max_clusters=2), 0, 1e-6),
                                   ("bayes", {}, 5, 1e-3)):
        common = dict(model=model, num_chains=4, num_warmup=warmup, num_samples=10, **kw)
        one = fit_nuts(*args, chain_method="vectorized", **common)
        two = fit_nuts(*args, chain_method="parallel", **common)
        assert one.extras["chain_devices"] == 1 and two.extras["chain_devices"] == 2
        a = one.posterior["posterior"]["weights"].values
        b = two.posterior["posterior"]["weights"].values
        assert a.shape == b.shape == (4, 10) + a.shape[2:], (a.shape, b.shape)
        np.testing.assert_allclose(a, b, rtol=0, atol=tol)
        assert not np.allclose(a[0], a[1])  # the chains are not copies of each other
    print("ok")
""")


def test_nuts_chains_split_across_two_devices_give_the_draws_of_one():
    run_on_two_devices(NUTS_TWO_DEVICES)


def test_parallel_chains_on_one_device_warn_and_run_vectorized():
    from bcirl.inference.nuts import fit_nuts

    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 5)
    with pytest.warns(UserWarning, match="the chains run vectorized"):
        fit = fit_nuts(jax.random.key(1), task.mdp, task.features, demos, model="bayes",
                       num_chains=2, num_warmup=10, num_samples=10, chain_method="parallel")
    assert fit.extras["chain_devices"] == 1


def test_a_mesh_that_is_not_a_mesh_is_refused_by_name():
    from bcirl.inference import fit_maxent

    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 5)
    for bad in ("demos", jax.devices()):
        with pytest.raises(InputError, match="mesh must be a jax.sharding.Mesh"):
            fit_maxent(task.mdp, task.features, demos, mesh=bad)
