"""EM's refits: one cluster's MAP reward for given responsibilities, and the jobs of a move
run at one traced site.

Every move of an EM iteration (the CRP's candidate cluster, the merge test, the split-and-merge
test) refits rewards by L-BFGS, and a refit is the costliest program to compile: `optax.lbfgs`
traces the soft-Bellman value and gradient three times. `_em_step` runs the moves one after
another through one loop over phases, each handing its refits to `run_refits` as `RefitJobs`,
so an iteration's program holds one refit instead of one per move.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from bcirl.models._validation import one_of
from bcirl.models.mixture import log_gaussian_prior

from ._laplace import cluster_hessian, demo_log_likelihood
from ._lbfgs import minimize_lbfgs

__all__ = ["REFIT_OPTIMIZERS", "check_refit", "refit_one", "refit_where", "RefitJobs", "Refits",
           "run_refits"]

REFIT_OPTIMIZERS = ("optax", "lbfgs")


def check_refit(refit) -> str:
    """`refit` (one of `REFIT_OPTIMIZERS`), or `InputError`."""
    return one_of("refit", refit, REFIT_OPTIMIZERS)


def refit_one(w0, resp_col, problem, config):
    """One cluster's MAP reward for the responsibilities `resp_col (N,)`: L-BFGS from `w0 (D,)`
    on the responsibility-weighted log-posterior; returns `(D,)`.

    `config.refit` picks the optimiser: `"optax"` (the default), `config.merge_steps`
    iterations of `optax.lbfgs` with its zoom line search, which traces the likelihood's
    value and gradient three times; or `"lbfgs"`, `minimize_lbfgs` with at most
    `2 * config.merge_steps` evaluations at one traced site, stopping once converged (optax
    spent a median of 26 on 20 iterations). `"lbfgs"` compiles a refit in about half the time
    and reaches an optimum at least as close on block-world and highway refits
    (`tests/test_lbfgs.py`), but it changes EM's search path: see `benchmarks/heldout_refit.py`
    and the README for why it is not the default."""
    ll_of = demo_log_likelihood(problem, config.temperature, config.lapse)

    def loss(w):
        return -(jnp.sum(resp_col * ll_of(w)) + log_gaussian_prior(w, config.prior_mean,
                                                                   config.prior_scale))

    if check_refit(config.refit) == "lbfgs":
        return minimize_lbfgs(loss, w0, evaluations=2 * config.merge_steps)
    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    def body(carry, _):
        w, s = carry
        value, grad = value_and_grad(w, state=s)
        updates, s = opt.update(grad, s, w, value=value, grad=grad, value_fn=loss)
        return (w + updates, s), None

    (w, _), _ = jax.lax.scan(body, (w0, opt.init(w0)), None, length=config.merge_steps)
    return w


def refit_where(starts, resp, on, problem, config):
    """`refit_one` of every slot `k` with `on[k]` from `starts[k]` to the responsibilities
    `resp[:, k]`; the other slots keep their starts. `starts (K, D)`, `resp (N, K)`, `on (K,)`
    bool; returns `(K, D)`. One slot after another (`lax.map`) behind a real branch: most of
    the K slots are empty, and the end-of-fit programs (polish, evidence, refinement) refit
    only the occupied or changed ones."""
    def one(args):
        w0, r, run = args
        return jax.lax.cond(run, lambda w: refit_one(w, r, problem, config), lambda w: w, w0)

    return jax.lax.map(one, (starts, resp.T, on))


class RefitJobs(NamedTuple):
    """Up to R refits of one move.

    Attributes:
        starts: `(R, D)` start weights.
        resps: `(R, N)` the responsibilities each reward is fitted to.
        run: `(R,)` bool, the jobs to fit (the others, repeats of an earlier candidate, are
            skipped and their results are zeros).
        count: scalar int, only jobs `0..count-1` are looked at (a move's number of refits:
            1, C or 2C of R = 2C; unbatched under `vmap`, so a move with fewer jobs than R
            costs only its own).
        derive: scalar bool, whether the move needs each refit's curvature input (unbatched).
    """

    starts: jax.Array
    resps: jax.Array
    run: jax.Array
    count: jax.Array
    derive: jax.Array


class Refits(NamedTuple):
    """What `run_refits` returns per job (zeros for skipped jobs).

    Attributes:
        weights: `(R, D)` the refitted rewards.
        loglik: `(R, N)` every demonstration's log-likelihood under each.
        curvature_input: with `occam="fisher"` `(R, N, D)`, the per-demonstration gradients
            at each refit; with `"hessian"` `(R, D, D)`, `cluster_hessian` at the refit under
            its job's responsibilities (zeros unless `derive`).
    """

    weights: jax.Array
    loglik: jax.Array
    curvature_input: jax.Array


def run_refits(jobs: RefitJobs, problem, config) -> Refits:
    """`refit_one` for every job that runs, one after another (a real branch skips the others
    when unbatched; under `vmap` the skip becomes a select and every job of the move is
    fitted, as `lax.map` over candidates did before), with each refit's log-likelihoods and,
    if `jobs.derive`, its curvature input."""
    ll_of = demo_log_likelihood(problem, config.temperature, config.lapse)
    fisher = config.occam == "fisher"
    num_jobs, d = jobs.starts.shape
    n = jobs.resps.shape[1]
    x_shape = (n, d) if fisher else (d, d)
    dtype = jobs.starts.dtype

    def curvature_input(w, r):
        return jax.jacfwd(ll_of)(w) if fisher else cluster_hessian(problem, w, r,
                                                                   config.temperature,
                                                                   config.lapse)

    def fit(w0, r):
        w = refit_one(w0, r, problem, config)
        x = jax.lax.cond(jobs.derive, lambda: curvature_input(w, r),
                         lambda: jnp.zeros(x_shape, dtype))
        return w, ll_of(w), x

    def one(j, out):
        result = jax.lax.cond(jobs.run[j], fit,
                              lambda w0, r: (jnp.zeros(d, dtype), jnp.zeros(n, dtype),
                                             jnp.zeros(x_shape, dtype)),
                              jobs.starts[j], jobs.resps[j])
        return Refits(*(leaf.at[j].set(value) for leaf, value in zip(out, result, strict=True)))

    empty = Refits(jnp.zeros((num_jobs, d), dtype), jnp.zeros((num_jobs, n), dtype),
                   jnp.zeros((num_jobs, *x_shape), dtype))
    return jax.lax.fori_loop(0, jobs.count, one, empty)
