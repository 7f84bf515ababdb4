"""Which behaviour a new demonstration belongs to, and how likely it is under the fit.

Two levels:

- `predict_clusters`: responsibilities under one set of weights and mixing (a point
  estimate; kept for the code that uses it).
- `predict_behaviours`: the same from a whole posterior (`PosteriorDraws`: NUTS draws, SVI
  guide draws, or an EM point estimate as a single draw with no interval), per draw, with
  the posterior mean and a credible interval of each learned behaviour's probability, and,
  for fits with a DP/CRP prior, the probability of a new, unseen behaviour:

      P(new | demo) ∝ alpha / (N + alpha) * p(demo | new)
      P(k | demo)   ∝ N / (N + alpha) * mixing_k * p(demo | weights_k)

  where N is the number of training demonstrations, `mixing_k` approximates the CRP's
  `N_k / N`, and `p(demo | new)` is the base measure's evidence (`new_behaviour_evidence`:
  defensive importance sampling around the Laplace approximation, ESS and relative error
  reported). A fit that inferred its temperature has one per draw: a new behaviour's weights
  are a fresh draw from the base measure at that draw's temperature, so its evidence is
  estimated at each draw's temperature (one set of likelihood evaluations serving all).

Next-action, occupancy, return and posterior-predictive demonstrations are in
`bcirl.inference.predictive`.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models._arguments import check_lapse
from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    mixture_log_likelihood,
)

from ._new_behaviour import NewBehaviourEvidence, new_behaviour_evidence

__all__ = [
    "BehaviourPrediction",
    "NewBehaviourEvidence",
    "PosteriorDraws",
    "PredictionModel",
    "check_mixture",
    "cluster_log_likelihoods",
    "new_behaviour_evidence",
    "posterior_draws",
    "predict_behaviours",
    "predict_clusters",
    "prediction_model",
]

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
                     allow_impossible: bool = False, *,
                     lapse: float = 0.0) -> dict[str, np.ndarray]:
    """Posterior cluster probabilities of new demonstrations under fitted weights and mixing.

    Args:
        mdp, features: the model the fit was made on.
        demos: N new demonstrations.
        weights: `(K, D)` fitted reward weights.
        mixing: `(K,)` fitted cluster probabilities (summing to 1).
        temperature, lapse: the fit's demonstrator model (`log_likelihood`).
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
    ll = cluster_log_likelihoods(mdp, features, demos, weights, temperature=temperature,
                                 lapse=lapse)
    log_mixing = jnp.log(mixing / mixing.sum())
    resp = np.asarray(cluster_responsibilities(log_mixing, ll))
    return {
        "responsibilities": resp,
        "assignments": np.argmax(resp, axis=1),
        "log_likelihood": np.asarray(mixture_log_likelihood(log_mixing, ll)),
        "cluster_log_likelihood": np.asarray(ll),
    }


class PosteriorDraws(NamedTuple):
    """Draws of a fit's mixture, flattened over chains.

    Attributes:
        weights: `(M, K, D)` reward weights of the K clusters in each of M draws.
        mixing: `(M, K)` cluster probabilities of each draw (summing to 1).
        inference: `"mcmc"` (NUTS draws), `"variational"` (draws of an SVI guide: an
            approximation, its intervals typically too narrow) or `"point"` (one draw, a
            point estimate such as EM's: no interval).
        temperatures: `(M,)` each draw's inferred temperature T_m, or None where the fit
            fixed it. The weights are then the scaled `w T0 / T_m`, scored at the fit's T0
            (`PredictionModel.temperature`), and T_m serves the new-behaviour evidence,
            whose base measure is over the unscaled weights.
    """

    weights: np.ndarray
    mixing: np.ndarray
    inference: str
    temperatures: np.ndarray | None = None


