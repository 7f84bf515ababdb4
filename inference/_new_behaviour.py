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
standard error `sqrt(1/ESS - 1/J)` of the evidence (J importance draws; the delta-method
standard error of its logarithm), and the Laplace estimate itself as a cross-check.

Several temperatures (a fit that inferred its temperature has one per posterior draw): the
soft-Bellman policy is homogeneous, `pi_T(phi w) = pi_Tr(phi w Tr / T)`, so

    p(demo | new, T) = integral p(demo | v, Tr) N(v; c prior_mean, c^2 prior_scale^2 I) dv,

c = Tr / T: the evidence at T is that at a reference Tr (the median) under the base measure
scaled by c. One proposal and one set of likelihood evaluations at Tr then serve every T,
only the prior's density in the weights changing; the defensive part is the widest scaled
prior, so each temperature's weights stay bounded.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from bcirl.models import Demonstrations, Features, InputError, TabularMDP, log_likelihood
from bcirl.models import _validation as v
from bcirl.models._arguments import check_lapse, check_temperature

__all__ = ["NewBehaviourEvidence", "new_behaviour_evidence", "demo_log_likelihood"]

#: share of the importance draws taken from the prior (the defensive part)
_DEFENSIVE = 0.1
#: the Laplace covariance is inflated by this factor squared (heavier than the posterior)
_INFLATE = 1.3
#: the largest ratio of the temperatures one call serves
_MAX_SPREAD = 1e3


class NewBehaviourEvidence(NamedTuple):
    """The base measure's evidence of each demonstration.

    Attributes:
        log_evidence: `(N,)` importance-sampling estimate of `log p(demo_n | new)`; `(M, N)`,
            a row per temperature, when M temperatures were asked for.
        ess: `(N,)` or `(M, N)`: effective sample size of the importance weights (out of
            the J = `num_samples` draws).
        relative_se: `(N,)` or `(M, N)`: estimated relative standard error of the evidence,
            `sqrt(1/ESS - 1/J)`; also the standard error of `log_evidence`.
        laplace_log_evidence: `(N,)` the Laplace approximation at the mode (a cross-check;
            at the median temperature).
        mode: `(N, D)` the per-demonstration posterior mode under the base measure (at the
            median temperature).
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


def _newton_mode(log_post, start, prior_sd, *, newton_steps: int, lapse: float):
    """Mode and precision `(D,), (D, D)` of a strictly concave `log_post` by Newton's method."""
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
            values = jnp.maximum(values, 1.0 / prior_sd**2)
            precision = (vectors * values) @ vectors.T
        step = jnp.linalg.solve(precision, grad(w))
        norm = jnp.linalg.norm(step)
        return w + step * jnp.minimum(1.0, 3.0 * prior_sd / jnp.maximum(norm, 1e-30)), precision

    eye = jnp.eye(start.shape[-1], dtype=start.dtype)
    mode, precision = jax.lax.fori_loop(0, newton_steps, newton, (start, eye / prior_sd**2))
    return mode, 0.5 * (precision + precision.T)


