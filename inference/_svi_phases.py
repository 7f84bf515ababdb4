"""The two SVI phases of `svi.fit_svi` on `dp_mixture_irl`, compiled once per settings.

`map_phase` runs AutoDelta (MAP) from a batch of starts, `vmap`ped, with or without
likelihood annealing; `vi_phase` runs AutoNormal from a MAP point and draws from it. The
starts are either jittered slots at the base mean (for annealing) or a fitted clustering
placed in the first slots of the truncation.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpyro import handlers
from numpyro.infer import SVI, Trace_ELBO, init_to_value
from numpyro.infer.autoguide import AutoDelta, AutoNormal
from numpyro.infer.util import log_density

from bcirl.models import InputError
from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    dp_mixture_irl,
    log_stick_breaking,
    mixture_log_likelihood,
)

__all__ = ["SVISettings", "annealing_schedule", "expected_responsibilities", "map_phase",
           "vi_phase", "annealed_starts", "starts_from_clusters"]


@dataclasses.dataclass(frozen=True)
class SVISettings:
    """Static hyperparameters of `fit_svi` (hashable, so compiled phases are cached).

    Attributes mirror the keyword arguments of `fit_svi`; `truncation` is `max_clusters`.
    """

    truncation: int = 10
    alpha: float = 1.0
    alpha_prior: tuple[float, float] | None = None
    prior_mean: float = 0.0
    prior_scale: float = 1.0
    temperature: float = 1.0
    lapse: float = 0.0
    num_steps: int = 2000
    learning_rate: float = 0.05
    anneal_fraction: float = 0.6
    anneal_start: float = 0.02
    vi_steps: int = 1000
    vi_learning_rate: float = 0.01
    num_samples: int = 100


def _model(mdp, features, demos, settings: SVISettings):
    def model(scale=1.0):
        return dp_mixture_irl(mdp, features, demos, alpha=settings.alpha,
                              alpha_prior=settings.alpha_prior, truncation=settings.truncation,
                              prior_mean=settings.prior_mean, prior_scale=settings.prior_scale,
                              temperature=settings.temperature, likelihood_scale=scale,
                              lapse=settings.lapse)

    return model


def _init_values(weights, settings: SVISettings):
    values = {"weights": weights}
    if settings.truncation > 1:
        values["beta"] = jnp.full(settings.truncation - 1, 0.5, weights.dtype)
    if settings.alpha_prior is not None:
        values["alpha"] = jnp.asarray(1.0, weights.dtype)
    return values


@functools.partial(jax.jit, static_argnames=("settings", "anneal"))
def map_phase(keys, starts, mdp, features, demos, settings: SVISettings, anneal: bool):
    """AutoDelta runs, one per key and start (`vmap`); returns `(medians, losses (R, steps))`.

    `starts` holds `(R, ...)` initial values of the latent sites; with `anneal` the likelihood
    is tempered by `annealing_schedule`, otherwise it is at full weight throughout.
    """
    model = _model(mdp, features, demos, settings)
    if anneal:
        scales = annealing_schedule(settings.num_steps, settings.anneal_fraction,
                                    settings.anneal_start)
    else:
        scales = jnp.ones(settings.num_steps)
    schedule = optax.exponential_decay(settings.learning_rate, settings.num_steps, 0.1)

    def run(key, values):
        delta = AutoDelta(model, init_loc_fn=init_to_value(values=values))
        svi = SVI(model, delta, optax.adam(schedule), Trace_ELBO())
        state, losses = jax.lax.scan(svi.update, svi.init(key, 1.0), scales)
        return delta.median(svi.get_params(state)), losses

    return jax.vmap(run)(keys, starts)


def annealed_starts(keys, num_features: int, settings: SVISettings):
    """`(R, ...)` starts for annealing: every slot at the base mean, plus a little jitter
    (the symmetry breaking that lets slots split apart as the likelihood is switched on)."""

    def one(key):
        jitter = 0.01 * jax.random.normal(key, (settings.truncation, num_features))
        return _init_values(settings.prior_mean + jitter, settings)

    return jax.vmap(one)(keys)


def starts_from_clusters(weights, mixing, settings: SVISettings):
    """Initial values placing a fitted clustering in the first slots of the truncation.

    Args:
        weights: `(K', D)` cluster weights, K' <= truncation; mixing: `(K',)`.

    Returns:
        `{"weights": (K, D), "beta": (K - 1,)}` (and `alpha` if it is learned): the clusters
        keep their proportions, scaled by `1 - 1e-3`; the free slots sit at the base
        measure's mean and share the remaining `1e-3` (they can still take mass).
    """
    weights = np.asarray(weights, float)
    mixing = np.asarray(mixing, float)
    k, d = settings.truncation, weights.shape[1]
    if len(weights) > k:
        raise InputError(f"init has {len(weights)} clusters, more than max_clusters={k}")
    full = np.full((k, d), settings.prior_mean)
    full[:len(weights)] = weights
    free = 1e-3 if len(weights) < k else 0.0
    pi = np.full(k, free / max(k - len(weights), 1))
    pi[:len(weights)] = (1.0 - free) * mixing / mixing.sum()
    rest = 1.0 - np.concatenate([[0.0], np.cumsum(pi)[:-1]])
    beta = np.clip(pi[:-1] / np.maximum(rest[:-1], 1e-12), 1e-4, 1 - 1e-4)
    return _init_values(jnp.asarray(full, jnp.result_type(float)), settings) | (
        {"beta": jnp.asarray(beta, jnp.result_type(float))} if k > 1 else {})


@functools.partial(jax.jit, static_argnames=("settings",))
def vi_phase(key, point, mdp, features, demos, settings: SVISettings):
    """AutoNormal from the MAP `point`; returns medians, losses, expected responsibilities
    `(N, K)`, per-draw weights, mixing and pointwise log-likelihoods `(S, N)`, and per draw
    the model's log joint density `log p(theta, demos)` and the guide's `log q(theta)` `(S,)`
    (both over the constrained latent values: their difference is the importance log-ratio
    of a draw, for `arviz.loo_approximate_posterior`), then the guide's parameters and the
    draws of every latent site."""
    model = _model(mdp, features, demos, settings)
    normal = AutoNormal(model, init_loc_fn=init_to_value(values=point), init_scale=0.05)
    schedule = optax.exponential_decay(settings.vi_learning_rate, settings.vi_steps, 0.1)
    svi = SVI(model, normal, optax.adam(schedule), Trace_ELBO())
    k_init, k_draw = jax.random.split(key)
    state, losses = jax.lax.scan(lambda s, _: svi.update(s, 1.0), svi.init(k_init, 1.0), None,
                                 length=settings.vi_steps)
    params = svi.get_params(state)
    draws = normal.sample_posterior(k_draw, params, sample_shape=(settings.num_samples,))
    draw_w = draws["weights"]
    draw_lm = log_stick_breaking(draws.get("beta", jnp.zeros((settings.num_samples, 0))))
    resp = expected_responsibilities(mdp, features, demos, draw_w, draw_lm,
                                     temperature=settings.temperature, lapse=settings.lapse)

    def pointwise(x):
        w, lm = x
        ll = cluster_log_likelihoods(mdp, features, demos, w, temperature=settings.temperature,
                                     lapse=settings.lapse)
        return mixture_log_likelihood(lm, ll)

    pointwise_ll = jax.lax.map(pointwise, (draw_w, draw_lm))
    # The prior part of log p from the model with its likelihood site hidden (jit drops the
    # hidden likelihood's computation); the likelihood part is the pointwise sum above.
    prior_only = handlers.block(model, hide=["demonstrations"])

    def densities(draw):
        log_prior, _ = log_density(prior_only, (1.0,), {}, draw)
        log_q, _ = log_density(normal, (1.0,), {}, {**params, **draw})
        return log_prior, log_q

    log_prior, log_q = jax.lax.map(densities, draws)
    log_p = log_prior + pointwise_ll.sum(axis=-1)
    return (normal.median(params), losses, resp, draw_w, jnp.exp(draw_lm), pointwise_ll,
            log_p, log_q, params, draws)


def annealing_schedule(num_steps: int, anneal_fraction: float, anneal_start: float):
    """`(num_steps,)` likelihood scales: geometric from `anneal_start` to 1, then 1."""
    ramp = int(round(anneal_fraction * num_steps))
    if ramp <= 0:
        return jnp.ones(num_steps)
    return jnp.concatenate([jnp.geomspace(anneal_start, 1.0, ramp),
                            jnp.ones(num_steps - ramp)])


def expected_responsibilities(mdp, features, demos, weights, log_mixing, *,
                              temperature: float = 1.0, lapse: float = 0.0) -> jax.Array:
    """Responsibilities averaged over draws.

    Args:
        weights: `(S, K, D)` drawn cluster weights; log_mixing: `(S, K)`.

    Returns:
        `(N, K)` posterior mean of the responsibilities.
    """

    def one(w, lm):
        ll = cluster_log_likelihoods(mdp, features, demos, w, temperature=temperature,
                                     lapse=lapse)
        return cluster_responsibilities(lm, ll)

    return jnp.mean(jax.lax.map(lambda x: one(*x), (weights, log_mixing)), axis=0)