class PredictionModel(NamedTuple):
    """What prediction needs of the fit besides its draws.

    Attributes:
        alpha: the DP/CRP concentration, or None for fits without a DP/CRP prior (no
            new-behaviour option).
        num_demos: N, the number of training demonstrations (the CRP's table counts).
        prior_mean, prior_scale: the Gaussian base measure over each cluster's weights.
        temperature: demonstrator temperature.
        lapse: the epsilon-Boltzmann lapse (`log_likelihood`; 0 for fits without one).
    """

    alpha: float | None
    num_demos: int
    prior_mean: float = 0.0
    prior_scale: float = 1.0
    temperature: float = 1.0
    lapse: float = 0.0


class BehaviourPrediction(NamedTuple):
    """Behaviour probabilities of N new demonstrations (NumPy arrays).

    Attributes:
        responsibilities: `(N, K)` posterior mean over draws of `P(k | demo, a learned
            behaviour)` (rows sum to 1; the field of `predict_clusters`).
        responsibilities_low, responsibilities_high: `(N, K)` the interval's quantiles over
            draws, or None for a point estimate.
        assignments: `(N,)` argmax of `responsibilities`.
        log_likelihood: `(N,)` `log mean_draws p(demo | learned clusters)` (the marginal over
            clusters; for one draw, exactly `predict_clusters`'s).
        cluster_log_likelihood: `(N, K)` `log mean_draws p(demo | weights_k)`.
        new_behaviour_probability: `(N,)` posterior mean of `P(new | demo)`, or None without
            a DP/CRP prior; the learned behaviour k then has probability
            `(1 - new) * responsibilities[:, k]`.
        new_behaviour_low, new_behaviour_high: `(N,)` its interval, or None.
        evidence: the `NewBehaviourEvidence` (NumPy arrays) behind it, or None; its
            `log_evidence`, `ess` and `relative_se` are `(M, N)`, one row per draw, for
            draws that carry their temperatures, else `(N,)`.
        interval: the `(low, high)` quantile levels, or None for a point estimate.
        inference: that of the draws (`"mcmc"`, `"variational"`, `"point"`).
    """

    responsibilities: np.ndarray
    responsibilities_low: np.ndarray | None
    responsibilities_high: np.ndarray | None
    assignments: np.ndarray
    log_likelihood: np.ndarray
    cluster_log_likelihood: np.ndarray
    new_behaviour_probability: np.ndarray | None
    new_behaviour_low: np.ndarray | None
    new_behaviour_high: np.ndarray | None
    evidence: NewBehaviourEvidence | None
    interval: tuple[float, float] | None
    inference: str


