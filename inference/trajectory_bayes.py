"""Bayesian trajectory IRL: NUTS over the reward weights of `p(u) ∝ exp(w . Phi(u))`.

Samples the NumPyro program `models.trajectory_likelihood.trajectory_bayes` (Gaussian prior,
Laplace log-likelihood per demonstration) with NumPyro's NUTS kernel in one module-level
compiled program per configuration and shape, as `nuts.fit_nuts` does for tabular IRL: a
second fit of the same settings and (bucketed) shapes compiles nothing. Chains start at the
MAP weights of `fit_trajectory_maxent` with a small jitter, inside the region where every
demonstration's `-H` is positive definite (the likelihood is zero outside it). The result's
posterior converts to ArviZ (`IRLResult.to_arviz()`), with the per-demonstration
log-likelihood for LOO / WAIC.

Approximate: the likelihood is the Laplace approximation (exact in the linear-quadratic case).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import NUTS
from numpyro.infer.util import potential_energy

from bcirl.models import InputError
from bcirl.models import _validation as v
from bcirl.models.trajectory import Scene, TrajectoryModel
from bcirl.models.trajectory_likelihood import trajectory_bayes

from .nuts import RHAT_CONVERGED, _diagnostics
from .posterior_tree import posterior_tree
from .results import IRLResult
from .trajectory_maxent import (
    _log_likelihoods,
    fit_trajectory_maxent,
    make_trajectory_problem,
    per_demo_log_likelihood,
)

__all__ = ["TrajectoryNUTSConfig", "fit_trajectory_nuts"]


@dataclasses.dataclass(frozen=True)
class TrajectoryNUTSConfig:
    """Static settings of one sampler program (the `jit` cache key)."""

    num_chains: int = 4
    num_warmup: int = 300
    num_samples: int = 300
    prior_mean: float = 0.0
    prior_scale: float = 10.0
    target_accept_prob: float = 0.8
    max_tree_depth: int = 8


@functools.partial(jax.jit, static_argnames=("config",))
def _sample(key, start, problem, *, config: TrajectoryNUTSConfig):
    model = functools.partial(trajectory_bayes, prior_mean=config.prior_mean,
                              prior_scale=config.prior_scale)
    args = (problem.expansion, problem.mask)

    def potential(z):
        return potential_energy(model, args, {}, z)

    kernel = NUTS(potential_fn=potential, target_accept_prob=config.target_accept_prob,
                  max_tree_depth=config.max_tree_depth)
    state = kernel.init(jax.random.split(key, config.num_chains), config.num_warmup,
                        {"weights": start})

    def body(current, _):
        current = kernel.sample(current, (), {})
        return current, (current.z["weights"], current.diverging, current.num_steps)

    _, (weights, diverging, steps) = jax.lax.scan(body, state, None,
                                                  length=config.num_warmup + config.num_samples)
    weights, diverging = weights[config.num_warmup:], diverging[config.num_warmup:]
    steps = steps[config.num_warmup:]
    ll = jax.lax.map(jax.vmap(lambda w: per_demo_log_likelihood(w, problem.expansion)),
                     weights)  # (S, C, N_b)
    return tuple(jnp.swapaxes(x, 0, 1) for x in (weights, ll, diverging, steps))


def _observed(problem, n: int) -> dict:
    """The demonstrations as ArviZ's `observed_data`: the controls (padding past a length as
    0, as the fit read them) and, for padded scenes, each trajectory's length."""
    observed = {"controls": np.asarray(problem.controls)[:n]}
    if problem.scenes.length is not None:
        observed["lengths"] = np.asarray(problem.scenes.length)[:n]
    return observed