def _one_demo(key, mdp, features, states, actions, length, prior_mean, prior_scale,
              temperatures, *, num_samples: int, newton_steps: int, lapse: float):
    """The estimates at each of the `(G,)` temperatures from one set of likelihood
    evaluations at the reference (their median); see `new_behaviour_evidence`."""
    d = features.num_features
    mean0 = jnp.full(d, prior_mean, features.values.dtype)
    # Laplace components of the proposal at the temperatures' median and, for several, their
    # 10% and 90% quantiles (a base measure of its own each, so the proposal follows the
    # integrand as it moves with the temperature).
    levels = (0.5,) if temperatures.shape[0] == 1 else (0.5, 0.1, 0.9)
    anchors = jnp.quantile(temperatures, jnp.asarray(levels, temperatures.dtype))
    reference = anchors[0]
    # `v = w * reference / T` has the likelihood at T of `w` at the reference, and the base
    # measure N(prior_mean * c, (prior_scale * c)^2), c = reference / T, in `v`.
    scales = reference / temperatures  # (G,)

    def log_likelihood_at_reference(v):
        return demo_log_likelihood(mdp, features, v, states, actions, length, reference, lapse)

    def log_post(v, c):  # unnormalised: log-likelihood + the base measure scaled by c
        return log_likelihood_at_reference(v) - jnp.sum((v - c * mean0) ** 2) / (
            2 * (c * prior_scale) ** 2) - 0.5 * d * jnp.log(2 * math.pi * (c * prior_scale) ** 2)

    def anchor_mode(c):
        return _newton_mode(lambda v: log_post(v, c), c * mean0, c * prior_scale,
                            newton_steps=newton_steps, lapse=lapse)

    modes, precisions = jax.vmap(anchor_mode)(reference / anchors)  # (A, D), (A, D, D)
    prec_chol = jnp.linalg.cholesky(precisions)
    cov_chol = jnp.linalg.cholesky(jnp.linalg.inv(precisions))  # (A, D, D)
    laplace = log_post(modes[0], 1.0) + 0.5 * d * math.log(2 * math.pi) \
        - jnp.sum(jnp.log(jnp.diag(prec_chol[0])))

    # The defensive part is the widest of the G base measures, so that every temperature's
    # weights stay bounded by p(demo | v) / eps times a constant (a narrower Gaussian over a
    # wider one is bounded; the converse is not). The draws are stratified: a fixed count
    # from each part, weighted by the mixture of the parts at those shares.
    eye = jnp.eye(d, dtype=mean0.dtype)
    widest = jnp.max(scales)
    num_prior = max(1, round(_DEFENSIVE * num_samples))
    per_anchor = (num_samples - num_prior) // len(levels)
    counts = [num_prior, num_samples - num_prior - per_anchor * (len(levels) - 1)] \
        + [per_anchor] * (len(levels) - 1)
    keys = jax.random.split(key, len(counts))
    parts = [widest * (mean0 + prior_scale * jax.random.normal(keys[0], (counts[0], d),
                                                               mean0.dtype))]
    for a in range(len(levels)):
        z = jax.random.normal(keys[a + 1], (counts[a + 1], d), mean0.dtype)
        parts.append(modes[a] + _INFLATE * z @ cov_chol[a].T)
    samples = jnp.concatenate(parts)  # (J, D)
    log_parts = [_log_normal(samples, widest * mean0, widest * prior_scale * eye)] + [
        _log_normal(samples, modes[a], _INFLATE * cov_chol[a]) for a in range(len(levels))]
    shares = jnp.log(jnp.asarray(counts, mean0.dtype) / num_samples)
    log_q = logsumexp(jnp.stack(log_parts) + shares[:, None], axis=0)
    ll = jax.vmap(log_likelihood_at_reference)(samples)
    log_prior = jax.vmap(lambda c: _log_normal(samples, c * mean0, c * prior_scale * eye))(
        scales)  # (G, J)
    log_w = ll + log_prior - log_q
    log_z = logsumexp(log_w, axis=-1) - math.log(num_samples)
    ess = jnp.exp(2 * logsumexp(log_w, axis=-1) - logsumexp(2 * log_w, axis=-1))
    rse = jnp.sqrt(jnp.maximum(1.0 / ess - 1.0 / num_samples, 0.0))
    return NewBehaviourEvidence(log_z, ess, rse, laplace, modes[0])


@partial(jax.jit, static_argnames=("num_samples", "newton_steps", "lapse"))
def _evidence(keys, mdp, features, demos, prior_mean, prior_scale, temperatures, *,
              num_samples: int, newton_steps: int, lapse: float = 0.0):
    one = partial(_one_demo, num_samples=num_samples, newton_steps=newton_steps, lapse=lapse)
    return jax.vmap(one, in_axes=(0, None, None, 0, 0, 0, None, None, None))(
        keys, mdp, features, demos.states, demos.actions, demos.lengths, prior_mean,
        prior_scale, temperatures)