def posterior_draws(source, *, max_draws: int = 200) -> PosteriorDraws:
    """The draws of a fit: its posterior when it has one, else its point estimate.

    Args:
        source: an `IRLResult` (its `posterior` DataTree if any, else `weights`/`mixing`),
            a DataTree of the `posterior_tree` layout (e.g. read from `posterior.nc`), or a
            pair `(weights (K, D), mixing (K,))` (a point estimate). A posterior that inferred
            its temperature gives its `scaled_weights` (`weights * T0 / T`), whose policies at
            the fit's fixed temperature T0 are those of each draw.
        max_draws: at most this many draws are kept, evenly spaced over the flattened
            chains (the cost of prediction is linear in it).

    Returns:
        `PosteriorDraws`.

    Raises:
        InputError: a source of another kind, a tree without `posterior/weights`, or
            shapes that do not fit together.
    """
    from .results import IRLResult

    if isinstance(max_draws, bool) or not isinstance(max_draws, int) or max_draws < 1:
        raise InputError(f"max_draws must be an integer >= 1, got {max_draws!r}")
    if isinstance(source, IRLResult):
        if source.posterior is None:
            return _point(source.weights, source.mixing)
        source = source.to_arviz()
    if isinstance(source, tuple) and len(source) == 2:
        return _point(*source)
    try:
        post = source["posterior"]
        # An inferred temperature: the identified weights at the fit's fixed temperature.
        name = "scaled_weights" if "scaled_weights" in post else "weights"
        weights = np.asarray(post[name].values, float)
        mixing = np.asarray(post["mixing"].values, float) if "mixing" in post else None
        if name == "scaled_weights" and "temperature" not in post:
            raise InputError("the posterior has scaled_weights but no temperature (chain, "
                             "draw): a fit that inferred its temperature stores both")
        temperatures = (np.asarray(post["temperature"].values, float)
                        if name == "scaled_weights" else None)
        kind = str(source.attrs.get("inference", post.attrs.get("inference", "mcmc")))
    except (KeyError, TypeError, AttributeError):
        raise InputError("the posterior must be a DataTree with a posterior group holding "
                         "weights (chain, draw, cluster, feature) (see posterior_tree)") from None
    if weights.ndim != 4:
        raise InputError(f"posterior weights must be (chain, draw, cluster, feature), got "
                         f"shape {weights.shape}")
    if mixing is None:  # one reward (bayes)
        mixing = np.ones(weights.shape[:3])
    if mixing.shape != weights.shape[:3]:
        raise InputError(f"posterior mixing must be (chain, draw, cluster) = "
                         f"{weights.shape[:3]}, got {mixing.shape}")
    if temperatures is not None:
        if temperatures.shape != weights.shape[:2]:
            raise InputError(f"posterior temperature must be (chain, draw) = "
                             f"{weights.shape[:2]}, got {temperatures.shape}")
        if not np.all(np.isfinite(temperatures) & (temperatures > 0)):
            raise InputError("posterior temperature must be finite and > 0")
        temperatures = temperatures.reshape(-1)
    weights = weights.reshape((-1,) + weights.shape[2:])
    mixing = mixing.reshape((-1, mixing.shape[-1]))
    if len(weights) > max_draws:
        keep = np.linspace(0, len(weights) - 1, max_draws).round().astype(int)
        weights, mixing = weights[keep], mixing[keep]
        temperatures = None if temperatures is None else temperatures[keep]
    bad = np.argwhere(~np.isfinite(weights))
    if bad.size:
        raise InputError(f"posterior weights must be finite, got {weights[tuple(bad[0])]} at "
                         f"draw {int(bad[0][0])}")
    if np.any(~np.isfinite(mixing)) or np.any(mixing < 0):
        raise InputError("posterior mixing must be finite and non-negative")
    return PosteriorDraws(weights, mixing / mixing.sum(axis=-1, keepdims=True), kind,
                          temperatures)


def _point(weights, mixing) -> PosteriorDraws:
    weights, mixing = np.asarray(weights, float), np.asarray(mixing, float)
    check_mixture(weights, mixing, weights.shape[-1] if weights.ndim == 2 else -1)
    return PosteriorDraws(weights[None], (mixing / mixing.sum())[None], "point")


#: the DP/CRP methods (a new-behaviour option); `em` only when non-parametric
_DP_METHODS = ("em", "svi", "nuts")