def fit_trajectory_nuts(key: jax.Array, model: TrajectoryModel, scenes: Scene, controls, *,
                        num_chains: int = 4, num_warmup: int = 300, num_samples: int = 300,
                        prior_mean: float = 0.0, prior_scale: float = 10.0,
                        init_spread: float = 0.01) -> IRLResult:
    """Sample the posterior over trajectory reward weights by NUTS.

    Args:
        key: PRNG key.
        model: features and dynamics.
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` one demonstration per scene.
        num_chains, num_warmup, num_samples: C vectorised chains, warmup and kept draws.
        prior_mean, prior_scale: Gaussian prior on each weight.
        init_spread: relative jitter of the chains' starts around the MAP weights.

    Returns:
        `IRLResult` (method `"trajectory_nuts"`): `weights (1, D)` the posterior mean,
        per-demonstration log-likelihood at it, `posterior` (the `posterior_tree` DataTree:
        `weights (chain, draw, 1, D)`, `log_likelihood.demonstrations (chain, draw, N)`,
        `observed_data.controls (demo, step, controls_component)`, padding as 0, and
        `observed_data.lengths (demo,)` for padded scenes), extras
        `r_hat`, `ess`, `divergences`, `weights_sd`, `map_weights`, `leapfrog_steps_mean`
        (per kept draw, over the chains: the trees' size); `converged` when every
        weight's r_hat is below 1.01.

    Raises:
        InputError: bad inputs, or data with no weights of finite likelihood.
    """
    start_time = time.perf_counter()
    for name, value, low in (("num_chains", num_chains, 1), ("num_warmup", num_warmup, 0),
                             ("num_samples", num_samples, 1)):
        v.integer_in(name, value, low)
    prior_scale = v.real_scalar("prior_scale", prior_scale, low=0.0,
                                expected="be a positive number")
    config = TrajectoryNUTSConfig(num_chains=num_chains, num_warmup=num_warmup,
                                  num_samples=num_samples,
                                  prior_mean=v.real_scalar("prior_mean", prior_mean),
                                  prior_scale=prior_scale)
    problem = make_trajectory_problem(model, scenes, controls)
    l2 = 1.0 / prior_scale**2
    map_fit = fit_trajectory_maxent(model, scenes, controls, l2=l2)
    if map_fit.extras["status"] == "improper":
        raise InputError(f"no weights tried give these demonstrations a finite likelihood "
                         f"under features {model.features}: the MaxEnt distribution is "
                         f"improper (see bcirl.inference.trajectory_study)")
    k_start, k_chains = jax.random.split(key)
    centre = np.asarray(map_fit.weights[0])
    jitter = np.asarray(jax.random.uniform(k_start, (num_chains, centre.size), minval=-1.0,
                                           maxval=1.0))
    start = centre * (1.0 + init_spread * jitter)
    weights, ll, diverging, steps = (np.asarray(x) for x in _sample(
        k_chains, jax.device_put(start.astype(centre.dtype)), problem, config=config))
    n = int(np.asarray(scenes.start).shape[0])
    ll = ll[..., :n]
    rhat, ess = _diagnostics(weights[:, :, None, :])
    mean = weights.reshape(-1, weights.shape[-1]).mean(0)
    point = np.asarray(_log_likelihoods(jax.device_put(mean), problem.expansion))[:n]
    return IRLResult(
        method="trajectory_nuts",
        weights=mean[None, :],
        mixing=np.ones(1),
        responsibilities=np.ones((n, 1)),
        per_demo_log_likelihood=point,
        feature_names=model.features,
        converged=bool(rhat < RHAT_CONVERGED),
        runtime_s=time.perf_counter() - start_time,
        extras={"r_hat": rhat, "ess": ess, "divergences": int(diverging.sum()),
                "weights_sd": weights.reshape(-1, weights.shape[-1]).std(0).tolist(),
                "map_weights": centre.tolist(), "num_chains": num_chains,
                "leapfrog_steps_mean": float(steps.mean()),
                "num_samples": num_samples},
        posterior=posterior_tree(
            weights=weights[:, :, None, :], log_likelihood=ll, feature_names=model.features,
            demos=_observed(problem, n), inference="mcmc",
            sample_stats={"diverging": diverging}, attrs={"method": "trajectory_nuts"}),
    )
