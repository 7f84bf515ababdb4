"""What a demonstrator does next, from a posterior: next action, occupancy, return, replicas.

A partial demonstration ("prefix") is a row of `Demonstrations` whose counted steps are what
was seen so far; the query is its last counted step: the state `states[n, L - 1]` at time step
`L - 1` (`L = lengths[n]`), whose recorded action, if any, is not used (it is what is
predicted). Explicit `query_states` / `query_steps` override that, and then every counted step
is evidence. For every draw of the posterior (`prediction.PosteriorDraws`) the steps before the
query give exact cluster responsibilities over the learned behaviours, and each cluster's
soft-optimal policy (`soft_value_iteration` at the draw's weights, mixed with the uniform one
by the fit's `lapse`) gives the prediction; the draw's prediction is their
responsibility-weighted mixture, and the posterior mean and quantiles over draws are the
estimate and its credible interval. The new-behaviour option of a DP fit is not mixed in here
(its policy is unknown without a posterior over a fresh reward); read its probability from
`predict_behaviours` to judge whether these predictions apply.

`posterior_predictive_demonstrations` rolls replicas of a demonstration set out of
posterior draws (`sample_demonstrations`), for posterior-predictive checks.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import (
    Demonstrations,
    Features,
    InputError,
    TabularMDP,
    sample_demonstrations,
    soft_value_iteration,
)
from bcirl.models._arguments import check_lapse, check_temperature
from bcirl.models.soft_bellman import lapsed_policy_table

from .prediction import (
    PosteriorDraws,
    _check_draws,
    _check_interval,
    _quantiles,
    draw_log_likelihoods,
)

__all__ = [
    "ActionPrediction",
    "OccupancyPrediction",
    "PredictiveDemonstrations",
    "predict_next_action",
    "predict_occupancy",
    "posterior_predictive_demonstrations",
]


class ActionPrediction(NamedTuple):
    """Next-action distribution of N prefixes.

    Attributes:
        probabilities: `(N, A)` posterior mean of `P(a | prefix)`.
        low, high: `(N, A)` interval quantiles over draws (None for a point estimate).
        draws: `(M, N, A)` the per-draw predictions.
    """

    probabilities: np.ndarray
    low: np.ndarray | None
    high: np.ndarray | None
    draws: np.ndarray


class OccupancyPrediction(NamedTuple):
    """Expected future of N prefixes over H steps from their query states.

    Attributes:
        occupancy: `(N, S)` posterior mean expected visits of each state in the H steps
            (the query step included); sums to at most H (less when the horizon or a
            terminal state ends the episode first).
        occupancy_low, occupancy_high: `(N, S)` interval quantiles (None for a point estimate).
        expected_return: `(N,)` posterior mean expected reward over those H steps, each
            cluster scored by its own reward.
        return_low, return_high: `(N,)` interval quantiles (or None).
        occupancy_draws: `(M, N, S)`; return_draws: `(M, N)`.
    """

    occupancy: np.ndarray
    occupancy_low: np.ndarray | None
    occupancy_high: np.ndarray | None
    expected_return: np.ndarray
    return_low: np.ndarray | None
    return_high: np.ndarray | None
    occupancy_draws: np.ndarray
    return_draws: np.ndarray


class PredictiveDemonstrations(NamedTuple):
    """Replicas of a demonstration set drawn from the posterior predictive.

    Attributes:
        demos: `Demonstrations` of `R * num_demos` trajectories, replica by replica.
        replica: `(R * num_demos,)` the replica (0..R-1) of each.
        draw: `(R,)` the posterior draw of each replica.
        cluster: `(R * num_demos,)` the cluster each trajectory was drawn from.
    """

    demos: Demonstrations
    replica: np.ndarray
    draw: np.ndarray
    cluster: np.ndarray


def _queries(mdp: TabularMDP, demos: Demonstrations, query_states, query_steps):
    """`(states, steps, evidence)`: the queries and the demonstrations whose counted steps
    are evidence for the responsibilities (None: no evidence for a row of length 1)."""
    lengths = np.asarray(demos.lengths)
    n = demos.num_demos
    evidence = demos
    if query_states is None and query_steps is None:
        query_states = np.asarray(demos.states)[np.arange(n), lengths - 1]
        query_steps = lengths - 1
        # the last step is the query, not evidence; a row of length 1 keeps one step here
        # and its log-likelihood is zeroed by `_prefix_responsibilities`
        evidence = Demonstrations(demos.states, demos.actions, np.maximum(lengths - 1, 1))
    elif query_states is None or query_steps is None:
        raise InputError("give both query_states and query_steps, or neither (the default "
                         "query is each prefix's last counted step)")
    query_states, query_steps = np.asarray(query_states), np.asarray(query_steps)
    for name, values, high in (("query_states", query_states, mdp.num_states),
                               ("query_steps", query_steps, mdp.horizon or np.inf)):
        if values.shape != (n,) or not np.issubdtype(values.dtype, np.integer):
            raise InputError(f"{name} must be {n} integers (one per prefix), got "
                             f"{values.dtype} of shape {values.shape}")
        bad = np.flatnonzero((values < 0) | (values >= high))
        if bad.size:
            what = "a state index" if name == "query_states" else \
                f"a step before the horizon {mdp.horizon}"
            raise InputError(f"{name}[{int(bad[0])}] = {int(values[bad[0]])} must be {what}")
    no_evidence = (lengths == 1) if evidence is not demos else np.zeros(n, bool)
    return (jnp.asarray(query_states, jnp.int32), jnp.asarray(query_steps, jnp.int32),
            evidence, no_evidence)


def _prefix_responsibilities(mdp, features, demos, draws, temperature, allow_impossible,
                             no_evidence, lapse):
    demos.check_mdp(mdp, allow_impossible=allow_impossible)
    ll = draw_log_likelihoods(mdp, features, demos, draws, temperature, lapse)  # (M, N, K)
    ll[:, no_evidence] = 0.0  # a one-step prefix: the mixing alone
    with np.errstate(divide="ignore"):
        joint = np.log(draws.mixing)[:, None, :] + ll
    joint -= joint.max(axis=-1, keepdims=True)
    resp = np.exp(joint)
    return resp / resp.sum(axis=-1, keepdims=True)


def _policies(mdp, features, weights, temperature, lapse):
    """The demonstrator's log-policies `(T, S, A)`, lapses included (a stationary `(S, A)`
    policy becomes `(1, S, A)`)."""
    lp = soft_value_iteration(mdp, features.reward(weights), temperature=temperature).log_policy
    lp = lapsed_policy_table(mdp, lp, lapse)
    return lp if lp.ndim == 3 else lp[None]


@partial(jax.jit, static_argnames=("lapse",))
def _next_actions(mdp, features, weights, resp, states, steps, temperature, lapse=0.0):
    """`(M, N, A)`: per draw, the responsibility-mixed policy at each query."""
    def one_draw(args):
        w, r = args  # (K, D), (N, K)
        lp = jax.vmap(lambda wk: _policies(mdp, features, wk, temperature, lapse))(w)
        t = jnp.minimum(steps, lp.shape[1] - 1)
        probs = jnp.exp(lp[:, t, states])  # (K, N, A)
        return jnp.einsum("nk,kna->na", r, probs)

    return jax.lax.map(one_draw, (weights, resp))


def _check_common(draws, features, interval, temperature, lapse):
    _check_draws(draws, features)
    check_temperature(temperature)
    check_lapse(lapse)
    return _check_interval(interval)


def predict_next_action(
    mdp: TabularMDP,
    features: Features,
    prefixes: Demonstrations,
    draws: PosteriorDraws,
    *,
    temperature: float = 1.0,
    lapse: float = 0.0,
    query_states=None,
    query_steps=None,
    interval: tuple[float, float] = (0.05, 0.95),
    allow_impossible: bool = False,
) -> ActionPrediction:
    """The distribution of the next action after each prefix (module docstring).

    Args:
        mdp, features: the model of the fit.
        prefixes: N partial demonstrations (their counted steps set the responsibilities).
        draws: `posterior_draws(fit)`.
        temperature: demonstrator temperature of the fit.
        lapse: the fit's epsilon-Boltzmann lapse (`log_likelihood`): it enters the
            responsibilities and the predicted policy `(1 - lapse) pi + lapse / A`.
        query_states, query_steps: `(N,)` the state and time step whose action is
            predicted (default: each prefix's last counted step; see the module docstring).
        interval: quantile levels of the credible interval.
        allow_impossible: accept prefixes with moves of probability 0 under the MDP.

    Returns:
        `ActionPrediction`.

    Raises:
        InputError: a query out of range (a step at or past the horizon), draws that do
            not fit the features, or a bad interval.
    """
    interval = _check_common(draws, features, interval, temperature, lapse)
    states, steps, evidence, no_evidence = _queries(mdp, prefixes, query_states,
                                                    query_steps)
    resp = _prefix_responsibilities(mdp, features, evidence, draws, temperature,
                                    allow_impossible, no_evidence, lapse)
    dtype = features.values.dtype
    per_draw = np.asarray(_next_actions(mdp, features, jnp.asarray(draws.weights, dtype),
                                        jnp.asarray(resp, dtype), states, steps,
                                        jnp.asarray(temperature, dtype),
                                        lapse=float(lapse)), float)
    low = high = None
    if draws.inference != "point":
        low, high = _quantiles(per_draw, interval)
    return ActionPrediction(per_draw.mean(axis=0), low, high, per_draw)


@partial(jax.jit, static_argnames=("num_steps", "lapse"))
def _futures(mdp, features, weights, resp, states, steps, temperature, *, num_steps: int,
             lapse: float = 0.0):
    """`(M, N, S)` occupancy and `(M, N)` return of H steps from each query, per draw."""
    n = states.shape[0]
    start = jax.nn.one_hot(states, mdp.num_states, dtype=weights.dtype)  # (N, S)

    def one_cluster(w):
        reward = features.reward(w)  # (S, A)
        lp = _policies(mdp, features, w, temperature, lapse)
        horizon = mdp.horizon

        def step(d, h):  # d: (N, S) state distribution at query step + h
            t = steps + h
            live = jnp.ones(n, bool) if horizon is None else t < horizon
            d = jnp.where(live[:, None], d, 0.0)
            pi = jnp.exp(lp[jnp.minimum(t, lp.shape[0] - 1)])  # (N, S, A)
            sa = d[..., None] * pi
            gain = jnp.einsum("nsa,sa->n", sa, reward)
            flow = jnp.where(mdp.terminal[None, :, None], 0.0, sa)  # terminal mass leaves
            nxt = jnp.zeros_like(d).at[:, mdp.next_states].add(
                flow[..., None] * mdp.next_probs)
            return nxt, (d, gain)

        _, (ds, gains) = jax.lax.scan(step, start, jnp.arange(num_steps))
        return ds.sum(axis=0), gains.sum(axis=0)  # (N, S), (N,)

    def one_draw(args):
        w, r = args
        occ, ret = jax.vmap(one_cluster)(w)  # (K, N, S), (K, N)
        return jnp.einsum("nk,kns->ns", r, occ), jnp.einsum("nk,kn->n", r, ret)

    return jax.lax.map(one_draw, (weights, resp))


def predict_occupancy(
    mdp: TabularMDP,
    features: Features,
    prefixes: Demonstrations,
    draws: PosteriorDraws,
    num_steps: int,
    *,
    temperature: float = 1.0,
    lapse: float = 0.0,
    query_states=None,
    query_steps=None,
    interval: tuple[float, float] = (0.05, 0.95),
    allow_impossible: bool = False,
) -> OccupancyPrediction:
    """Expected state occupancy and return over the next `num_steps` (H) steps.

    From the query state at the query step (as `predict_next_action`), each cluster's
    soft-optimal policy is rolled forward in expectation (no sampling) for H steps or until
    the horizon; the draw's prediction mixes the clusters by the prefix's
    responsibilities.

    Args:
        num_steps: H (static: one compiled program per H).
        the rest: as `predict_next_action`.

    Returns:
        `OccupancyPrediction`.

    Raises:
        InputError: as `predict_next_action`, or H not a positive integer.
    """
    interval = _check_common(draws, features, interval, temperature, lapse)
    if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1:
        raise InputError(f"num_steps must be an integer >= 1, got {num_steps!r}")
    states, steps, evidence, no_evidence = _queries(mdp, prefixes, query_states,
                                                    query_steps)
    resp = _prefix_responsibilities(mdp, features, evidence, draws, temperature,
                                    allow_impossible, no_evidence, lapse)
    dtype = features.values.dtype
    occ, ret = (np.asarray(x, float) for x in _futures(
        mdp, features, jnp.asarray(draws.weights, dtype), jnp.asarray(resp, dtype), states,
        steps, jnp.asarray(temperature, dtype), num_steps=num_steps, lapse=float(lapse)))
    bounds = [None] * 4
    if draws.inference != "point":
        bounds = [*_quantiles(occ, interval), *_quantiles(ret, interval)]
    return OccupancyPrediction(occ.mean(axis=0), bounds[0], bounds[1], ret.mean(axis=0),
                               bounds[2], bounds[3], occ, ret)


def posterior_predictive_demonstrations(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    draws: PosteriorDraws,
    num_demos: int,
    *,
    num_replicas: int = 10,
    length: int | None = None,
    temperature: float = 1.0,
    lapse: float = 0.0,
) -> PredictiveDemonstrations:
    """Replica demonstration sets from the posterior predictive.

    Replica r picks a posterior draw uniformly, draws each trajectory's cluster from that
    draw's mixing, and rolls it out from `mdp.initial` with the cluster's soft-optimal
    policy (`sample_demonstrations`). Comparing a statistic of the observed demonstrations
    (e.g. feature counts) with its spread over replicas is a posterior-predictive check.

    Args:
        key: PRNG key (the result is a deterministic function of it).
        mdp, features: the model of the fit.
        draws: `posterior_draws(fit)`.
        num_demos: trajectories per replica (e.g. the observed N).
        num_replicas: R.
        length: steps per trajectory (default the horizon; required when discounted).
        temperature: demonstrator temperature of the fit.
        lapse: the fit's epsilon-Boltzmann lapse: each step is a uniformly random action
            with this probability.

    Returns:
        `PredictiveDemonstrations`.

    Raises:
        InputError: bad counts, or draws that do not fit the features.
    """
    _check_draws(draws, features)
    lapse = check_lapse(lapse)
    for name, value in (("num_demos", num_demos), ("num_replicas", num_replicas)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{name} must be an integer >= 1, got {value!r}")
    key_draw, key_cluster, key_roll = jax.random.split(key, 3)
    m, k = draws.mixing.shape
    chosen = np.asarray(jax.random.randint(key_draw, (num_replicas,), 0, m))
    clusters = np.asarray(jax.random.categorical(
        key_cluster, jnp.log(jnp.asarray(draws.mixing[chosen]))[:, None, :],
        shape=(num_replicas, num_demos)))
    dtype = features.values.dtype
    parts = []
    # One rollout batch per (replica, cluster) in use: R * K calls of one compiled sampler,
    # each vectorised over the replica's demonstrations.
    for r, draw in enumerate(chosen):
        batch = None
        for c in np.unique(clusters[r]):
            lp = soft_value_iteration(mdp, features.reward(jnp.asarray(
                draws.weights[draw, c], dtype)), temperature=temperature).log_policy
            lp = lapsed_policy_table(mdp, lp, lapse)
            sampled = sample_demonstrations(jax.random.fold_in(key_roll, r * k + int(c)),
                                            mdp, lp, num_demos, length)
            rows = (clusters[r] == c)[:, None]
            if batch is None:
                batch = [np.asarray(sampled.states), np.asarray(sampled.actions),
                         np.asarray(sampled.lengths)]
            batch[0] = np.where(rows, sampled.states, batch[0])
            batch[1] = np.where(rows, sampled.actions, batch[1])
            batch[2] = np.where(rows[:, 0], sampled.lengths, batch[2])
        parts.append(Demonstrations(*batch))
    return PredictiveDemonstrations(Demonstrations.concatenate(parts),
                                    np.repeat(np.arange(num_replicas), num_demos),
                                    chosen.astype(int), clusters.reshape(-1).astype(int))