def prediction_model(fit: Any, num_demos: int | None = None) -> PredictionModel:
    """The `PredictionModel` of a fit: an `IRLResult` or a `summary.json` dict.

    The concentration is taken for the DP/CRP methods (`em` when non-parametric, `svi`,
    `nuts` with `model="dp"`); the prior, temperature and lapse from the fit's settings where
    it records them, else the defaults the fit used (0, 1, 1, 0). For a fit that inferred
    its temperature, `temperature` is the fixed T0 at which its scaled draws are scored; the
    draws carry their own temperatures (`PosteriorDraws.temperatures`).

    Args:
        fit: `IRLResult` or a summary dict (`load_summary`).
        num_demos: N training demonstrations (default: the rows of its responsibilities).
    """
    from .results import IRLResult

    if isinstance(fit, IRLResult):
        method, extras = fit.method, dict(fit.extras)
        n = np.shape(fit.responsibilities)[0]
    elif isinstance(fit, dict):
        method, extras = fit.get("method"), fit
        resp = fit.get("responsibilities")
        n = len(resp) if isinstance(resp, list) else 0
    else:
        raise InputError(f"fit must be an IRLResult or a summary dict, got "
                         f"{type(fit).__name__}")
    n = int(num_demos if num_demos is not None else n)
    if n < 1:
        raise InputError("the number of training demonstrations is unknown (the fit has no "
                         "responsibilities); pass num_demos")
    alpha = extras.get("alpha")
    dp = (method in _DP_METHODS and extras.get("nonparametric", True)
          and extras.get("model", "dp") == "dp" and alpha is not None)
    values = {}
    for name, default in (("prior_mean", 0.0), ("prior_scale", 1.0), ("temperature", 1.0)):
        value = extras.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(
                value) or (name != "prior_mean" and value <= 0):
            raise InputError(f"the fit's {name} must be a finite number"
                             f"{'' if name == 'prior_mean' else ' > 0'}, got {value!r:.40}")
        values[name] = float(value)
    if dp and (isinstance(alpha, bool) or not isinstance(alpha, int | float)
               or not 0 < alpha < np.inf):
        raise InputError(f"the fit's alpha must be a positive number, got {alpha!r:.40}")
    try:
        lapse = check_lapse(extras.get("lapse", 0.0))
    except InputError as err:
        raise InputError(f"the fit's {err}") from None
    return PredictionModel(float(alpha) if dp else None, n, **values, lapse=lapse)


@functools.partial(jax.jit, static_argnames=("lapse",))
def _draw_log_likelihoods(mdp, features, demos, weights, temperature, lapse=0.0):
    """`(M, N, K)` log-likelihoods of the demonstrations under every draw's clusters."""
    return jax.lax.map(lambda w: cluster_log_likelihoods(
        mdp, features, demos, w, temperature=temperature, lapse=lapse), weights)


def draw_log_likelihoods(mdp: TabularMDP, features: Features, demos: Demonstrations,
                         draws: PosteriorDraws, temperature: float = 1.0,
                         lapse: float = 0.0) -> np.ndarray:
    """`(M, N, K)` float64 `log p(demo_n | weights of draw m, cluster k)` (one jitted program
    per shape and lapse; draws are mapped sequentially, so memory is that of one draw)."""
    dtype = features.values.dtype
    return np.asarray(_draw_log_likelihoods(mdp, features, demos,
                                            jnp.asarray(draws.weights, dtype),
                                            jnp.asarray(temperature, dtype),
                                            lapse=check_lapse(lapse)), float)


def _quantiles(values: np.ndarray, interval) -> tuple[np.ndarray, np.ndarray]:
    low, high = np.quantile(values, interval, axis=0)
    return low, high