def new_behaviour_evidence(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature=1.0,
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
        temperature: demonstrator temperature: a number, or `(M,)` temperatures (e.g. of M
            posterior draws of a fit that inferred it), at each of which the evidence is
            estimated. The likelihood at T of weights w is that at a reference T_r (the
            median) of `v = w T_r / T`, whose base measure is the prior scaled by `T_r / T`;
            so one set of J likelihood evaluations per demonstration, at T_r, serves every
            temperature, only the prior's density in the importance weights changing. The
            proposal's defensive part is the widest of these priors, which keeps every
            temperature's weights bounded; the further a temperature is from T_r, the
            lower its effective sample size (reported per temperature).
        lapse: the epsilon-Boltzmann lapse of the fit (`log_likelihood`). With a lapse the
            log-likelihood is not concave in the weights; the Newton steps then clip the
            curvature's eigenvalues at the prior precision, and `laplace_log_evidence` is
            a cruder cross-check (the importance estimate stays consistent).
        num_samples: importance draws J per demonstration (static).
        newton_steps: Newton iterations for the mode (static).

    Returns:
        `NewBehaviourEvidence`: `log_evidence`, `ess`, `relative_se` `(N,)` for one
        temperature, `(M, N)` for M; `laplace_log_evidence (N,)` and `mode (N, D)` at the
        (reference) temperature.

    Raises:
        InputError: a temperature that is not a finite number > 0, or an empty or
            multi-dimensional array of them.
    """
    dtype = features.values.dtype
    temperatures = _check_temperatures(temperature)
    keys = jax.random.split(key, demos.num_demos)
    out = _evidence(keys, mdp, features, demos, jnp.asarray(prior_mean, dtype),
                    jnp.asarray(prior_scale, dtype), jnp.asarray(temperatures, dtype),
                    num_samples=int(num_samples), newton_steps=int(newton_steps),
                    lapse=check_lapse(lapse))
    per_temperature = (out.log_evidence, out.ess, out.relative_se)  # (N, M) each
    if np.ndim(temperature) == 0:
        per_temperature = tuple(x[:, 0] for x in per_temperature)
    else:
        per_temperature = tuple(x.T for x in per_temperature)
    return NewBehaviourEvidence(*per_temperature, out.laplace_log_evidence, out.mode)


def _check_temperatures(temperature) -> np.ndarray:
    """`(M,)` float temperatures, each finite and > 0 (a number gives M = 1)."""
    values = v.as_array("temperature", temperature)  # ragged input: one named error
    if values.ndim == 0:
        check_temperature(temperature)
        return np.array([float(temperature)])
    if values.size and v.kind(values) not in "iuf":  # not bools, strings or objects
        raise InputError(f"temperature must be a number or a 1-D array of numbers, got "
                         f"{v.describe_dtype(values)}")
    values = values.astype(float)
    if values.ndim != 1 or values.size == 0:
        raise InputError(f"temperature must be a number or a non-empty 1-D array of them, "
                         f"got shape {values.shape}")
    bad = ~(np.isfinite(values) & (values > 0))
    if bad.any():
        raise InputError(f"temperature must be finite numbers > 0 (smaller is more rational), "
                         f"got {values[bad][0]} at position {int(np.argmax(bad))}")
    if values.max() > _MAX_SPREAD * values.min():
        # one importance sampler serves them all; beyond this its weights degenerate (and
        # the scaled priors leave float32)
        raise InputError(f"temperature must span at most a factor {_MAX_SPREAD:g}, got "
                         f"{values.min():.3g} to {values.max():.3g}; estimate far-apart "
                         f"temperatures in separate calls")
    return values
