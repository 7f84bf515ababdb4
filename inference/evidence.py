"""The objective of non-parametric EM, scored for any partition of the demonstrations.

`fit_em` keeps, among its restarts and moves, the clustering of highest Laplace log evidence
(`log_evidence`). `partition_evidence` scores a partition the user gives (the true behaviours,
another method's clusters, a hand-edited EM result) by the same objective, so one can ask
whether a fit missed a better clustering (a search failure) or whether the objective itself
prefers the fit's answer to the truth (then no search under this model reaches the truth).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP

from ._clustering import check_clustering_inputs, check_counts, check_occam
from ._em_moves import cluster_loglik, polish, refresh
from ._em_refits import check_refit, refit_where
from ._em_step import EMConfig, EMState
from .base import make_problem

__all__ = ["PartitionEvidence", "partition_evidence"]


class PartitionEvidence(NamedTuple):
    """What `partition_evidence` scored.

    Attributes:
        score: the Laplace log evidence (float, or `(P,)` for P partitions).
        log_likelihood: the marginal log-likelihood of the demonstrations (likewise).
        assignments: `(N,)` (or `(P, N)`) each demonstration's most responsible group in the
            scored clustering, numbered as the groups of the input in sorted order of their
            ids: the polishing E-steps can move demonstrations, and the score is of where
            they went.
        weights: `(K, D)` (or `(P, K, D)`) the scored clustering's rewards, one slot per
            input group in that order (`K = max_clusters`; unused slots hold the prior mean).
        mass: `(K,)` (or `(P, K)`) its soft assignment mass per slot (0 for unused ones).
    """

    score: float | np.ndarray
    log_likelihood: float | np.ndarray
    assignments: np.ndarray
    weights: np.ndarray
    mass: np.ndarray


@functools.partial(jax.jit, static_argnames=("config", "passes"))
def _score(problem, labels, *, config: EMConfig, passes: int):
    """`(score, log_likelihood, assignments (N_b,), weights (K, D), mass (K,))` after
    `passes` polishes from the hard
    partition `labels` (`(N_b,)` ints in `[0, K)`; padding rows are masked out by one-hot
    times `demo_mask`)."""
    mask = problem.demo_mask
    resp = jax.nn.one_hot(labels, config.num_slots, dtype=mask.dtype) * mask[:, None]
    mass = resp.sum(axis=0)
    active = mass > 0
    starts = jnp.full((config.num_slots, problem.features.num_features), config.prior_mean,
                      mask.dtype)
    weights = refit_where(starts, resp, active, problem, config)  # the occupied slots
    zero = jnp.zeros((), mask.dtype)
    # `polish` reads weights, mass and active and refreshes the rest it reports; the
    # iteration bookkeeping is a shell.
    state = EMState(weights, mass, active, (), zero, zero, jnp.array(0, jnp.int32),
                    jnp.array(False), zero, jnp.array(0, jnp.int32), jnp.array(False))
    state = jax.lax.fori_loop(0, passes, lambda _, s: polish(s, problem, config), state)
    loglik = cluster_loglik(problem, state.weights, config.temperature, config.lapse)
    resp, _ = refresh(loglik, state.mass, state.active, mask)
    return (state.score, state.log_likelihood, jnp.argmax(resp, axis=1), state.weights,
            state.mass)


def partition_evidence(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    labels,
    *,
    alpha: float = 1.0,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    lapse: float = 0.0,
    merge_steps: int = 20,
    passes: int = 1,
    max_clusters: int = 10,
    allow_impossible: bool = False,
    occam: str = "fisher",
    refit: str = "optax",
) -> PartitionEvidence:
    """The Laplace log evidence that `fit_em` maximises, of the partition `labels`.

    Each group's reward is its MAP under the base measure `N(prior_mean, prior_scale^2)`
    (`merge_steps` L-BFGS iterations from the prior mean, as EM refits a merged cluster);
    then `passes` polishes, each one E-step (the demonstrations' responsibilities under the
    groups' rewards and masses) and an L-BFGS refit of every group, as `fit_em` ends its
    fits with one. The score is of the soft clustering so reached, which starts at `labels`
    but can move demonstrations a partition's rewards do not support (`assignments` says
    where they went); for EM's own assignments it is `fit_em`'s `extras["score"]`.
    Approximate, as EM's objective is: a Laplace approximation of each cluster's marginal
    likelihood and the Ewens probability of the soft masses (see `log_evidence`). Equal
    hyperparameters to the fit's make the scores comparable.

    Args:
        mdp, features, demos: the problem (validated as `fit_em` does).
        labels: `(N,)` integer group of each demonstration; any ids (only which
            demonstrations share one matters), at most `max_clusters` distinct ones. Or
            `(P, N)`: P partitions, validated once and scored one after another by the
            same compiled program.
        alpha, prior_mean, prior_scale, temperature, lapse, merge_steps: as in `fit_em`.
        passes: polishes after the refit (integer >= 1; each ends by scoring).
        max_clusters: the slots of the compiled program (partitions with up to this many
            groups share it; capped at N).
        allow_impossible: accept demonstrations with moves of probability 0 (as `fit_em`).
        occam: the curvature of the Occam factors, as in `fit_em`.
        refit: the refits' optimiser, as in `fit_em`.

    Returns:
        `PartitionEvidence(score, log_likelihood, assignments, weights, mass)`.

    Raises:
        InputError: labels of the wrong length, not integers, or more distinct groups than
            `max_clusters`; bad hyperparameters or data (as `fit_em`).
    """
    check_counts(max_clusters=max_clusters)
    k = check_clustering_inputs(mdp, features, demos,
                                max_clusters=min(int(max_clusters), demos.num_demos), alpha=alpha,
                                prior_scale=prior_scale, temperature=temperature,
                                lapse=lapse, allow_impossible=allow_impossible)
    check_counts(merge_steps=merge_steps)
    check_counts(passes=passes)
    check_occam(occam)
    check_refit(refit)
    raw = np.asarray(labels)
    n = demos.num_demos
    if raw.shape[-1:] != (n,) or raw.ndim not in (1, 2) or raw.size == 0:
        raise InputError(f"labels must have shape ({n},), one per demonstration, or (P, {n}) "
                         f"for P partitions, got {raw.shape}")
    if raw.dtype.kind not in "iu":
        if raw.dtype.kind != "f" or not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            raise InputError(f"labels must be integers, got dtype {raw.dtype}")
    rows = raw.reshape(-1, n)
    ids = np.stack([np.unique(row, return_inverse=True)[1] for row in rows])
    groups = int(ids.max()) + 1
    if groups > k:
        raise InputError(f"labels hold {groups} groups, more than max_clusters={k}")
    config = EMConfig(alpha=float(alpha), prior_mean=float(prior_mean),
                      prior_scale=float(prior_scale), temperature=float(temperature),
                      lapse=float(lapse), merge_steps=int(merge_steps), num_slots=k, occam=occam,
                      refit=refit)
    problem = make_problem(mdp, features, demos, allow_impossible=allow_impossible)
    padded = np.zeros((len(rows), problem.demo_mask.shape[0]), np.int32)
    padded[:, :n] = ids
    out = [jax.device_get(_score(problem, jax.device_put(row), config=config,
                                 passes=int(passes))) for row in padded]
    score = np.array([o[0] for o in out], float)
    ll = np.array([o[1] for o in out], float)
    assignments = np.stack([o[2][:n] for o in out]).astype(int)
    weights, mass = np.stack([o[3] for o in out]), np.stack([o[4] for o in out])
    if raw.ndim == 1:
        return PartitionEvidence(float(score[0]), float(ll[0]), assignments[0], weights[0],
                                 mass[0])
    return PartitionEvidence(score, ll, assignments, weights, mass)