def predict_behaviours(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    draws: PosteriorDraws,
    model: PredictionModel,
    *,
    interval: tuple[float, float] = (0.05, 0.95),
    num_importance: int = 256,
    allow_impossible: bool = False,
) -> BehaviourPrediction:
    """Behaviour probabilities of new (possibly partial) demonstrations, with intervals.

    Each draw gives exact responsibilities (clusters summed out with logsumexp); their mean
    over draws is the posterior predictive probability, their quantiles the credible
    interval. With `model.alpha` set, the new-behaviour option enters every draw with CRP
    weight `alpha / (N + alpha)` against `N / (N + alpha) * mixing_k` (module docstring).

    Args:
        key: PRNG key for the importance sampler of the new-behaviour evidence.
        mdp, features: the model the fit was made on.
        demos: N new demonstrations (partial ones: only their counted steps are used).
        draws: `posterior_draws(fit)`.
        model: `prediction_model(fit)`.
        interval: the credible interval's quantile levels (ignored for a point estimate).
        num_importance: importance draws per demonstration for the new-behaviour evidence.
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP.

    Returns:
        `BehaviourPrediction`.

    Raises:
        InputError: demonstrations that do not fit the MDP, draws whose feature count is
            not the MDP's, or a bad interval.
    """
    _check_draws(draws, features)
    interval = _check_interval(interval)
    demos.check_mdp(mdp, allow_impossible=allow_impossible)
    ll = draw_log_likelihoods(mdp, features, demos, draws, model.temperature,
                              model.lapse)  # (M, N, K)
    with np.errstate(divide="ignore"):
        log_mix = np.log(draws.mixing)[:, None, :]  # (M, 1, K)
    joint = log_mix + ll
    marginal = _logsumexp(joint, axis=-1)  # (M, N)
    resp = np.exp(joint - marginal[..., None])
    m = len(draws.weights)
    point = draws.inference == "point"
    out = dict(
        responsibilities=resp.mean(axis=0),
        responsibilities_low=None, responsibilities_high=None,
        log_likelihood=_logsumexp(marginal, axis=0) - np.log(m),
        cluster_log_likelihood=_logsumexp(ll, axis=0) - np.log(m),
        new_behaviour_probability=None, new_behaviour_low=None, new_behaviour_high=None,
        evidence=None, interval=None if point else interval, inference=draws.inference)
    if not point:
        out["responsibilities_low"], out["responsibilities_high"] = _quantiles(resp, interval)
    if model.alpha is not None:
        # Draws that carry their temperatures have a base measure of their own each.
        temperature = model.temperature if draws.temperatures is None else draws.temperatures
        ev = new_behaviour_evidence(key, mdp, features, demos, prior_mean=model.prior_mean,
                                    prior_scale=model.prior_scale, temperature=temperature,
                                    lapse=model.lapse, num_samples=num_importance)
        ev = NewBehaviourEvidence(*(np.asarray(x, float) for x in ev))
        # log odds of new vs learned, per draw: the CRP weights' common 1/(N + alpha) cancels
        log_evidence = ev.log_evidence if ev.log_evidence.ndim == 2 else ev.log_evidence[None]
        log_odds = np.log(model.alpha) + log_evidence - (np.log(model.num_demos) + marginal)
        new = 1.0 / (1.0 + np.exp(-np.clip(log_odds, -700, 700)))  # (M, N)
        out.update(new_behaviour_probability=new.mean(axis=0), evidence=ev)
        if not point:
            out["new_behaviour_low"], out["new_behaviour_high"] = _quantiles(new, interval)
    out["assignments"] = np.argmax(out["responsibilities"], axis=1)
    return BehaviourPrediction(**out)


def _logsumexp(x: np.ndarray, axis: int) -> np.ndarray:
    import scipy.special

    return scipy.special.logsumexp(x, axis=axis)


def _check_draws(draws: PosteriorDraws, features: Features) -> None:
    if not isinstance(draws, PosteriorDraws):
        raise InputError(f"draws must be PosteriorDraws (see posterior_draws), got "
                         f"{type(draws).__name__}")
    if draws.weights.ndim != 3 or draws.weights.shape[-1] != features.num_features:
        raise InputError(f"draws' weights must be (M, K, D={features.num_features}), got "
                         f"shape {draws.weights.shape}")
    if draws.temperatures is not None and np.shape(draws.temperatures) != draws.weights.shape[:1]:
        raise InputError(f"draws' temperatures must be (M={len(draws.weights)},), got shape "
                         f"{np.shape(draws.temperatures)}")


def _check_interval(interval) -> tuple[float, float]:
    try:
        low, high = (float(x) for x in interval)
    except (TypeError, ValueError):
        raise InputError(f"interval must be two quantile levels (low, high), got "
                         f"{interval!r:.40}") from None
    if not 0.0 <= low < high <= 1.0:
        raise InputError(f"interval must satisfy 0 <= low < high <= 1, got {interval!r}")
    return low, high
