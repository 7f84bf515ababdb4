"""One iteration of behaviour-clustering EM, as a pure function (see `em` for the algorithm).

Written to the algorithm protocol of `base`: `init(key, problem, *, config)` seeds the
cluster slots, `step(key, state, problem, *, config) -> (EMState, EMInfo)` is one iteration,
parametric (Babes-Vroman et al. 2011) or non-parametric (the CRP E-step, weighted resampling,
the vmapped M-step and the moves of `_em_proposals`), and `done(state)` is the convergence test,
kept in the state so that restarts run side by side under `vmap`. `em_algorithm(config)`
bundles them; `em.fit_em` runs them with the shared driver.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from bcirl.models.mixture import cluster_responsibilities

from ._em_moves import (
    Clustering,
    cluster_loglik,
    crp_log_prior,
    log_mixing,
    refresh,
    total_log_likelihood,
)
from ._em_proposals import (
    Draws,
    Scored,
    merge_finish,
    merge_jobs,
    num_jobs,
    open_jobs,
    reassign_finish,
    reassign_jobs,
    score_current,
)
from ._em_refits import RefitJobs, run_refits
from ._em_seed import demo_directions, fit_weights, kmeans_assign, make_adam
from .base import Algorithm, IRLProblem, any_run, static_partial

__all__ = ["EMConfig", "EMState", "EMInfo", "init", "step", "done", "em_algorithm"]


@dataclasses.dataclass(frozen=True)
class EMConfig:
    """Hyperparameters of an EM fit (hashable: it is static under `jit`).

    Attributes:
        nonparametric: CRP prior, new clusters, resampling and merges (False: plain EM).
        alpha: CRP concentration (> 0); larger opens new clusters more readily.
        prior_mean, prior_scale: the Gaussian base measure / prior over each cluster's weights.
        temperature: demonstrator temperature of the likelihood.
        lapse: probability of a uniformly random action per step (the epsilon-Boltzmann
            likelihood of `models.soft_bellman`; 0: Boltzmann-rational).
        learning_rate: Adam step size of the M-step.
        inner_steps: Adam steps per M-step.
        merge_steps: L-BFGS iterations of every refit (a merged, split or new cluster, the
            polish; with `refit="lbfgs"` at most `2 * merge_steps` evaluations).
        refit: the refits' optimiser, `"optax"` or `"lbfgs"` (`_em_refits.refit_one`).
        merge_candidates: pair merges proposed (and refitted in parallel) per test.
        merge_every: iterations between merge tests.
        reassign_every: iterations between split-and-merge tests (`reassign_test`; 0: none).
        resample: drop clusters that no demonstration draws (non-parametric only).
        merge: run the merge test (non-parametric only).
        occam: the curvature of each cluster's Occam factor in the Laplace evidence,
            `"fisher"` (empirical Fisher, the default) or `"hessian"` (exact; see
            `_laplace`).
        num_slots: K, the number of cluster slots (the truncation).
        init_clusters: clusters seeded at the start (<= num_slots; default all).
        init_steps: Adam steps fitting each seed cluster to its k-means group.
        check_every, min_iterations, tol: convergence (`done`): at the end of every window of
            `check_every` iterations, after `min_iterations`, the run has converged when the
            number of clusters is the same at both ends of the window and the log-likelihood
            changed by at most `tol * |log-likelihood|` per iteration between them (a
            candidate cluster opened and merged away inside the window does not count).
    """

    nonparametric: bool = True
    alpha: float = 1.0
    prior_mean: float = 0.0
    prior_scale: float = 1.0
    temperature: float = 1.0
    lapse: float = 0.0
    learning_rate: float = 0.1
    inner_steps: int = 5
    merge_steps: int = 20
    merge_candidates: int = 4
    merge_every: int = 1
    reassign_every: int = 5
    resample: bool = True
    merge: bool = True
    occam: str = "fisher"
    refit: str = "optax"
    num_slots: int = 10
    init_clusters: int | None = None
    init_steps: int = 20
    check_every: int = 10
    min_iterations: int = 30
    tol: float = 1e-5


class EMState(NamedTuple):
    """State of an EM fit over K cluster slots.

    Attributes:
        weights: `(K, D)` reward weights (rows of inactive slots are ignored).
        mass: `(K,)` soft assignment mass `sum_n r_nk` (0 for inactive slots).
        active: `(K,)` bool, slots holding a cluster.
        opt_state: Adam state per slot (leading axis K).
        log_likelihood: scalar, marginal log-likelihood of the demonstrations.
        score: scalar, the Laplace log-evidence (non-parametric) or log-posterior (parametric).
        iteration: scalar int, the driver's clock (shared by restarts under `vmap`).
        explore: scalar bool; whether the CRP may open new clusters (`fit_em` turns it off
            for its final settling iterations).
        window_log_likelihood: scalar, log-likelihood at the start of the current window.
        window_clusters: scalar int, clusters at the start of the window.
        converged: scalar bool (see `EMConfig`).
    """

    weights: jax.Array
    mass: jax.Array
    active: jax.Array
    opt_state: optax.OptState
    log_likelihood: jax.Array
    score: jax.Array
    iteration: jax.Array
    explore: jax.Array
    window_log_likelihood: jax.Array
    window_clusters: jax.Array
    converged: jax.Array


class EMInfo(NamedTuple):
    """Per-iteration diagnostics (scalars).

    Attributes:
        log_likelihood: marginal log-likelihood after the iteration.
        score: as in `EMState`.
        num_clusters: active clusters.
        opened: whether the CRP opened a new cluster.
        merged: whether a merge test removed a cluster.
        reassigned: whether a split-and-merge test moved demonstrations between clusters.
    """

    log_likelihood: jax.Array
    score: jax.Array
    num_clusters: jax.Array
    opened: jax.Array
    merged: jax.Array
    reassigned: jax.Array


def _reset_rows(opt_state, rows, fresh):
    def pick(old, new):
        mask = rows.reshape(rows.shape + (1,) * (old.ndim - 1))
        return jnp.where(mask, new, old)

    return jax.tree.map(pick, opt_state, fresh)


def init(key: jax.Array, problem: IRLProblem, *, config: EMConfig = EMConfig()) -> EMState:
    """Seed `config.init_clusters` of `config.num_slots` slots by k-means++ on the
    demonstrations' gradient directions, each fitted by `init_steps` Adam steps.

    Returns:
        `EMState` with the seeded clusters active.
    """
    num_slots = config.num_slots
    init_clusters = num_slots if config.init_clusters is None else config.init_clusters
    opt = make_adam(config.learning_rate)
    d = problem.features.num_features
    mask = problem.demo_mask
    directions = demo_directions(problem, temperature=config.temperature,
                                 lapse=config.lapse)
    z = kmeans_assign(key, directions, init_clusters, weight=mask)
    resp = jax.nn.one_hot(z, num_slots, dtype=directions.dtype) * mask[:, None]
    mass = resp.sum(axis=0)
    active = mass > 0
    weights = jnp.full((num_slots, d), config.prior_mean, directions.dtype)
    opt_state = jax.vmap(opt.init)(weights)
    weights, _ = fit_weights(weights, opt_state, resp, active, problem,
                             optimizer=opt, steps=config.init_steps,
                             prior_mean=config.prior_mean, prior_scale=config.prior_scale,
                             temperature=config.temperature, lapse=config.lapse)
    loglik = cluster_loglik(problem, weights, config.temperature, config.lapse)
    ll = total_log_likelihood(problem.demo_mask, log_mixing(mass, active), loglik)
    return EMState(weights, mass, active, jax.vmap(opt.init)(weights), ll, ll,
                   jnp.array(0, jnp.int32), jnp.array(config.nonparametric), ll,
                   jnp.sum(active), jnp.array(False))


def _convergence(state: EMState, new: EMState, config: EMConfig) -> EMState:
    """Update the convergence window of `new` (one iteration after `state`)."""
    position = state.iteration % config.check_every
    clusters = jnp.sum(new.active)
    starts = position == 0
    ref_ll = jnp.where(starts, new.log_likelihood, state.window_log_likelihood)
    ref_k = jnp.where(starts, clusters, state.window_clusters)
    change = jnp.abs(new.log_likelihood - ref_ll) / max(config.check_every - 1, 1)
    ends = position == config.check_every - 1
    # The ends of the window, not every iteration in it: the CRP keeps proposing candidate
    # clusters that a merge closes an iteration or two later, and requiring a constant count
    # throughout kept most runs going to `max_iterations`. No candidate is reported: the
    # settling iterations (no exploration) come before a fit is returned.
    converged = ends & (new.iteration >= config.min_iterations) & (clusters == ref_k) & (
        change <= config.tol * jnp.abs(new.log_likelihood))
    return new._replace(window_log_likelihood=ref_ll, window_clusters=ref_k,
                        converged=converged)


def done(state: EMState) -> jax.Array:
    return state.converged


def step(key: jax.Array, state: EMState, problem: IRLProblem, *,
         config: EMConfig = EMConfig()) -> tuple[EMState, EMInfo]:
    """One EM iteration, parametric or non-parametric per `config` (pure, not jitted)."""
    iterate = _nonparametric if config.nonparametric else _parametric
    new, info = iterate(key, state, problem, config)
    return _convergence(state, new, config), info


def em_algorithm(config: EMConfig = EMConfig()) -> Algorithm:
    """EM as an `Algorithm` (hashable: equal configs share compiled programs)."""
    return Algorithm(static_partial(init, config=config), static_partial(step, config=config),
                     done, clock="iteration")


def _fit_kw(config: EMConfig):
    return dict(optimizer=make_adam(config.learning_rate), prior_mean=config.prior_mean,
                prior_scale=config.prior_scale, temperature=config.temperature,
                lapse=config.lapse)


class _Phase(NamedTuple):
    """One move of a non-parametric iteration, in the stages `_nonparametric` runs around its
    one refit site (see `_em_proposals`).

    due: scalar bool array, whether the move runs this iteration (unbatched: a real branch).
    scored: Python bool, whether the move scores the current clustering first (the tests).
    need_grads: Python bool, whether that score also needs the per-demonstration gradients.
    prepare: `(clustering, scored) -> (RefitJobs, Draws)`.
    finish: `(clustering, opt_state, scored, draws, jobs, refits) -> (clustering, opt_state,
        changed)`.
    """

    due: jax.Array
    scored: bool
    need_grads: bool
    prepare: object
    finish: object


def _parametric(key, state, problem, config):
    del key
    loglik = cluster_loglik(problem, state.weights, config.temperature, config.lapse)
    resp, mass = refresh(loglik, state.mass, state.active, problem.demo_mask)
    ll = total_log_likelihood(problem.demo_mask, log_mixing(state.mass, state.active),
                              loglik)
    weights, opt_state = fit_weights(state.weights, state.opt_state, resp, state.active,
                                     problem, steps=config.inner_steps, **_fit_kw(config))
    new = state._replace(weights=weights, mass=mass, opt_state=opt_state, log_likelihood=ll,
                         score=ll, iteration=state.iteration + 1)
    return new, EMInfo(ll, ll, jnp.sum(state.active), jnp.array(False), jnp.array(False),
                       jnp.array(False))


def _nonparametric(key, state, problem, config):
    """The CRP E-step with a candidate cluster, resampling and the M-step, then the merge test
    (every `merge_every` iterations) and the split-and-merge test (every `reassign_every`):
    three phases of one `fori_loop` whose `lax.switch`es pick each phase's stages, so that
    the refits of all three go through one `run_refits` (one traced L-BFGS, not three) and
    the tests' gradients and evidence through one `score_current`."""
    opt = make_adam(config.learning_rate)
    mask = problem.demo_mask
    fit_kw = _fit_kw(config)
    k_new, k_res, k_merge = jax.random.split(key, 3)
    num_slots, d = state.weights.shape
    slots = jnp.arange(num_slots)
    active = state.active
    can_open = ~jnp.all(active) & state.explore
    new_slot = (slots == jnp.argmin(active)) & can_open
    loglik = cluster_loglik(problem, state.weights, config.temperature, config.lapse)
    r_old = cluster_responsibilities(log_mixing(state.mass, active), loglik) * mask[:, None]
    no_draws = Draws(*(jnp.zeros(config.merge_candidates, t) for t in
                       (jnp.int32, jnp.int32, bool, bool)))

    def open_prepare(c, scored):
        # Proposed when any restart can open a cluster (an unbatched predicate under the
        # driver's vmap), used only by those that can (`new_slot`).
        return open_jobs(k_new, c.weights, c.mass, c.active, c.resp, problem, config,
                         proposing=any_run(can_open)), no_draws

    def open_finish(c, opt_state, scored, draws, jobs, refits):
        # The first phase: `c` is the iteration's start (`new_slot` was chosen from it).
        # 1. CRP E-step with the candidate new cluster in a free slot.
        weights = jnp.where(new_slot[:, None], refits.weights[0], c.weights)
        ll_new = jnp.where(new_slot[None, :], refits.loglik[0][:, None], c.loglik)
        log_prior = crp_log_prior(c.mass, c.active, c.resp, new_slot, config.alpha)
        resp = cluster_responsibilities(log_prior, ll_new)
        # 2. Weighted resampling: keep the clusters that some demonstration draws (padding
        # draws nothing).
        alive = c.active | new_slot
        if config.resample:
            draws = jax.random.categorical(k_res, jnp.log(jnp.maximum(resp, 1e-38)), axis=1)
            alive = alive & (jnp.zeros(num_slots, mask.dtype).at[draws].add(mask) > 0)
        resp = jnp.where(alive[None, :], resp, 0.0)
        resp = resp / jnp.maximum(resp.sum(axis=1, keepdims=True), 1e-30) * mask[:, None]
        opened = jnp.any(new_slot & alive)
        opt_state = _reset_rows(opt_state, new_slot, jax.vmap(opt.init)(weights))
        # 3. M-step, all clusters together.
        weights, opt_state = fit_weights(weights, opt_state, resp, alive, problem,
                                         steps=config.inner_steps, **fit_kw)
        loglik = cluster_loglik(problem, weights, config.temperature, config.lapse)
        resp, mass = refresh(loglik, resp.sum(axis=0), alive, mask)
        ll = total_log_likelihood(mask, log_mixing(mass, alive), loglik)
        return Clustering(weights, mass, alive, loglik, resp, ll, c.score), opt_state, opened

    def move_finish(finish):
        def run(c, opt_state, scored, draws, jobs, refits):
            c, info = finish(c, scored, draws, jobs, refits, problem, config)
            return c, opt_state, info.accepted
        return run

    def reassign_prepare(c, scored):
        return reassign_jobs(jax.random.fold_in(k_merge, 1), c, scored, problem, config)

    phases = [_Phase(jnp.array(True), False, False, open_prepare, open_finish)]
    if config.merge:
        # 4. Merge test every `merge_every` iterations (Occam's razor). The clock is shared
        # by vmapped restarts, so the test stays a real branch under `vmap`.
        phases.append(_Phase(state.iteration % config.merge_every == 0, True,
                             config.occam == "fisher",
                             lambda c, scored: merge_jobs(k_merge, c, problem, config),
                             move_finish(merge_finish)))
        if config.reassign_every > 0:
            # 5. Split-and-merge test every `reassign_every` iterations, from one more
            # E-step under the clustering's current mass.
            phases.append(_Phase(
                state.iteration % config.reassign_every == config.reassign_every - 1, True,
                True, reassign_prepare, move_finish(reassign_finish)))

    n, r = mask.shape[0], num_jobs(config)
    idle_jobs = RefitJobs(jnp.zeros((r, d), state.weights.dtype),
                          jnp.zeros((r, n), state.weights.dtype), jnp.zeros(r, bool),
                          jnp.array(0, jnp.int32), jnp.array(False))
    idle_scored = Scored(jnp.zeros((num_slots, n, d), state.weights.dtype),
                         jnp.zeros((num_slots, d, d), state.weights.dtype),
                         jnp.zeros((), state.weights.dtype))

    def phase(p, carry):
        c, opt_state, changed = carry
        due = jnp.stack([ph.due for ph in phases])[p]
        if len(phases) > 2:  # the split-and-merge test starts from one more E-step
            resp, _ = refresh(c.loglik, c.mass, c.active, mask)
            c_in = c._replace(resp=jnp.where(p == 2, resp, c.resp))
        else:
            c_in = c
        if any(ph.scored for ph in phases):
            scored = jax.lax.cond(
                due & jnp.array([ph.scored for ph in phases])[p],
                lambda: score_current(c_in, problem, config,
                                      jnp.array([ph.need_grads for ph in phases])[p]),
                lambda: idle_scored)
        else:  # no test (merge=False): nothing to score
            scored = idle_scored
        jobs, draws = jax.lax.cond(
            due, lambda: jax.lax.switch(p, [ph.prepare for ph in phases], c_in, scored),
            lambda: (idle_jobs, no_draws))
        refits = run_refits(jobs, problem, config)  # the iteration's one refit site

        def finish():
            return jax.lax.switch(p, [ph.finish for ph in phases], c_in, opt_state, scored,
                                  draws, jobs, refits)

        c2, opt_state, moved = jax.lax.cond(due, finish,
                                            lambda: (c, opt_state, jnp.array(False)))
        return c2, opt_state, changed.at[p].set(moved)

    start = Clustering(state.weights, state.mass, active, loglik, r_old, state.log_likelihood,
                       state.score)
    clustering, opt_state, changed = jax.lax.fori_loop(
        0, len(phases), phase, (start, state.opt_state, jnp.zeros(3, bool)))
    opened, merged, moved = changed[0], changed[1], changed[2]
    weights, alive, ll, score = (clustering.weights, clustering.active,
                                 clustering.log_likelihood, clustering.score)
    mass = jnp.where(alive, clustering.mass, 0.0)
    new = state._replace(weights=weights, mass=mass, active=alive, opt_state=opt_state,
                         log_likelihood=ll, score=score, iteration=state.iteration + 1)
    return new, EMInfo(ll, score, jnp.sum(alive), opened, merged, moved)
