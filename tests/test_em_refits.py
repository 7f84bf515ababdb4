"""EM's refits at one site (inference/_em_refits.py): the jobs a move hands over are fitted as
`refit_one` fits them one by one, and an EM iteration traces one refit for all its moves."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference import _em_refits
from bcirl.inference._em_refits import RefitJobs, refit_one, run_refits
from bcirl.inference._laplace import cluster_hessian, demo_log_likelihood
from bcirl.inference.base import make_problem
from bcirl.inference.em import EMConfig, init, step
from bcirl.tasks import colour_gridworld


@pytest.fixture(scope="module")
def problem():
    task = colour_gridworld(4, 4, horizon=5)
    demos = task.demonstrations(jax.random.key(0), 6)
    return make_problem(task.mdp, task.features, demos, bucket=False)


@pytest.mark.parametrize("occam", ["fisher", "hessian"])
def test_jobs_are_fitted_as_one_refit_each_and_skipped_or_uncounted_jobs_stay_zero(problem,
                                                                                   occam):
    config = EMConfig(merge_steps=8, occam=occam, prior_scale=2.0)
    n, d = problem.demo_mask.shape[0], problem.features.num_features
    starts = jax.random.normal(jax.random.key(1), (4, d))
    resps = jax.random.uniform(jax.random.key(2), (4, n))
    jobs = RefitJobs(starts, resps, jnp.array([True, False, True, True]),
                     jnp.array(3, jnp.int32), jnp.array(True))
    out = jax.jit(run_refits, static_argnames="config")(jobs, problem, config=config)
    ll_of = demo_log_likelihood(problem, 1.0, 0.0)
    for j in (0, 2):
        w = refit_one(starts[j], resps[j], problem, config)
        np.testing.assert_allclose(out.weights[j], w, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(out.loglik[j], ll_of(w), rtol=1e-5, atol=1e-5)
        x = (jax.jacfwd(ll_of)(w) if occam == "fisher"
             else cluster_hessian(problem, w, resps[j], 1.0, 0.0))
        np.testing.assert_allclose(out.curvature_input[j], x, rtol=1e-4, atol=1e-4)
    for j in (1, 3):  # skipped (run False), and beyond the count
        assert not np.any(np.asarray(out.weights[j]))
        assert not np.any(np.asarray(out.curvature_input[j]))
    # Without `derive` the curvature inputs are not computed.
    lean = jax.jit(run_refits, static_argnames="config")(
        jobs._replace(derive=jnp.array(False)), problem, config=config)
    np.testing.assert_array_equal(lean.weights, out.weights)
    assert not np.any(np.asarray(lean.curvature_input))


def test_an_em_iteration_traces_one_refit_for_all_its_moves(problem, monkeypatch):
    traced = []
    real = _em_refits.refit_one

    def counting(*args):
        traced.append(1)
        return real(*args)

    monkeypatch.setattr(_em_refits, "refit_one", counting)
    # The candidate cluster, the merge test and the split-and-merge test all run at
    # iteration 4 (reassign_every=5 runs it at 4, 9, ...).
    config = EMConfig(num_slots=4, merge_candidates=2, merge_steps=3, inner_steps=1,
                      init_steps=1, reassign_every=5)
    state = init(jax.random.key(0), problem, config=config)._replace(
        iteration=jnp.array(4, jnp.int32))
    jax.make_jaxpr(lambda k, s: step(k, s, problem, config=config))(jax.random.key(1), state)
    assert len(traced) == 1
    # Without the tests (merge=False) the candidate cluster's refit is the only one.
    traced.clear()
    alone = EMConfig(num_slots=4, merge_candidates=2, merge_steps=3, inner_steps=1,
                     init_steps=1, merge=False)
    jax.make_jaxpr(lambda k, s: step(k, s, problem, config=alone))(jax.random.key(1), state)
    assert len(traced) == 1


def test_an_iteration_with_every_move_traces_under_64_bit_types(x64):
    # Under x64 `jax.random.categorical` draws int64 while the other phases' draws are int32:
    # the phases' `lax.switch` needs one type (found by review).
    task = colour_gridworld(4, 4, horizon=5)
    demos = task.demonstrations(jax.random.key(0), 6)
    problem = make_problem(task.mdp, task.features, demos, bucket=False)
    config = EMConfig(num_slots=4, merge_candidates=2, merge_steps=3, inner_steps=1,
                      init_steps=1, reassign_every=5)
    state = init(jax.random.key(0), problem, config=config)._replace(
        iteration=jnp.array(4, jnp.int32))
    jaxpr = jax.make_jaxpr(lambda k, s: step(k, s, problem, config=config))(
        jax.random.key(1), state)
    assert any(v.aval.dtype == jnp.float64 for v in jaxpr.jaxpr.outvars)
