"""Behaviour clustering by EM: parametric (Babes-Vroman et al. 2011) and non-parametric
(Rajasekaran's behaviour-clustering IRL with a Chinese Restaurant Process).

Both work on K cluster slots `weights (K, D)` with an `active (K,)` mask, so every shape is
static and all clusters are updated together (one `vmap`ped soft-Bellman call gives the
`(N, K)` log-likelihood matrix; one gradient of the responsibility-weighted objective moves
all K rewards, each with its own Adam moments).

Parametric EM, per iteration: E-step `r_nk ∝ pi_k p(demo_n | w_k)`; M-step a few Adam steps
on `sum_nk r_nk log p(demo_n | w_k) + log N(w_k; mean, scale^2)` (the inverse problem is not
solved to the end each time); prior update `pi_k = sum_n r_nk / N`.

Non-parametric EM, per iteration:
1. CRP E-step. Demonstration n joins existing cluster k with prior weight `m_k - r_nk` (the
   soft assignment mass of k without n) or a new cluster, in a free slot, with weight
   `alpha`, so there is always a non-zero probability of opening a cluster. The new
   cluster's reward is a data-driven auxiliary draw (Neal's algorithm 8): a random cluster
   split along the principal direction of its demonstrations' gradients (`open_jobs`).
2. Weighted resampling, as in particle filters: each demonstration draws one cluster from its
   responsibilities; clusters no demonstration draws are dropped, their mass returns to the
   others.
3. M-step as above, all clusters at once.
4. Merge test (Occam's razor, `merge_jobs` / `merge_finish`): pair merges, proposed where
   the clusters' rewards explain each other's demonstrations (`cross_fit`), are refitted by
   L-BFGS and the best is kept iff the Laplace log evidence (`log_evidence`: the Ewens partition
   probability, the collapsed likelihood and each cluster's Occam factor) rises. Without it maximum
   likelihood keeps behaviours split into sub-clusters that over-fit a few demonstrations.
5. Split-and-merge test every `reassign_every` iterations (`reassign_test`): one side of a
   cluster's split moves to another cluster, kept iff the evidence rises. It leaves
   partitions where one cluster holds a behaviour plus part of another, which neither a
   split nor a merge alone improves.

The fit starts over-complete (every slot seeded by k-means++ on the demonstrations' gradient
directions, see `_em_seed`), then settles with no new clusters, and polishes each cluster by
L-BFGS. EM finds local optima: `fit_em` runs `restarts` seeds and keeps the best evidence.

The iteration itself (`init`, `step`, `done`: the algorithm protocol of `base`) lives in
`_em_step`, which runs steps 1-5 as phases of one loop so that all their L-BFGS refits go
through one traced site (`_em_refits.run_refits`; the moves are in `_em_proposals`); this
module runs it with the shared driver, restarts one after another (or side
by side under `vmap`), one compiled program per configuration and shape, reused by later
fits.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP

from ._clustering import (
    check_clustering_inputs,
    check_counts,
    check_occam,
    check_positive,
    default_min_mass,
    keep_clusters,
)
from ._em_moves import log_evidence, polish
from ._em_refits import check_refit
from ._em_step import EMConfig, EMInfo, EMState, done, em_algorithm, init, step
from .base import make_problem, run
from .refine import refine_partition
from .results import IRLResult

__all__ = ["EMConfig", "EMState", "EMInfo", "init", "step", "done", "em_algorithm",
           "log_evidence", "fit_em"]


#: nats by which the refined clustering must beat EM's score to replace it, so that rounding
#: does not swap equal answers. (Re-scoring EM's partition from hard assignments lands within
#: 0.05 nats of EM's soft score on the small test problem, tests/test_evidence.py, but 0.3-4.5
#: nats off on the block world's seeds 140 and 148, either way: hence the comparison with
#: EM's own score, not with the re-scored start.)
REFINE_MARGIN = 0.1


@functools.partial(jax.jit, static_argnames=("config",))
def _polish(state: EMState, problem, *, config: EMConfig) -> EMState:
    polish_one = functools.partial(polish, problem=problem, config=config)
    if jnp.ndim(state.score) == 0:
        return polish_one(state)
    clock = jnp.broadcast_to(state.iteration, state.score.shape)
    return jax.vmap(polish_one)(state._replace(iteration=clock))


def _runs(keys, problem, config: EMConfig, *, max_iterations: int, settle_iterations: int,
          progress):
    """EM from `keys` (one key, or `(R,)` keys side by side), settled and polished.

    Returns `(state, infos (steps, ...), active (steps, ...), converged)`; with R keys every
    leaf has a run axis after the step axis.
    """
    algorithm = em_algorithm(config)
    main = run(algorithm, keys, problem, max_iterations=max_iterations,
               chunk=config.check_every, progress=progress, description="em",
               metric=lambda i: float(jnp.max(i.log_likelihood)))
    state, info, active = main.state, main.info, main.active
    converged = np.asarray(state.converged)
    if config.nonparametric and settle_iterations > 0:
        # Settle without new clusters, so that no transient candidate is reported; the same
        # keys continue (steps numbered on from the longest run).
        settled = state._replace(explore=jnp.zeros_like(state.explore),
                                 converged=jnp.zeros_like(state.converged))
        # The main run's chunk length, so the same compiled program serves (the traced cap
        # masks the steps past `settle_iterations`).
        settle = run(algorithm, keys, problem, max_iterations=settle_iterations,
                     state=settled, first_iteration=len(active), chunk=config.check_every,
                     progress=False)
        state = settle.state
        info = jax.tree.map(lambda a, b: np.concatenate([a, b]), info, settle.info)
        active = np.concatenate([active, settle.active])
    return _polish(state, problem, config=config), info, active, converged


def fit_em(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    max_clusters: int = 10,
    alpha: float = 1.0,
    nonparametric: bool = True,
    init_clusters: int | None = None,
    restarts: int = 4,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    lapse: float = 0.0,
    learning_rate: float = 0.1,
    inner_steps: int = 5,
    merge_steps: int = 20,
    merge_every: int = 1,
    reassign_every: int = 5,
    max_iterations: int = 100,
    min_iterations: int = 30,
    tol: float = 1e-5,
    check_every: int = 10,
    settle_iterations: int = 10,
    min_mass: float | None = None,
    parallel_restarts: bool = False,
    refine_rounds: int = 3,
    refine_shortlist: int | None = 8,
    occam: str = "fisher",
    refit: str = "optax",
    progress: bool | None = None,
    allow_impossible: bool = False,
    mesh: jax.sharding.Mesh | None = None,
) -> IRLResult:
    """Fit a mixture of rewards by EM (non-parametric CRP by default).

    Args:
        key: PRNG key; the fit is a deterministic function of it.
        mdp, features, demos: the problem (validated).
        max_clusters: K, the number of slots (truncation) for the non-parametric fit, or the
            number of clusters for parametric EM.
        alpha: CRP concentration (non-parametric only, > 0).
        nonparametric: False for parametric EM with exactly `max_clusters` clusters.
        init_clusters: clusters seeded at the start (default: `max_clusters`; over-complete).
        restarts: independent runs (different seeds); the one with the highest score (the
            Laplace log evidence, or the log-posterior for parametric EM) is returned. EM
            finds local optima; the score tells them apart. (Default 4: on the block world's
            seed 1 only the fourth of these keys reaches the true partition.)
        prior_mean, prior_scale: Gaussian prior / base measure over each cluster's weights.
        temperature: demonstrator temperature.
        lapse: probability in [0, 1) that a demonstrated step is a uniformly random action
            (the epsilon-Boltzmann likelihood, `models.soft_bellman`; 0, the default, is the
            Boltzmann-rational one). Every part of the fit (seeding, M-step, refits, Laplace
            scores, refinement, the reported responsibilities) uses it; the highway demo
            keeps 0 (see README, "Highway driving on highway-env").
        learning_rate, inner_steps: the M-step's Adam; merge_steps, merge_every: see
            `EMConfig` (a merge test costs K * D forward-mode passes for the Occam factors;
            on large problems test every few iterations).
        reassign_every: iterations between split-and-merge tests (0: none). They let EM
            leave a partition where one cluster holds a behaviour plus part of another
            (on the block world's seed 1 with one key, no restart left it without them).
        max_iterations, min_iterations: bounds on EM iterations per run.
        tol: stop when the cluster count is stable over `check_every` iterations and the
            log-likelihood changes by less than `tol * |log-likelihood|` per iteration.
        check_every: iterations per jitted chunk (and between convergence checks).
        settle_iterations: final non-parametric iterations with no new clusters opened.
        min_mass: clusters holding fewer demonstrations (soft count) are not reported; their
            demonstrations are re-assigned (default: 5% of N, at least 1).
        parallel_restarts: run the restarts side by side under `vmap` instead of one after
            another (the same compiled program serves every restart either way). On this
            project's 2-core CPU the batched runs are slower (the refits' L-BFGS line searches
            are while loops, which batch poorly; see benchmarks/bench_fit_overhead.py). The
            settling steps of a batch are numbered on from its longest run, so their keys
            differ from the sequential runs'.
        refine_rounds: rounds of `refine_partition` after EM (non-parametric only; 0: none): a
            greedy search, from EM's assignments, over the partitions one dissolve, one move or
            one merge away, under EM's own objective; the refined clustering is returned when it
            scores higher. On the block-world seeds run after it was written (fixed before
            running; `benchmarks/heldout_clustering.py`), within 0.05 of the oracle ARI: seeds
            130-149, 19 of 20 refined against EM's 18 (none lower); seeds 150-169, 13 of 20
            against EM's 14 (one lower, seed 167, where the objective itself prefers a partition
            further from the experts'); seeds 170-179 (the search screened, with merges), 8 of 10
            against EM's 7. It runs on one device (`mesh` splits EM only).
        refine_shortlist: `refine_partition`'s `shortlist` (default 8): each round's moves are
            screened by refitting only the two clusters a move changes, and this many are
            scored in full beside the dissolves and the merges of pairs (which the search
            after EM always includes, `merge=True`); None scores every move in full (about
            `(G - 1) N` refits of all G clusters a round, more than EM itself costs on large
            problems). Both were set by rules fixed before fresh held-out seeds were run: the
            screen on seeds 160-169 (screened and exhaustive search 5 of 10 within 0.05 of the
            oracle, the same ARI on every seed), the merges on 170-179 (8 of 10 with and
            without, no seed lower); screened, the search takes 1-7 s after EM's 9-15 s on the
            block world, against 5-45 s exhaustive.
        occam: the curvature in each cluster's Occam factor of the Laplace evidence (the
            score of every merge, split-and-merge and refinement step and of the restarts;
            non-parametric only, parametric EM scores by the log posterior):
            `"fisher"` (default), the empirical Fisher of its demonstrations' gradients, or
            `"hessian"`, the exact Hessian of the cluster's log-likelihood (see `_laplace`).
            On held-out block-world seeds (`benchmarks/heldout_occam.py`, rules fixed before
            they ran) a first version of the Hessian beat the Fisher on 180-199 (17 of 20
            within 0.05 of the oracle ARI against 15) but cost 8.6x the Fisher's EM time at
            D = 64; the cheaper version tied it on 200-219 (16 and 16, one seed lower), so
            the default stayed the Fisher. The Hessian repairs clusters split off one
            behaviour; at D = 64 it cost about 4x the Fisher's EM time (S = 1024, one run).
        refit: the optimiser of every L-BFGS refit (moves, polish, refinement), `"optax"`
            (default) or `"lbfgs"`, which compiles in about half the time and batches
            restarts well but changes EM's search path (`_em_refits.refit_one`; on held-out
            block-world seeds the two tie, on the highway demo `"lbfgs"` stopped in a worse
            partition).
        progress: tqdm progress bar (default: when stderr is a terminal).
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP
            (refused by default; see `Demonstrations.check_mdp`).
        mesh: a `jax.sharding.Mesh` with a `"demos"` axis (`sharding.demo_mesh()`) to split
            the demonstrations across its devices (`sharding.shard_problem`); the numbers
            are those of one device up to rounding (which can flip one of EM's discrete
            accept decisions; tested equal on a small problem only).

    Returns:
        `IRLResult` (method `"em"`) with the learned clusters only, sorted by mass: `weights
        (K', D)`, `mixing (K',)`, `responsibilities (N, K')`, per-demonstration marginal
        log-likelihood; `history` = log-likelihood per iteration of the chosen run; `extras`
        holds `score`, `restart_scores`, `num_clusters_history`, `iterations`, `alpha`,
        `nonparametric`, `max_clusters`, `prior_mean`, `prior_scale`, `temperature`,
        `lapse`, `occam`, `refit` and,
        when `refine_rounds > 0` and the fit is non-parametric, `refinement` (`em_score`, the
        search's `steps`, and `accepted`: whether its clustering, or EM's partition re-scored
        from hard assignments where the search found nothing better, scored more than
        `REFINE_MARGIN` nats above EM's and is the one returned; `score` is the returned
        clustering's). Every cluster's weights are polished by L-BFGS on its final
        responsibilities.

    Raises:
        InputError: `max_clusters < 1`, `alpha <= 0`, bad hyperparameters, or demonstrations
            that do not fit the MDP.
    """
    start = time.perf_counter()
    k = check_clustering_inputs(mdp, features, demos, max_clusters=max_clusters,
                                alpha=alpha if nonparametric else None,
                                prior_scale=prior_scale, temperature=temperature,
                                lapse=lapse, allow_impossible=allow_impossible)
    init_k = (k if init_clusters is None else int(init_clusters)) if nonparametric else k
    if not 1 <= init_k <= k:
        raise InputError(f"init_clusters must lie in [1, max_clusters={k}], got {init_clusters}")
    check_counts(restarts=restarts, inner_steps=inner_steps, merge_steps=merge_steps,
                 merge_every=merge_every, max_iterations=max_iterations,
                 check_every=check_every)
    check_counts(minimum=0, min_iterations=min_iterations,
                 settle_iterations=settle_iterations, reassign_every=reassign_every,
                 refine_rounds=refine_rounds)
    if refine_shortlist is not None:
        check_counts(refine_shortlist=refine_shortlist)
    check_positive("learning_rate", learning_rate)
    check_occam(occam)
    check_refit(refit)
    if not np.isfinite(float(tol)) or tol < 0:
        raise InputError(f"tol must be a finite number >= 0, got {tol!r}")
    threshold = default_min_mass(demos.num_demos, min_mass)
    config = EMConfig(nonparametric=bool(nonparametric), alpha=float(alpha),
                      prior_mean=float(prior_mean), prior_scale=float(prior_scale),
                      temperature=float(temperature), lapse=float(lapse),
                      learning_rate=float(learning_rate),
                      inner_steps=int(inner_steps), merge_steps=int(merge_steps),
                      merge_every=int(merge_every), reassign_every=int(reassign_every),
                      num_slots=k, init_clusters=init_k, check_every=int(check_every),
                      min_iterations=int(min_iterations), tol=float(tol), occam=occam,
                      refit=refit)
    # Padded to bucketed N and T (the padding weighs nothing), so data sets of similar sizes
    # share compiled programs.
    problem = make_problem(mdp, features, demos, allow_impossible=allow_impossible, mesh=mesh)
    keys = jnp.stack([jax.random.fold_in(key, r) for r in range(int(restarts))])
    kw = dict(max_iterations=int(max_iterations), settle_iterations=int(settle_iterations),
              progress=progress)
    if parallel_restarts:
        batch = _runs(keys, problem, config, **kw)  # every leaf has a run axis

        def one(r):
            return (jax.tree.map(lambda x: np.asarray(x)[r], batch[0]),
                    jax.tree.map(lambda x: np.asarray(x)[:, r], batch[1]),
                    batch[2][:, r], batch[3][r])

        runs = [one(r) for r in range(int(restarts))]
    else:
        runs = [_runs(k, problem, config, **kw) for k in keys]
    scores = np.array([float(r[0].score) for r in runs])
    best = int(np.argmax(np.where(np.isfinite(scores), scores, -np.inf)))
    best_state, info, active, converged = runs[best]
    history = np.asarray(info.log_likelihood)[active]
    clusters = np.asarray(info.num_clusters)[active]
    kept = dict(mdp=mdp, features=features, demos=problem.demos, temperature=temperature,
                lapse=float(lapse), min_mass=threshold, num_demos=demos.num_demos)
    weights, mixing, resp, per_demo = keep_clusters(
        weights=best_state.weights, mass=best_state.mass, slots=best_state.active, **kept)
    score, refinement = float(scores[best]), {}
    if nonparametric and refine_rounds > 0:
        found = refine_partition(mdp, features, demos, np.argmax(np.asarray(resp), axis=1),
                                 rounds=int(refine_rounds), alpha=alpha, prior_mean=prior_mean,
                                 prior_scale=prior_scale, temperature=temperature,
                                 lapse=lapse, merge_steps=merge_steps, max_clusters=k,
                                 allow_impossible=allow_impossible,
                                 shortlist=refine_shortlist, merge=True, occam=occam,
                                 refit=refit)
        # Kept when it beats EM's own (soft) score. The search starts from EM's partition
        # re-scored from hard assignments, which can itself score above EM's (e.g. where a
        # reported cluster is nobody's most responsible one): then that clustering is kept.
        accepted = found.score > score + REFINE_MARGIN
        refinement = {"refinement": {"em_score": score, "steps": found.steps,
                                     "accepted": accepted}}
        if accepted:
            score = found.score
            weights, mixing, resp, per_demo = keep_clusters(
                weights=found.weights, mass=found.mass, slots=found.mass > 0, **kept)
    return IRLResult.from_clusters(
        "em", features.names, weights, mixing, resp, per_demo,
        history=history, converged=bool(converged),
        runtime_s=time.perf_counter() - start,
        extras={"iterations": int(active.sum()), "nonparametric": bool(nonparametric),
                "alpha": float(alpha), "max_clusters": k, "score": score,
                # the model's settings, so prediction (`prediction_model`) uses the same prior
                "prior_mean": float(prior_mean), "prior_scale": float(prior_scale),
                "temperature": float(temperature), "lapse": float(lapse),
                "occam": occam, "refit": refit,
                "restart_scores": scores.tolist(),
                "num_clusters_history": clusters.astype(int).tolist(),
                "min_mass": threshold, **refinement},
    )
