"""The evidence of a demonstration under a new, unseen behaviour (the DP's base measure).

Under a Dirichlet-process (CRP) mixture a demonstration may come from a cluster that no
training demonstration opened; its weights are then a fresh draw from the base measure
`N(prior_mean, prior_scale^2 I)`, and the demonstration's evidence is

    p(demo | new) = integral p(demo | w) N(w; prior_mean, prior_scale^2 I) dw.

A demonstration carries tens of steps of evidence, so the likelihood is far narrower than the
prior and plain prior sampling would waste almost every draw. `new_behaviour_evidence` finds
the per-demonstration posterior mode by Newton's method (the maximum-causal-entropy
log-likelihood is concave in linear reward weights, so with the Gaussian prior the objective
is strictly concave), takes the Laplace approximation there, and importance-samples from the
defensive mixture `(1 - eps) N(mode, c^2 Sigma) + eps prior` (Hesterberg 1995): the Laplace
part puts the draws where the integrand is, the prior part bounds the weights by
`p(demo | w) / eps`, so the estimator's variance is finite even when the Laplace fit is poor.
The draws of the two parts are stratified (a fixed count from each) and weighted by the
mixture density, which keeps the estimator unbiased.

Reported with the estimate: the importance-sampling effective sample size and the relative
standard error `sqrt(1/ESS - 1/M)` of the evidence (the delta-method standard error of its
logarithm), and the Laplace estimate itself as a cross-check.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from bcirl.models import Demonstrations, Features, TabularMDP, log_likelihood
from bcirl.models._arguments import check_lapse

__all__ = ["NewBehaviourEvidence", "new_behaviour_evidence", "demo_log_likelihood"]

#: share of the importance draws taken from the prior (the defensive part)
_DEFENSIVE = 0.1
#: the Laplace covariance is inflated by this factor squared (heavier than the posterior)
_INFLATE = 1.3


class NewBehaviourEvidence(NamedTuple):
    """The base measure's evidence of each demonstration.

    Attributes:
        log_evidence: `(N,)` importance-sampling estimate of `log p(demo_n | new)`.
        ess: `(N,)` effective sample size of the importance weights (out of `num_samples`).
        relative_se: `(N,)` estimated relative standard error of the evidence,
            `sqrt(1/ESS - 1/M)`; also the standard error of `log_evidence`.
        laplace_log_evidence: `(N,)` the Laplace approximation at the mode (a cross-check).
        mode: `(N, D)` the per-demonstration posterior mode under the base measure.
    """

    log_evidence: jax.Array
    ess: jax.Array
    relative_se: jax.Array
    laplace_log_evidence: jax.Array
    mode: jax.Array


def demo_log_likelihood(mdp: TabularMDP, features: Features, weights: jax.Array,
                        states: jax.Array, actions: jax.Array, length: jax.Array,
                        temperature, lapse: float = 0.0) -> jax.Array:
    """Scalar `log p(demo | weights)` of one demonstration `(T,)` (for `vmap` over pairs of
    weights and demonstrations, which `cluster_log_likelihoods` does not do)."""
    demo = Demonstrations(states[None], actions[None], length[None])
    return log_likelihood(mdp, features.reward(weights), demo, temperature=temperature,
                          lapse=lapse)[0]


def _log_normal(w, mean, cov_chol):
    """Log density of `N(mean, L L^T)` at `w (..., D)`, `cov_chol` lower-triangular `(D, D)`."""
    d = w.shape[-1]
    z = jax.scipy.linalg.solve_triangular(cov_chol, (w - mean).T, lower=True).T
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diag(cov_chol)))
    return -0.5 * jnp.sum(z**2, axis=-1) - 0.5 * (d * math.log(2 * math.pi) + log_det)


def _one_demo(key, mdp, features, states, actions, length, prior_mean, prior_scale,
              temperature, *, num_samples: int, newton_steps: int, lapse: float):
    d = features.num_features
    mean0 = jnp.full(d, prior_mean, features.values.dtype)

    def log_post(w):  # unnormalised: log-likelihood + log prior (normalised Gaussian)
        ll = demo_log_likelihood(mdp, features, w, states, actions, length, temperature, lapse)
        return ll - jnp.sum((w - mean0) ** 2) / (2 * prior_scale**2) \
            - 0.5 * d * jnp.log(2 * math.pi * prior_scale**2)

    grad, hess = jax.grad(log_post), jax.hessian(log_post)

    def newton(_, carry):
        # The objective is strictly concave, so -H is positive definite; a step is capped at
        # three prior sds so a far-off start cannot overshoot into float overflow. The
        # Hessian is carried out of the loop (that of the last iterate before the mode) so
        # the forward-over-reverse program is traced and compiled once, not twice.
        w, _ = carry
        precision = -hess(w)
        if lapse:
            # With a lapse the log-likelihood is not concave: Newton on the eigenvalues
            # clipped at the prior's precision (a modified Newton step; the importance
            # weights correct whatever proposal this gives).
            values, vectors = jnp.linalg.eigh(0.5 * (precision + precision.T))
            values = jnp.maximum(values, 1.0 / prior_scale**2)
            precision = (vectors * values) @ vectors.T
        step = jnp.linalg.solve(precision, grad(w))
        norm = jnp.linalg.norm(step)
        cap = 3.0 * prior_scale
        return w + step * jnp.minimum(1.0, cap / jnp.maximum(norm, 1e-30)), precision

    eye = jnp.eye(d, dtype=mean0.dtype)
    mode, precision = jax.lax.fori_loop(0, newton_steps, newton, (mean0, eye / prior_scale**2))
    precision = 0.5 * (precision + precision.T)
    prec_chol = jnp.linalg.cholesky(precision)
    cov_chol = jnp.linalg.cholesky(jnp.linalg.inv(precision))
    laplace = log_post(mode) + 0.5 * d * math.log(2 * math.pi) \
        - jnp.sum(jnp.log(jnp.diag(prec_chol)))

    num_prior = max(1, round(_DEFENSIVE * num_samples))
    key_prior, key_laplace = jax.random.split(key)
    z_prior = jax.random.normal(key_prior, (num_prior, d), mean0.dtype)
    z_lap = jax.random.normal(key_laplace, (num_samples - num_prior, d), mean0.dtype)
    samples = jnp.concatenate([mean0 + prior_scale * z_prior,
                               mode + _INFLATE * z_lap @ cov_chol.T])
    eps = num_prior / num_samples
    prior_chol = prior_scale * eye
    log_prior = _log_normal(samples, mean0, prior_chol)
    log_q = jnp.logaddexp(math.log(eps) + log_prior,
                          math.log1p(-eps) + _log_normal(samples, mode, _INFLATE * cov_chol))
    ll = jax.vmap(lambda w: demo_log_likelihood(mdp, features, w, states, actions, length,
                                                temperature, lapse))(samples)
    log_w = ll + log_prior - log_q
    log_z = logsumexp(log_w) - math.log(num_samples)
    ess = jnp.exp(2 * logsumexp(log_w) - logsumexp(2 * log_w))
    rse = jnp.sqrt(jnp.maximum(1.0 / ess - 1.0 / num_samples, 0.0))
    return NewBehaviourEvidence(log_z, ess, rse, laplace, mode)


@partial(jax.jit, static_argnames=("num_samples", "newton_steps", "lapse"))
def _evidence(keys, mdp, features, demos, prior_mean, prior_scale, temperature, *,
              num_samples: int, newton_steps: int, lapse: float = 0.0):
    one = partial(_one_demo, num_samples=num_samples, newton_steps=newton_steps, lapse=lapse)
    return jax.vmap(one, in_axes=(0, None, None, 0, 0, 0, None, None, None))(
        keys, mdp, features, demos.states, demos.actions, demos.lengths, prior_mean,
        prior_scale, temperature)


def new_behaviour_evidence(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    lapse: float = 0.0,
    num_samples: int = 256,
    newton_steps: int = 12,
) -> NewBehaviourEvidence:
    """`log p(demo_n | new behaviour)` for each demonstration, by defensive importance sampling
    around the Laplace approximation (see the module docstring).

    Args:
        key: PRNG key (the estimate is a deterministic function of it).
        mdp, features, demos: the model and N demonstrations (validated by the caller).
        prior_mean, prior_scale: the base measure `N(prior_mean, prior_scale^2 I)` over
            the D weights (the fit's prior).
        temperature: demonstrator temperature.
        lapse: the epsilon-Boltzmann lapse of the fit (`log_likelihood`). With a lapse the
            log-likelihood is not concave in the weights; the Newton steps then clip the
            curvature's eigenvalues at the prior precision, and `laplace_log_evidence` is
            a cruder cross-check (the importance estimate stays consistent).
        num_samples: importance draws M per demonstration (static).
        newton_steps: Newton iterations for the mode (static).

    Returns:
        `NewBehaviourEvidence` of `(N,)` arrays (and `mode (N, D)`).
    """
    keys = jax.random.split(key, demos.num_demos)
    dtype = features.values.dtype
    return _evidence(keys, mdp, features, demos, jnp.asarray(prior_mean, dtype),
                     jnp.asarray(prior_scale, dtype), jnp.asarray(temperature, dtype),
                     num_samples=int(num_samples), newton_steps=int(newton_steps),
                     lapse=check_lapse(lapse))
