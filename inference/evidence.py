"""The objective of non-parametric EM, scored for any partition of the demonstrations.

`fit_em` keeps, among its restarts and moves, the clustering of highest Laplace log evidence
(`log_evidence`). `partition_evidence` scores a partition the user gives (the true behaviours,
another method's clusters, a hand-edited EM result) by the same objective, so one can ask
whether a fit missed a better clustering (a search failure) or whether the objective itself
prefers the fit's answer to the truth (then no search under this model reaches the truth).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP

from ._clustering import check_clustering_inputs, check_counts
from ._em_moves import polish, refit_one
from ._em_step import EMConfig, EMState
from .base import make_problem

__all__ = ["partition_evidence"]


@functools.partial(jax.jit, static_argnames=("config", "passes"))
def _score(problem, labels, *, config: EMConfig, passes: int):
    """`(score, log_likelihood)` after `passes` polishes from the hard partition `labels`
    (`(N_b,)` ints in `[0, K)`; padding rows are masked out by one-hot times `demo_mask`)."""
    mask = problem.demo_mask
    resp = jax.nn.one_hot(labels, config.num_slots, dtype=mask.dtype) * mask[:, None]
    mass = resp.sum(axis=0)
    active = mass > 0
    start = jnp.full(problem.features.num_features, config.prior_mean, mask.dtype)
    weights = jax.vmap(lambda r: refit_one(start, r, problem, config), in_axes=1)(resp)
    weights = jnp.where(active[:, None], weights, config.prior_mean)
    zero = jnp.zeros((), mask.dtype)
    # `polish` reads weights, mass and active and refreshes the rest it reports; the
    # iteration bookkeeping is a shell.
    state = EMState(weights, mass, active, (), zero, zero, jnp.array(0, jnp.int32),
                    jnp.array(False), zero, jnp.array(0, jnp.int32), jnp.array(False))
    state = jax.lax.fori_loop(0, passes, lambda _, s: polish(s, problem, config), state)
    return state.score, state.log_likelihood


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
    merge_steps: int = 20,
    passes: int = 4,
    max_clusters: int = 10,
) -> tuple[float, float]:
    """The Laplace log evidence that `fit_em` maximises, of the partition `labels`.

    Each group's reward is its MAP under the base measure `N(prior_mean, prior_scale^2)`
    (`merge_steps` L-BFGS iterations from the prior mean, as EM refits a merged cluster);
    then `passes` polishes, each one E-step (the demonstrations' responsibilities under the
    groups' rewards and masses) and an L-BFGS refit of every group, as `fit_em` ends its
    fits. The score is of the soft clustering so reached, which starts at `labels` and moves
    little from a partition the rewards support; it is `fit_em`'s `extras["score"]` for
    EM's own assignments up to that polishing. Approximate, as EM's objective is: a Laplace
    approximation of each cluster's marginal likelihood and the Ewens probability of the
    soft masses (see `log_evidence`). Equal hyperparameters to the fit's make the scores
    comparable.

    Args:
        mdp, features, demos: the problem (validated as `fit_em` does).
        labels: `(N,)` integer group of each demonstration; any ids (only which
            demonstrations share one matters), at most `max_clusters` distinct ones.
        alpha, prior_mean, prior_scale, temperature, merge_steps: as in `fit_em`.
        passes: polishes after the refit (integer >= 1; each ends by scoring).
        max_clusters: the slots of the compiled program (partitions with up to this many
            groups share it; capped at N).

    Returns:
        `(score, log_likelihood)`: the log evidence and the marginal log-likelihood of the
        demonstrations, floats.

    Raises:
        InputError: labels of the wrong length, not integers, or more distinct groups than
            `max_clusters`; bad hyperparameters or data (as `fit_em`).
    """
    check_counts(max_clusters=max_clusters)
    k = check_clustering_inputs(mdp, features, demos,
                                max_clusters=min(int(max_clusters), demos.num_demos), alpha=alpha,
                                prior_scale=prior_scale, temperature=temperature)
    check_counts(merge_steps=merge_steps)
    check_counts(passes=passes)
    raw = np.asarray(labels)
    if raw.shape != (demos.num_demos,):
        raise InputError(f"labels must have shape ({demos.num_demos},), one per "
                         f"demonstration, got {raw.shape}")
    if raw.dtype.kind not in "iu":
        if raw.dtype.kind != "f" or not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
            raise InputError(f"labels must be integers, got dtype {raw.dtype}")
    _, ids = np.unique(raw, return_inverse=True)
    if ids.max() + 1 > k:
        raise InputError(f"labels hold {ids.max() + 1} groups, more than max_clusters={k}")
    config = EMConfig(alpha=float(alpha), prior_mean=float(prior_mean),
                      prior_scale=float(prior_scale), temperature=float(temperature),
                      merge_steps=int(merge_steps), num_slots=k)
    problem = make_problem(mdp, features, demos)
    padded = np.zeros(problem.demo_mask.shape[0], np.int32)
    padded[:demos.num_demos] = ids
    score, ll = _score(problem, jax.device_put(padded), config=config, passes=int(passes))
    return float(score), float(ll)
