"""Which behaviour a new demonstration belongs to, and how likely it is under the fit."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    mixture_log_likelihood,
)

__all__ = ["check_mixture", "cluster_log_likelihoods", "predict_clusters"]

#: how far the mixing may sum from 1 (rounding in a float32 fit and its JSON round trip)
_MIXING_TOLERANCE = 1e-3


def check_mixture(weights, mixing, num_features: int, *, what: str = "the fit") -> None:
    """Validate fitted reward weights and mixing probabilities.

    Args:
        weights: `(K, D)` reward weights, finite in float32.
        mixing: `(K,)` cluster probabilities: finite, non-negative, summing to 1.
        num_features: D, the MDP's feature count.
        what: where they come from, for the message (e.g. the summary.json path).

    Raises:
        InputError: a wrong shape, a non-finite number, or mixing that is not a
            probability vector; the message names the field and the first offending index.
    """
    try:
        weights, mixing = np.asarray(weights, float), np.asarray(mixing, float)
    except (TypeError, ValueError):
        raise InputError(f"{what}: weights and mixing must be arrays of numbers") from None
    if weights.ndim != 2 or weights.shape[0] < 1 or weights.shape[1] != num_features:
        raise InputError(f"{what}: weights must have shape (K, {num_features}) with K >= 1 "
                         f"(one row per cluster, one column per feature), got {weights.shape}")
    if mixing.shape != weights.shape[:1]:
        raise InputError(f"{what}: mixing must be {weights.shape[0]} non-negative "
                         f"probabilities (one per row of weights), got shape {mixing.shape}")
    big = float(np.finfo(np.float32).max)
    for name, values in (("weights", weights), ("mixing", mixing)):
        bad = np.argwhere(~(np.abs(values) <= big))  # NaN, inf, or beyond float32
        if bad.size:
            index = [int(i) for i in bad[0]]
            raise InputError(f"{what}: {name} must be finite numbers within float32 range, "
                             f"got {values[tuple(index)]} at {index}")
    if np.any(mixing < 0) or abs(float(mixing.sum()) - 1) > _MIXING_TOLERANCE:
        raise InputError(f"{what}: mixing must be non-negative probabilities summing to 1, "
                         f"got {mixing.tolist()!r:.80}")


def predict_clusters(mdp: TabularMDP, features: Features, demos: Demonstrations, weights,
                     mixing, temperature: float = 1.0,
                     allow_impossible: bool = False) -> dict[str, np.ndarray]:
    """Posterior cluster probabilities of new demonstrations under fitted weights and mixing.

    Args:
        mdp, features: the model the fit was made on.
        demos: N new demonstrations.
        weights: `(K, D)` fitted reward weights.
        mixing: `(K,)` fitted cluster probabilities (summing to 1).
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP.

    Returns:
        NumPy arrays: `responsibilities (N, K)`, `assignments (N,)`, `log_likelihood (N,)`
        (marginal over clusters), `cluster_log_likelihood (N, K)`.

    Raises:
        InputError: bad weights or mixing (see `check_mixture`), or demonstrations that do
            not fit the MDP.
    """
    check_mixture(weights, mixing, features.num_features)
    weights = jnp.asarray(weights, jnp.result_type(float))
    mixing = jnp.asarray(mixing, jnp.result_type(float))
    demos.check_mdp(mdp, allow_impossible=allow_impossible)
    ll = cluster_log_likelihoods(mdp, features, demos, weights, temperature=temperature)
    log_mixing = jnp.log(mixing / mixing.sum())
    resp = np.asarray(cluster_responsibilities(log_mixing, ll))
    return {
        "responsibilities": resp,
        "assignments": np.argmax(resp, axis=1),
        "log_likelihood": np.asarray(mixture_log_likelihood(log_mixing, ll)),
        "cluster_log_likelihood": np.asarray(ll),
    }
