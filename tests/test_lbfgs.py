"""`minimize_lbfgs` against closed forms, SciPy and optax's L-BFGS on EM's own refit
(`fit_em(refit="lbfgs")`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given
from hypothesis import strategies as st

from bcirl import InputError
from bcirl.inference import fit_em, partition_evidence, refine_partition
from bcirl.inference._em_refits import refit_one
from bcirl.inference._em_step import EMConfig
from bcirl.inference._laplace import demo_log_likelihood
from bcirl.inference._lbfgs import lbfgs_trace, minimize_lbfgs
from bcirl.inference.base import make_problem
from bcirl.models.mixture import log_gaussian_prior
from bcirl.tasks import block_gridworld

_quadratic = jax.jit(lambda a, b, x0: minimize_lbfgs(
    lambda x: 0.5 * x @ a @ x - b @ x, x0, evaluations=80), )


@given(st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_a_convex_quadratic_reaches_its_closed_form_minimum(dim, seed):
    # A = Q diag(lam) Q^T with eigenvalues in [0.5, 5] (condition <= 10): the minimum A^-1 b.
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    a = (q * rng.uniform(0.5, 5.0, dim)) @ q.T
    b = rng.normal(size=dim) * 3
    x0 = rng.normal(size=dim)
    # Padded to six dimensions with a decoupled unit block, so one program serves every draw.
    a6, b6, x6 = np.eye(6), np.zeros(6), np.zeros(6)
    a6[:dim, :dim], b6[:dim], x6[:dim] = a, b, x0
    x = np.asarray(_quadratic(jnp.asarray(a6, jnp.float32), jnp.asarray(b6, jnp.float32),
                              jnp.asarray(x6, jnp.float32)))
    np.testing.assert_allclose(x[:dim], np.linalg.solve(a, b), atol=1e-3 * (1 + np.abs(b).max()))


def test_regularised_logistic_regression_matches_scipy():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 5))
    y = (x @ np.array([1.5, -2.0, 0.5, 0.0, 1.0]) + rng.normal(size=200) > 0).astype(float)

    def loss_np(w):
        z = x @ w
        return np.sum(np.logaddexp(0, z) - y * z) + 0.5 * w @ w

    reference = scipy.optimize.minimize(loss_np, np.zeros(5), method="L-BFGS-B",
                                        options={"gtol": 1e-10, "ftol": 1e-14})
    xj, yj = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)

    def loss(w):
        z = xj @ w
        return jnp.sum(jnp.logaddexp(0.0, z) - yj * z) + 0.5 * w @ w

    w = np.asarray(jax.jit(lambda w0: minimize_lbfgs(loss, w0, evaluations=30))(jnp.zeros(5)))
    np.testing.assert_allclose(w, reference.x, atol=2e-4)
    assert loss_np(w) <= reference.fun + 1e-4


def test_the_gradient_is_traced_once_and_bad_points_are_never_accepted():
    traces = []

    def fun(x):  # +inf beyond x = 1: the minimum of (x - 3)^2 on the domain is at its edge
        traces.append(1)
        return jnp.where(x[0] > 1.0, jnp.inf, (x[0] - 3.0) ** 2)

    x = jax.jit(lambda x0: minimize_lbfgs(fun, x0, evaluations=40))(jnp.zeros(1))
    assert len(traces) == 1
    assert 0.9 < float(x[0]) <= 1.0
    nan_start = minimize_lbfgs(lambda x: jnp.sum(x ** 2) * jnp.nan, jnp.ones(2), evaluations=5)
    np.testing.assert_array_equal(np.asarray(nan_start), np.ones(2))


def test_em_refit_reaches_optax_lbfgs_optimum():
    # refit="lbfgs" against the default refit="optax" (20 iterations of optax.lbfgs with its
    # zoom line search) on a cluster's responsibility-weighted log-posterior: at most 40
    # evaluations reach an objective at least as low.
    task = block_gridworld(jax.random.key(0), 2, size=4, block=2, reward_scale=3.0,
                           horizon=10)
    demos, _ = task.labelled_demonstrations(jax.random.key(7), 12)
    problem = make_problem(task.mdp, task.features, demos)
    ll_of = demo_log_likelihood(problem, 1.0, 0.0)

    def objective(w, r):
        return -(jnp.sum(r * ll_of(w)) + log_gaussian_prior(w, 0.0, 1.0))

    def refitted(refit):
        config = EMConfig(merge_steps=20, refit=refit)
        return jax.jit(lambda w0, r: objective(refit_one(w0, r, problem, config), r))

    ours, theirs = refitted("lbfgs"), refitted("optax")
    rng = np.random.default_rng(0)
    d, n = task.features.num_features, problem.demo_mask.shape[0]
    for _ in range(6):
        w0 = jnp.asarray(rng.normal(size=d) * 2, jnp.float32)
        r = jnp.asarray(rng.random(n) * (rng.random(n) < 0.6), jnp.float32) * problem.demo_mask
        a, b = float(ours(w0, r)), float(theirs(w0, r))
        assert a <= b + 1e-4 * abs(b), (a, b)


def test_an_unknown_refit_optimiser_is_refused():
    task = block_gridworld(jax.random.key(0), 2, size=4, block=2, horizon=6)
    demos, _ = task.labelled_demonstrations(jax.random.key(1), 3)
    with pytest.raises(InputError, match="refit must be one of 'optax', 'lbfgs'"):
        fit_em(jax.random.key(0), task.mdp, task.features, demos, refit="newton")
    with pytest.raises(InputError, match="refit"):
        partition_evidence(task.mdp, task.features, demos, np.zeros(6, int), refit=None)
    with pytest.raises(InputError, match="refit"):
        refine_partition(task.mdp, task.features, demos, np.zeros(6, int), refit="LBFGS")


def test_a_converged_search_stops_before_its_budget():
    # A well-conditioned quadratic converges in a few steps; the record after the stop
    # repeats the final value and moves nothing.
    fun = lambda x: jnp.sum((x - jnp.arange(3.0)) ** 2 * jnp.array([1.0, 2.0, 3.0]))  # noqa: E731
    point, values, moved = jax.jit(lambda x0: lbfgs_trace(fun, x0, evaluations=50))(jnp.zeros(3))
    used = int(np.nonzero(np.asarray(moved))[0].max()) + 1
    assert used < 25
    np.testing.assert_allclose(np.asarray(point), [0.0, 1.0, 2.0], atol=1e-3)
    assert np.all(np.asarray(values)[used:] == np.asarray(values)[used - 1])
    assert np.all(np.diff(np.asarray(values)[1:]) <= 0)  # accepted values never rise


def test_large_gradients_and_batches_still_converge():
    # The bare-gradient first step is 1 / |g| long: with |g| = 1e5 its first trial overshoots
    # and the backtracked step is tiny in absolute terms, which must not read as convergence.
    stiff = jax.jit(lambda x0: minimize_lbfgs(lambda x: 1e6 * jnp.sum(x ** 2), x0,
                                              evaluations=60))
    assert abs(float(stiff(jnp.array([0.05]))[0])) < 1e-4
    # vmap over starts gives the sequential answers.
    fun = lambda x: jnp.sum((x - 1.0) ** 2 * jnp.array([1.0, 10.0])) + jnp.sum(x) ** 2  # noqa: E731
    starts = jnp.array([[0.0, 0.0], [3.0, -2.0], [-5.0, 4.0]])
    batched = jax.jit(jax.vmap(lambda x0: minimize_lbfgs(fun, x0, evaluations=40)))(starts)
    for x0, x in zip(starts, batched, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(minimize_lbfgs(fun, x0,
                                                                            evaluations=40)),
                                   atol=1e-5)
    with pytest.raises(ValueError, match="evaluations and memory"):
        minimize_lbfgs(fun, jnp.zeros(2), evaluations=0)

