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

__all__ = ["cluster_log_likelihoods", "predict_clusters"]


def predict_clusters(mdp: TabularMDP, features: Features, demos: Demonstrations, weights,
                     mixing, temperature: float = 1.0) -> dict[str, np.ndarray]:
    """Posterior cluster probabilities of new demonstrations under fitted weights and mixing.

    Args:
        mdp, features: the model the fit was made on.
        demos: N new demonstrations.
        weights: `(K, D)` fitted reward weights.
        mixing: `(K,)` fitted cluster probabilities.

    Returns:
        NumPy arrays: `responsibilities (N, K)`, `assignments (N,)`, `log_likelihood (N,)`
        (marginal over clusters), `cluster_log_likelihood (N, K)`.
    """
    weights = jnp.asarray(weights, jnp.result_type(float))
    mixing = jnp.asarray(mixing, jnp.result_type(float))
    if weights.ndim != 2 or weights.shape[1] != features.num_features:
        raise InputError(f"weights must have shape (K, {features.num_features}), "
                         f"got {weights.shape}")
    if mixing.shape != weights.shape[:1] or bool(jnp.any(mixing < 0)):
        raise InputError(f"mixing must be {weights.shape[0]} non-negative probabilities")
    demos.check_mdp(mdp)
    ll = cluster_log_likelihoods(mdp, features, demos, weights, temperature=temperature)
    log_mixing = jnp.log(mixing / mixing.sum())
    resp = np.asarray(cluster_responsibilities(log_mixing, ll))
    return {
        "responsibilities": resp,
        "assignments": np.argmax(resp, axis=1),
        "log_likelihood": np.asarray(mixture_log_likelihood(log_mixing, ll)),
        "cluster_log_likelihood": np.asarray(ll),
    }
