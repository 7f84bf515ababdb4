"""NumPyro programs over reward weights: one reward, a finite mixture, a Dirichlet process.

Every program computes the `(N, K)` matrix of demonstration log-likelihoods under the K
cluster rewards with one `vmap`ped soft-Bellman call, and marginalises the cluster
assignments exactly:

    log p(demo_n | weights, mixing) = logsumexp_k (log mixing_k + log p(demo_n | weights_k))

No discrete latent is sampled, so the same program serves MAP (AutoDelta), SVI (AutoNormal)
and NUTS. The per-demonstration terms enter through one `numpyro.factor` site,
`"demonstrations"`, inside `plate("demos", N)`, so `numpyro.infer.log_likelihood` and
ArviZ (LOO, WAIC) see one pointwise log-likelihood per demonstration.

Every program takes `likelihood_scale` (default 1): the factor is multiplied by it, giving the
tempered ("power") posterior used for annealing (`bcirl.inference.svi`).

The programs validate their static arguments (numbers of clusters, concentrations) only;
check the data once with `check_problem` before a fit (the arrays may be traced inside one).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from jax.scipy.special import logsumexp

from .errors import InputError
from .mdp import Demonstrations, Features, TabularMDP
from .soft_bellman import log_likelihood

__all__ = [
    "check_problem",
    "cluster_log_likelihoods",
    "log_stick_breaking",
    "log_gaussian_prior",
    "mixture_log_likelihood",
    "cluster_responsibilities",
    "bayesian_irl",
    "mixture_irl",
    "dp_mixture_irl",
]


def _positive(name: str, value, hint: str = "") -> None:
    """Raise `InputError` unless a concrete scalar is a finite positive number."""
    if isinstance(value, jax.core.Tracer):
        return
    try:  # a bool or a string is not a number here, although float() takes them
        ok = not isinstance(value, bool | str) and float(value) > 0.0 and math.isfinite(
            float(value))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"{name} must be a positive number, got {value!r}{hint}")


def _num_clusters(name: str, value) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < 1:
        raise InputError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_problem(mdp: TabularMDP, features: Features, demos: Demonstrations, *,
                  allow_impossible: bool = False) -> None:
    """Check that features and demonstrations fit the MDP (concrete arrays only).

    Args:
        mdp, features, demos: the problem.
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP
            (see `Demonstrations.check_mdp`).

    Raises:
        InputError: features not `(S, A, D)` for the MDP's S and A, a demonstration state or
            action out of range, a demonstration longer than the horizon, or (unless
            `allow_impossible`) one the MDP cannot produce.
    """
    if not isinstance(mdp, TabularMDP):
        raise InputError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")
    if not isinstance(features, Features):
        raise InputError(f"features must be a Features, got {type(features).__name__}")
    if not isinstance(demos, Demonstrations):
        raise InputError(f"demos must be a Demonstrations, got {type(demos).__name__}")
    features.check_mdp(mdp)
    demos.check_mdp(mdp, allow_impossible=allow_impossible)


def cluster_log_likelihoods(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    weights: jax.Array,
    *,
    temperature: float = 1.0,
    lapse: float = 0.0,
) -> jax.Array:
    """Log-likelihood of every demonstration under every cluster's reward.

    Args:
        mdp: the MDP.
        features: `(S, A, D)` features.
        demos: N demonstrations.
        weights: `(K, D)` reward weights, one row per cluster.
        temperature: demonstrator temperature.
        lapse: probability of a uniformly random action per step (`log_likelihood`).

    Returns:
        `(N, K)`: entry `(n, k)` is `log p(demo_n | weights_k)`; one `vmap`ped soft-Bellman call.

    Raises:
        InputError: `weights` is not `(K, D)` with D the number of features (shapes are static,
            so the check is free under `jit`).
    """
    shape = jnp.shape(weights)
    if len(shape) != 2 or shape[1] != features.num_features:
        raise InputError(f"weights must be (K, D={features.num_features}), one row per "
                         f"cluster, got shape {tuple(shape)}")

    def one(w):
        return log_likelihood(mdp, features.reward(w), demos, temperature=temperature,
                              lapse=lapse)

    return jax.vmap(one, out_axes=1)(weights)


def log_stick_breaking(beta: jax.Array) -> jax.Array:
    """Log mixing proportions of truncated stick-breaking.

    Args:
        beta: `(..., K - 1)` stick fractions in [0, 1].

    Returns:
        `(..., K)`: `log(beta_k) + sum_{j<k} log(1 - beta_j)`; the last cluster takes the rest,
        so the proportions sum to one.
    """
    log_rest = jnp.cumsum(jnp.log1p(-beta), axis=-1)
    zeros = jnp.zeros(beta.shape[:-1] + (1,), beta.dtype)  # K = 1 (no sticks) included
    before = jnp.concatenate([zeros, log_rest], axis=-1)  # log prod_{j<k} (1 - beta_j)
    log_beta = jnp.concatenate([jnp.log(beta), zeros], axis=-1)
    return log_beta + before


def log_gaussian_prior(weights: jax.Array, mean, scale) -> jax.Array:
    """`(...)`: `-|w - mean|^2 / (2 scale^2)`, the unnormalised log density of the isotropic
    Gaussian prior over reward weights `(..., D)` (the base measure of the mixtures)."""
    return -jnp.sum((weights - mean) ** 2, axis=-1) / (2.0 * scale**2)


def mixture_log_likelihood(log_mixing: jax.Array, loglik: jax.Array) -> jax.Array:
    """`(N,)` per-demonstration log-likelihood with assignments summed out.

    Args:
        log_mixing: `(K,)` log mixing proportions (`-inf` for an unused cluster).
        loglik: `(N, K)` from `cluster_log_likelihoods`.
    """
    return logsumexp(log_mixing + loglik, axis=-1)


def cluster_responsibilities(log_mixing: jax.Array, loglik: jax.Array) -> jax.Array:
    """`(N, K)` posterior probability that demonstration n came from cluster k."""
    joint = log_mixing + loglik
    return jnp.exp(joint - logsumexp(joint, axis=-1, keepdims=True))


def _observe(mdp, features, demos, log_mixing, weights, temperature, record, scale=1.0,
             lapse=0.0):
    loglik = cluster_log_likelihoods(mdp, features, demos, weights, temperature=temperature,
                                     lapse=lapse)
    per_demo = mixture_log_likelihood(log_mixing, loglik)
    if record:
        numpyro.deterministic("responsibilities", cluster_responsibilities(log_mixing, loglik))
    with numpyro.plate("demos", demos.num_demos):
        numpyro.factor("demonstrations", scale * per_demo)
    return per_demo


def _weights_prior(num_features: int, prior_mean, prior_scale):
    _positive("prior_scale", prior_scale)
    return dist.Normal(prior_mean, prior_scale).expand([num_features]).to_event(1)


def _temperature(temperature, temperature_scale):
    """The fixed temperature, or (with `temperature_scale`) the site
    `temperature ~ LogNormal(log temperature, temperature_scale)`: the fixed value becomes the
    prior median. The likelihood depends on `weights / temperature` only (the soft-Bellman
    policy is homogeneous: `pi_T(phi w) = pi_1(phi w / T)`), so the two are separated by their
    priors alone."""
    _positive("temperature", temperature)
    if temperature_scale is None:
        return temperature
    _positive("temperature_scale", temperature_scale)
    return numpyro.sample("temperature", dist.LogNormal(jnp.log(temperature),
                                                        temperature_scale))


def bayesian_irl(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    likelihood_scale: float | jax.Array = 1.0,
    lapse: float = 0.0,
    temperature_scale: float | None = None,
) -> jax.Array:
    """Bayesian IRL (Ramachandran & Amir 2007): one reward, `weights ~ N(mean, scale^2 I)`.

    `lapse` (all three programs here): the epsilon-Boltzmann likelihood of `log_likelihood`.
    `temperature_scale` (all three): None keeps the temperature fixed; a positive number
    infers it, `temperature ~ LogNormal(log temperature, temperature_scale)` (site
    `temperature`, shared by all clusters), identified only through the priors since the
    likelihood depends on `weights / temperature` alone.

    Sites: `weights (D,)`, `temperature` (only with `temperature_scale`); factor
    `demonstrations (N,)` in `plate("demos")`.

    Returns:
        `(N,)` per-demonstration log-likelihood.
    """
    temperature = _temperature(temperature, temperature_scale)
    weights = numpyro.sample("weights", _weights_prior(features.num_features, prior_mean,
                                                      prior_scale))
    return _observe(mdp, features, demos, jnp.zeros(1), weights[None], temperature, False,
                    likelihood_scale, lapse)


def mixture_irl(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    num_clusters: int,
    *,
    concentration: float = 1.0,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    record_responsibilities: bool = False,
    likelihood_scale: float | jax.Array = 1.0,
    lapse: float = 0.0,
    temperature_scale: float | None = None,
) -> jax.Array:
    """Finite mixture of K rewards (EM-MLIRL of Babes-Vroman et al. 2011, made Bayesian).

    `mixing ~ Dirichlet(concentration * 1_K)`, `weights_k ~ N(mean, scale^2 I)` i.i.d.,
    each demonstration from cluster k with probability `mixing_k`.

    Sites: `mixing (K,)`, `temperature` (with `temperature_scale`), `weights (K, D)` in
    `plate("clusters")`, factor
    `demonstrations (N,)`; with `record_responsibilities`, deterministic
    `responsibilities (N, K)`.

    Raises:
        InputError: `num_clusters < 1` or a non-positive concentration, scale or temperature.
    """
    k = _num_clusters("num_clusters", num_clusters)
    _positive("concentration", concentration)
    temperature = _temperature(temperature, temperature_scale)
    mixing = numpyro.sample("mixing", dist.Dirichlet(jnp.full(k, concentration)))
    with numpyro.plate("clusters", k):
        weights = numpyro.sample("weights", _weights_prior(features.num_features, prior_mean,
                                                          prior_scale))
    return _observe(mdp, features, demos, jnp.log(mixing), weights, temperature,
                    record_responsibilities, likelihood_scale, lapse)


def dp_mixture_irl(
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    alpha: float = 1.0,
    alpha_prior: tuple[float, float] | None = None,
    truncation: int = 10,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    record_responsibilities: bool = False,
    likelihood_scale: float | jax.Array = 1.0,
    lapse: float = 0.0,
    temperature_scale: float | None = None,
) -> jax.Array:
    """Dirichlet-process mixture of rewards, truncated stick-breaking (DPM-BIRL, Choi & Kim).

    `beta_k ~ Beta(1, alpha)` for k < truncation, `mixing = stick_breaking(beta)`, and the
    base measure `weights_k ~ N(mean, scale^2 I)`. With `alpha_prior = (shape, rate)` the
    concentration is learned: `alpha ~ Gamma(shape, rate)`.

    Sites: `alpha` (only with `alpha_prior`), `temperature` (only with `temperature_scale`),
    `beta (truncation - 1,)` in `plate("sticks")`,
    deterministic `mixing (truncation,)`, `weights (truncation, D)` in `plate("clusters")`,
    factor `demonstrations (N,)`; optionally deterministic `responsibilities (N, truncation)`.

    Raises:
        InputError: `truncation < 1`, `alpha <= 0`, or a malformed `alpha_prior`.
    """
    k = _num_clusters("truncation", truncation)
    temperature = _temperature(temperature, temperature_scale)
    if alpha_prior is not None:
        if len(alpha_prior) != 2:
            raise InputError(f"alpha_prior must be (shape, rate), got {alpha_prior!r}")
        _positive("alpha_prior shape", alpha_prior[0])
        _positive("alpha_prior rate", alpha_prior[1])
        alpha = numpyro.sample("alpha", dist.Gamma(alpha_prior[0], alpha_prior[1]))
    else:
        _positive("alpha", alpha, " (the DP concentration; try alpha=1.0)")
    if k > 1:
        with numpyro.plate("sticks", k - 1):
            beta = numpyro.sample("beta", dist.Beta(1.0, alpha))
        log_mixing = log_stick_breaking(beta)
    else:
        log_mixing = jnp.zeros(1)
    numpyro.deterministic("mixing", jnp.exp(log_mixing))
    with numpyro.plate("clusters", k):
        weights = numpyro.sample("weights", _weights_prior(features.num_features, prior_mean,
                                                          prior_scale))
    return _observe(mdp, features, demos, log_mixing, weights, temperature,
                    record_responsibilities, likelihood_scale, lapse)
