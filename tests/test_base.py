"""The algorithm protocol and its driver: bucketed problems, freezing at convergence, batched
runs equal to sequential ones, continued runs, bad input, and compile-once fits."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl.inference.base import (
    Algorithm,
    any_run,
    bucket_size,
    make_problem,
    run,
    static_partial,
)
from bcirl.inference.em import fit_em
from bcirl.inference.margin import fit_margin
from bcirl.inference.maxent import fit_maxent, maxent_objective
from bcirl.models import InputError, log_likelihood
from bcirl.profiling import CompileCounter
from bcirl.tasks import colour_gridworld


class _Toy(NamedTuple):
    x: jax.Array
    steps: jax.Array


def _toy_init(key, target, *, spread):
    return _Toy(spread * jax.random.normal(key, ()), jnp.array(0))


def _toy_step(key, state, target, *, rate):
    # A noisy contraction towards `target`; `any_run` keeps a real branch under vmap.
    noise = jax.lax.cond(any_run(state.steps >= 0), lambda: 0.01 * jax.random.normal(key, ()),
                         lambda: 0.0)
    x = state.x + rate * (target - state.x) + noise
    return _Toy(x, state.steps + 1), x


def _never_done(state):
    return jnp.array(False)


def _toy(rate=0.5, spread=3.0):
    return Algorithm(static_partial(_toy_init, spread=spread),
                     static_partial(_toy_step, rate=rate), _never_done)


def _converging_done(state, *, tol):
    return jnp.abs(state.x - 1.0) < tol


@given(st.integers(1, 100_000))
@settings(max_examples=200, deadline=None)
def test_bucket_size_covers_n_and_wastes_less_than_a_third(n):
    b = bucket_size(n)
    assert b >= n and (b - n) < max(b / 3, 1)
    assert b in (1, 2, 3) or b & (b - 1) == 0 or (b % 3 == 0 and (b // 3) & (b // 3 - 1) == 0)
    assert bucket_size(b) == b and bucket_size(n + 1) >= b


def test_make_problem_pads_with_demonstrations_that_weigh_nothing():
    task = colour_gridworld(horizon=20)
    demos = task.demonstrations(jax.random.key(0), 37, length=13)
    problem = make_problem(task.mdp, task.features, demos)
    assert problem.demos.states.shape == (48, 16)
    assert float(problem.num_demos) == 37
    w = jnp.array([1.0, -0.5])
    padded = np.asarray(log_likelihood(task.mdp, task.features.reward(w), problem.demos))
    plain = np.asarray(log_likelihood(task.mdp, task.features.reward(w), demos))
    assert padded[:37] == pytest.approx(plain, rel=1e-6) and np.all(padded[37:] == 0.0)
    a = maxent_objective(w, task.mdp, task.features, demos, l2=0.3)
    b = maxent_objective(w, task.mdp, task.features, problem.demos, l2=0.3,
                         demo_mask=problem.demo_mask)
    assert float(a) == pytest.approx(float(b), rel=1e-6)
    # T never grows past a finite horizon.
    short = colour_gridworld(horizon=13)
    assert make_problem(short.mdp, short.features, demos).demos.max_length == 13
    with pytest.raises(InputError, match="horizon"):
        make_problem(colour_gridworld(horizon=5).mdp, task.features, demos)


def test_driver_freezes_a_run_once_it_is_done():
    target = jnp.array(1.0)
    algorithm = Algorithm(static_partial(_toy_init, spread=3.0),
                          static_partial(_toy_step, rate=0.5),
                          static_partial(_converging_done, tol=1e-3))
    out = run(algorithm, jax.random.key(0), target, max_iterations=100, chunk=7)
    n = int(out.iterations)
    assert 5 < n < 100 and np.all(out.active[:n]) and not np.any(out.active[n:])
    assert int(out.state.steps) == n  # no step after done
    assert abs(float(out.state.x) - 1.0) < 1e-3
    assert len(out.active) % 7 == 0 and len(out.active) < n + 7  # stopped after that chunk


def test_batched_runs_equal_sequential_runs_and_runs_continue_with_their_keys():
    target = jnp.array(2.0)
    keys = jax.random.split(jax.random.key(3), 4)
    batched = run(_toy(), keys, target, max_iterations=23, chunk=5)
    assert batched.info.shape == (23, 4) and np.all(batched.iterations == 23)
    for r in range(4):
        single = run(_toy(), keys[r], target, max_iterations=23, chunk=5)
        assert np.asarray(single.info) == pytest.approx(np.asarray(batched.info[:, r]),
                                                        rel=1e-6)
    first = run(_toy(), keys[0], target, max_iterations=9, chunk=4)
    rest = run(_toy(), keys[0], target, max_iterations=14, state=first.state,
               first_iteration=9, chunk=4)
    whole = run(_toy(), keys[0], target, max_iterations=23, chunk=4)
    assert np.concatenate([first.info, rest.info]) == pytest.approx(np.asarray(whole.info),
                                                                   rel=1e-6)


def test_driver_rejects_bad_arguments():
    target = jnp.array(0.0)
    for kw, msg in ((dict(max_iterations=0), "max_iterations"),
                    (dict(max_iterations=2.5), "max_iterations"),
                    (dict(max_iterations=5, chunk=0), "chunk")):
        with pytest.raises(InputError, match=msg):
            run(_toy(), jax.random.key(0), target, **kw)
    with pytest.raises(InputError, match="key"):
        run(_toy(), jax.random.split(jax.random.key(0), (2, 2)), target, max_iterations=3)
    with pytest.raises(InputError, match="hashable"):
        static_partial(_toy_step, rate=[0.5])


class _Clocked(NamedTuple):
    x: jax.Array
    tick: jax.Array


def _clocked_init(key, target):
    return _Clocked(jax.random.normal(key, ()), jnp.array(0))


def _clocked_step(key, state, target):
    # Branches on the shared clock: every third step pulls harder.
    rate = jax.lax.cond(state.tick % 3 == 0, lambda: 0.5, lambda: 0.1)
    return _Clocked(state.x + rate * (target - state.x), state.tick + 1), state.tick


def _clocked_done(state):
    return state.x > 1e9


def test_a_shared_clock_advances_like_a_single_runs_clock():
    clocked = Algorithm(_clocked_init, _clocked_step, _clocked_done, clock="tick")
    keys = jax.random.split(jax.random.key(1), 3)
    target = jnp.array(1.0)
    batched = run(clocked, keys, target, max_iterations=7, chunk=5)
    assert int(batched.state.tick) == 7 and np.asarray(batched.state.x).shape == (3,)
    more = run(clocked, keys, target, max_iterations=4, state=batched.state,
               first_iteration=7, chunk=5)
    for r in range(3):
        single = run(clocked, keys[r], target, max_iterations=7, chunk=5)
        assert int(single.state.tick) == 7
        cont = run(clocked, keys[r], target, max_iterations=4, state=single.state,
                   first_iteration=7, chunk=5)
        assert float(cont.state.x) == pytest.approx(float(more.state.x[r]), rel=1e-6)
        assert np.asarray(cont.info).tolist() == np.asarray(more.info[:, r]).tolist()


def test_batched_maxent_equals_single_fits_and_old_style_keys_work():
    from bcirl.inference.maxent import maxent

    task = colour_gridworld(4, 4, horizon=6)
    demos = task.demonstrations(jax.random.key(0), 10)
    problem = make_problem(task.mdp, task.features, demos)
    batched = run(maxent(), jax.random.split(jax.random.key(0), 2), problem, max_iterations=5)
    single = run(maxent(), jax.random.key(0), problem, max_iterations=5)
    assert np.asarray(batched.state.weights[1]) == pytest.approx(
        np.asarray(single.state.weights), rel=1e-5)
    old = run(maxent(), jax.random.PRNGKey(0), problem, max_iterations=5)
    assert np.asarray(old.state.weights) == pytest.approx(np.asarray(single.state.weights))
    with pytest.raises(InputError, match="PRNG key"):
        run(maxent(), jnp.zeros(3), problem, max_iterations=5)
    with pytest.raises(InputError, match="max_iterations"):
        fit_margin(task.mdp, task.features, demos, max_iterations=None)


def test_equal_hyperparameters_give_equal_algorithms():
    assert _toy(0.5) == _toy(0.5) and hash(_toy(0.5)) == hash(_toy(0.5))
    assert _toy(0.5) != _toy(0.25)


def test_second_fits_of_the_same_shapes_compile_nothing():
    task = colour_gridworld(horizon=20)
    demos = task.demonstrations(jax.random.key(0), 40)
    fit_maxent(task.mdp, task.features, demos)
    fit_margin(task.mdp, task.features, demos)
    # Another data set in the same bucket (40 and 45 both pad to 48), another cap and l2.
    other = task.demonstrations(jax.random.key(1), 45)
    with CompileCounter() as counter:
        again = fit_maxent(task.mdp, task.features, demos)
        fit_maxent(task.mdp, task.features, other, max_iterations=150)
        fit_margin(task.mdp, task.features, other)
    assert counter.compiles == 0, f"{counter.compiles} programs compiled ({counter.seconds:.2f} s)"
    assert again.converged
    with CompileCounter() as counter:
        fit_maxent(task.mdp, task.features, demos, l2=0.5)  # a new configuration compiles
    assert counter.compiles + counter.cache_hits > 0  # (or loads what another test compiled)


def test_a_fit_of_many_chunks_compiles_its_chunk_once():
    # L-BFGS starts with weak-typed scalars in its line-search state that a step returns
    # strong; the driver makes them strong at the start, or the second chunk compiled again.
    from bcirl.inference import base

    task = colour_gridworld(3, 5, horizon=7)  # a shape no other test uses
    demos = task.demonstrations(jax.random.key(0), 7)
    before = base._run_chunk._cache_size()
    fit = fit_maxent(task.mdp, task.features, demos, gtol=1e-9, ftol=0.0, max_iterations=30)
    assert len(fit.history) > 10  # more than one chunk of 10 steps ran
    assert base._run_chunk._cache_size() - before == 1
    # A start the user writes with Python scalars is made strong too: no second program.
    from bcirl.inference.maxent import MaxEntConfig, maxent

    algorithm = maxent(MaxEntConfig(gtol=1e-9, ftol=0.0))
    problem = make_problem(task.mdp, task.features, demos)
    start = base._init(algorithm, jax.random.key(0), problem, batched=False)
    start = start._replace(iteration=0, converged=False)
    before = base._run_chunk._cache_size()
    run(algorithm, jax.random.key(0), problem, max_iterations=30, state=start)
    assert base._run_chunk._cache_size() - before == 0  # the fit above compiled it


@pytest.mark.slow
@pytest.mark.xdist_group("small_em")
def test_second_em_fit_of_the_same_shapes_compiles_nothing(small_em):
    task, demos, _ = small_em.data(1)
    _, other, _ = small_em.data(2)
    ten = other.take(slice(0, 10))
    first = fit_em(jax.random.key(0), task.mdp, task.features, demos, **small_em.em_kw)
    with CompileCounter() as counter:
        again = fit_em(jax.random.key(0), task.mdp, task.features, demos, **small_em.em_kw)
        fit_em(jax.random.key(7), task.mdp, task.features, other, **small_em.em_kw)
        # 10 demonstrations are padded to the bucket of 12: the same programs serve.
        fewer = fit_em(jax.random.key(7), task.mdp, task.features, ten, **small_em.em_kw)
    assert counter.compiles == 0, f"{counter.compiles} programs compiled ({counter.seconds:.2f} s)"
    assert np.array_equal(first.weights, again.weights)
    # The padding weighs nothing: every real demonstration's responsibilities sum to one,
    # and the mixing proportions are the real demonstrations' shares.
    resp = np.asarray(fewer.responsibilities)
    assert resp.shape[0] == 10 and resp.sum(axis=1) == pytest.approx(np.ones(10), rel=1e-5)
    assert np.isfinite(fewer.log_likelihood) and fewer.num_clusters >= 1


@pytest.mark.slow
@pytest.mark.xdist_group("small_em")
def test_parallel_restarts_report_every_restart_and_pick_the_best(small_em):
    task, demos, _ = small_em.data(1)
    # Without the refinement after EM, so the score is the best restart's.
    fit = fit_em(jax.random.key(0), task.mdp, task.features, demos, parallel_restarts=True,
                 **dict(small_em.em_kw, refine_rounds=0))
    scores = fit.extras["restart_scores"]
    assert len(scores) == 2 and fit.extras["score"] == max(scores)
    assert len(fit.history) == fit.extras["iterations"] == 15
    assert np.asarray(fit.responsibilities).sum(axis=1) == pytest.approx(np.ones(12), rel=1e-5)
