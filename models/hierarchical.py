"""Per-demonstration rewards: the likelihood of each demonstration under its own weights, and
a hierarchical (per-demonstrator) NumPyro program built on it.

`demo_log_likelihoods` takes `(N, D)` weights, one row per demonstration, and returns `(N,)`:
N soft-Bellman backups, one per demonstration, where `cluster_log_likelihoods` with N rows
would compute all N x N pairs. `hierarchical_irl` is the few-line model it is for:

    mean ~ N(prior_mean, prior_scale^2 I),   spread_d ~ HalfNormal(spread_scale),
    weights_n = mean + spread * z_n,  z_n ~ N(0, I)      (non-centred, the default)
    weights_n ~ N(mean, diag(spread^2))                  (centred)

The non-centred form samples `z` and records `weights` as a deterministic site; it avoids the
funnel between `spread` and the per-demonstration weights that stalls NUTS when a
demonstration says little about its own reward (Betancourt & Girolami 2015).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist

from . import _arguments as args
from . import _validation as v
from .errors import InputError
from .mdp import Demonstrations, Features, TabularMDP
from .soft_bellman import _log_likelihood, as_state_action_reward, default_max_iterations

__all__ = ["demo_log_likelihoods", "hierarchical_irl"]


def demo_log_likelihoods(mdp: TabularMDP, features: Features, demos: Demonstrations,
                         weights: jax.Array, *, temperature: float = 1.0) -> jax.Array:
    """Log-likelihood of each demonstration under its own reward.

    Args:
        mdp: the MDP; demonstrations must fit it.
        features: `(S, A, D)` features.
        demos: N demonstrations.
        weights: `(N, D)`, row n the reward weights of demonstration n.
        temperature: demonstrator temperature.

    Returns:
        `(N,)`: entry n is `log p(demo_n | weights_n)`; one `vmap`ped soft-Bellman backup per
        demonstration.

    Raises:
        InputError: `weights` not `(N, D)`, or demonstrations that do not fit the MDP.
    """
    n, d = demos.num_demos, features.num_features
    weights = jnp.asarray(weights)
    if tuple(jnp.shape(weights)) != (n, d):
        raise InputError(f"weights must be (N={n}, D={d}), one row per demonstration, got "
                         f"shape {tuple(jnp.shape(weights))}")
    args.check_demos(mdp, demos)  # once, on the concrete data (not per traced row)
    args.check_temperature(temperature)
    max_iterations = None if mdp.discount is None else default_max_iterations(mdp.discount,
                                                                               1e-6)
    structure = jax.tree.structure(demos)

    def one(w, states, actions, lengths):
        single = jax.tree.unflatten(structure, [states[None], actions[None], lengths[None]])
        reward = as_state_action_reward(mdp, features.reward(w))
        return _log_likelihood(mdp, reward, single, temperature, tol=1e-6,
                               max_iterations=max_iterations, causal=True)[0]

    return jax.vmap(one)(weights, demos.states, demos.actions, demos.lengths)


def hierarchical_irl(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    spread_scale: float = 1.0,
    temperature: float = 1.0,
    noncentred: bool = True,
    likelihood_scale: float | jax.Array = 1.0,
) -> jax.Array:
    """Per-demonstrator rewards around a population mean (see the module docstring).

    Sites: `mean (D,)`, `spread (D,)`; in `plate("demos")`: `z (N, D)` and deterministic
    `weights (N, D)` (non-centred) or `weights (N, D)` (centred); factor `demonstrations (N,)`.

    Returns:
        `(N,)` per-demonstration log-likelihood.
    """
    for name, value, low in (("prior_scale", prior_scale, 0.0),
                             ("spread_scale", spread_scale, 0.0),
                             ("temperature", temperature, 0.0), ("prior_mean", prior_mean, None),
                             ("likelihood_scale", likelihood_scale, 0.0)):
        if name == "likelihood_scale" and isinstance(value, jax.core.Tracer):
            continue  # traced (e.g. a mask inside a fit): checked by whoever made it
        if name == "likelihood_scale" and jnp.ndim(value) > 0:  # per-demonstration weights
            scale = v.real_array(name, value, allow_bool=False)  # finite, real
            if (scale < 0).any():
                raise InputError(f"{name} must be non-negative, got {scale.min()}")
            continue
        v.real_scalar(name, value, low=low, expected="be a finite number" if low is None
                      else "be a positive number")
    d = features.num_features
    mean = numpyro.sample("mean", dist.Normal(prior_mean, prior_scale).expand([d]).to_event(1))
    spread = numpyro.sample("spread", dist.HalfNormal(spread_scale).expand([d]).to_event(1))
    with numpyro.plate("demos", demos.num_demos):
        if noncentred:
            z = numpyro.sample("z", dist.Normal(0.0, 1.0).expand([d]).to_event(1))
            weights = numpyro.deterministic("weights", mean + spread * z)
        else:
            weights = numpyro.sample("weights", dist.Normal(mean, spread).to_event(1))
        loglik = demo_log_likelihoods(mdp, features, demos, weights, temperature=temperature)
        numpyro.factor("demonstrations", likelihood_scale * loglik)
    return loglik
