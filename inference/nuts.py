"""Full posteriors by NUTS on the NumPyro programs: one reward, finite and DP mixtures.

`fit_nuts` samples `bayesian_irl`, `mixture_irl` or `dp_mixture_irl` (`bcirl.models`) with
NumPyro's NUTS kernel on the bucketed `IRLProblem` (`make_problem`; the padding's factor terms
are zeroed by its mask), in one module-level compiled program per configuration and shape
(`_nuts_sampler.sample`): a second fit of the same shapes and settings compiles nothing.
Mixture draws are relabelled (`relabel.relabel_draws`: Hungarian matching of responsibilities
per chain and per draw) before any summary or diagnostic, and only occupied clusters are
kept. The result's `posterior` is the ArviZ DataTree of `posterior_tree`.

What the data identify: the demonstrator is Boltzmann-rational, `pi(a|s) ∝ exp(Q(s, a) / T)`,
and the soft-Bellman policy is homogeneous, `pi_T(phi w) = pi_1(phi w / T)`, so the data
identify `weights / temperature` only. By default the temperature is fixed (its value sets the
scale of the weights, and the prior scale is relative to it). With `temperature_scale` it is
inferred, `T ~ LogNormal(log temperature, temperature_scale)` shared by the clusters: the
posterior then runs along the ridge `weights = T * u` of the identified `u`, and where on it
(the reward's scale against the demonstrator's noise) is decided by the two priors alone, not
by more data. The identified quantity is reported as `scaled_weights = weights * T0 / T` (T0
the prior median): the weights that give each draw's policies at the fixed temperature T0,
which is what prediction uses. A reward constant over states and actions (or a potential-based
shaping) changes no policy either, so features that sum to a constant (one-hot encodings)
leave the component of the weights along that direction to the prior.
"""

from __future__ import annotations

import sys
import time
import warnings

import jax
import numpy as np
import scipy.special

from bcirl.models import Demonstrations, Features, InputError, TabularMDP

from ._clustering import (
    check_clustering_inputs,
    check_counts,
    check_positive,
    check_start_lapse,
    default_min_mass,
)
from ._nuts_sampler import (
    MODELS,
    NUTSConfig,
    chain_mesh,
    close_progress,
    open_progress,
    sample,
    tree_depth,
)
from .base import as_typed_key, make_problem
from .posterior_tree import posterior_tree
from .relabel import relabel_draws
from .results import IRLResult

__all__ = ["MODELS", "CHAIN_METHODS", "NUTSConfig", "fit_nuts"]

#: how `fit_nuts` runs its chains
CHAIN_METHODS = ("vectorized", "parallel")

#: a fit counts as converged when every kept weight's rank-normalised split r_hat is below
#: this (Vehtari et al. 2021)
RHAT_CONVERGED = 1.01


def _centre(init, config: NUTSConfig, num_features: int) -> dict:
    """The constrained start shared by the chains: `init`'s clusters in the first slots
    (free slots at the prior mean with 1% of the mass shared), or the prior mean."""
    k = config.num_clusters
    weights = np.full((k, num_features), config.prior_mean)
    mixing = np.full(k, 1.0 / k)
    if init is not None:
        if not isinstance(init, IRLResult):
            raise InputError(f"init must be a fitted IRLResult (e.g. from fit_em or fit_svi) or "
                             f"None, got {type(init).__name__}")
        w, pi = np.asarray(init.weights, float), np.asarray(init.mixing, float)
        if w.ndim != 2 or w.shape[1] != num_features:
            raise InputError(f"init has weights of shape {w.shape}, but the features have "
                             f"D={num_features}")
        check_start_lapse(init, config.lapse)
        if len(w) > k:
            what = "one reward (model='bayes')" if config.model == "bayes" else \
                f"max_clusters={k}"
            raise InputError(f"init has {len(w)} clusters, more than {what}")
        free = 0.01 if len(w) < k else 0.0
        weights[:len(w)] = w
        mixing = np.full(k, free / max(k - len(w), 1))
        mixing[:len(w)] = (1.0 - free) * pi / pi.sum()
    dtype = jax.numpy.result_type(float)
    return {"weights": weights.astype(dtype), "mixing": mixing.astype(dtype)}


def _check_sampler(num_chains, num_warmup, num_samples, chain_method, target_accept_prob,
                   max_tree_depth, init_spread):
    check_counts(num_chains=num_chains, num_samples=num_samples, max_tree_depth=max_tree_depth)
    check_counts(minimum=0, num_warmup=num_warmup)
    if chain_method not in CHAIN_METHODS:
        raise InputError(f"chain_method must be one of {CHAIN_METHODS} ('vectorized': chains "
                         f"side by side under vmap on one device; 'parallel': split across "
                         f"the devices), got {chain_method!r}")
    if not 0.0 < float(target_accept_prob) < 1.0:
        raise InputError(f"target_accept_prob must lie in (0, 1), got {target_accept_prob!r}")
    if init_spread is not None:
        check_positive("init_spread", init_spread)


def _diagnostics(weights: np.ndarray) -> tuple[float, float]:
    """`(max r_hat, min bulk ESS)` over the entries of `(C, S, ...)` draws."""

    import arviz

    flat = weights.reshape(weights.shape[:2] + (-1,))
    with warnings.catch_warnings():  # constant entries (e.g. one cluster's mixing) are NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        rhat = np.asarray(arviz.rhat(flat))
        ess = np.asarray(arviz.ess(flat))
        # All NaN (r_hat of one chain): NaN, without numpy's all-NaN warning.
        return float(np.nanmax(rhat)), float(np.nanmin(ess))


def fit_nuts(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    model: str = "dp",
    num_chains: int = 4,
    num_warmup: int = 500,
    num_samples: int = 500,
    max_clusters: int = 10,
    alpha: float = 1.0,
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    temperature_scale: float | None = None,
    lapse: float = 0.0,
    chain_method: str = "vectorized",
    init: IRLResult | None = None,
    init_spread: float | None = None,
    target_accept_prob: float = 0.8,
    max_tree_depth: int = 10,
    likelihood_scale: float = 1.0,
    relabel_by: str = "responsibilities",
    min_mass: float | None = None,
    progress_bar: bool | None = None,
    allow_impossible: bool = False,
) -> IRLResult:
    """Sample the posterior over reward weights (and mixing) by NUTS.

    Args:
        key: PRNG key; the fit is a deterministic function of it.
        mdp, features, demos: the problem (validated).
        model: `"bayes"` (one reward, `bayesian_irl`), `"mixture"` (`max_clusters` clusters,
            `mixing ~ Dirichlet(alpha)`) or `"dp"` (truncated stick-breaking, `max_clusters`
            slots, concentration `alpha`).
        num_chains, num_warmup, num_samples: C chains side by side (`vmap`), warmup
            (step size and diagonal mass adaptation) and kept draws per chain.
        max_clusters, alpha: mixtures only (capped at N, with a warning).
        prior_mean, prior_scale: the Gaussian prior (base measure) over each cluster's
            weights.
        temperature: demonstrator temperature (fixed), or with `temperature_scale` the
            prior median of the inferred one (see the module docstring).
        temperature_scale: None (default): the temperature is fixed. A positive number: it
            is inferred, `temperature ~ LogNormal(log temperature, temperature_scale)`; the
            result's `weights` are then the posterior mean of `scaled_weights`, and the
            posterior holds `weights`, `temperature` and `scaled_weights` draws.
        lapse: the epsilon-Boltzmann lapse of the likelihood (`fit_em`; fixed); an `init`
            must have been fitted with the same lapse.
        chain_method: `"vectorized"` (the chains side by side under `vmap` on one device)
            or `"parallel"` (split evenly over as many of `jax.devices()` as divide
            `num_chains`, each device running its share vectorized; with one such device it
            warns and runs vectorized, where NumPyro would fall back to sequential
            chains). The keys and starts do not depend on it, so the draws agree up to
            rounding (to 1e-6 without warmup; NUTS
            trajectories amplify rounding, so after a long warmup the draws differ while
            following the same distribution). `extras["chain_devices"]` says how many
            devices ran.
        init: a fitted `IRLResult` (e.g. `fit_em`, `fit_svi`, `fit_maxent` for one reward)
            whose clusters start the chains (free slots at the prior mean); None: the prior
            mean.
        init_spread: half-width of the per-chain uniform jitter of the start in the
            unconstrained space (default 0.1 from `init`, 2 from the prior mean, as NumPyro's
            `init_to_uniform`).
        target_accept_prob, max_tree_depth: NUTS settings.
        likelihood_scale: samples `p(demos | w)^s p(w)` (a power posterior); 1, the
            default, is the posterior. Below 1 it tempers an over-confident likelihood;
            the calibration test uses 2 as a deliberately miscalibrated posterior.
        relabel_by: mixtures: match draws by `"responsibilities"` or `"weights"`.
        min_mass: a mixture cluster is kept when its posterior mean mass reaches this many
            demonstrations (default 5% of N, at least 1).
        progress_bar: tqdm bar (default: when stderr is a terminal).
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP.

    Returns:
        `IRLResult` (method `"nuts"`, or `"bayes"` for one reward) with the kept clusters in
        decreasing mass: `weights (K', D)` and `mixing (K',)` posterior means (the mixing
        renormalised over the kept clusters), `responsibilities (N, K')` posterior mean of the
        exact responsibilities, `per_demo_log_likelihood (N,)` the log pointwise predictive
        density `log mean_draws p(demo_n | draw)`, `history` the mean over chains of each
        draw's total log-likelihood, `converged` = every kept weight (the scaled weights when
        the temperature is inferred, and the temperature itself) has r_hat < 1.01;
        `posterior` the ArviZ DataTree (`posterior_tree`, `inference="mcmc"`); `extras` holds
        the settings, `divergences`, `warmup_divergences`, `r_hat_max`, `ess_bulk_min` (after
        relabelling; of the scaled weights when the temperature is inferred, with
        `raw_r_hat_max`, `raw_ess_bulk_min`, `temperature_mean`, `temperature_sd`,
        `temperature_r_hat`, `temperature_ess_bulk`), `sampling_s` (the sampler's own time,
        compilation included, within `runtime_s`, which adds the checks, relabelling and
        diagnostics) and, for mixtures, `relabel` (`kept_labels` of the kept clusters in the
        reference labelling, `dropped_slots`, `dropped_mass`, `permuted_draws` per chain,
        `iterations`, `r_hat_max_before`, `ess_bulk_min_before`). The per-draw slot of each
        kept cluster is `posterior["sample_stats"]["slot"]`.

    Raises:
        InputError: an unknown model or chain method, bad counts or hyperparameters, an init
            that does not fit, or demonstrations that do not fit the MDP.
    """
    start_time = time.perf_counter()
    if model not in MODELS:
        raise InputError(f"model must be one of {MODELS}, got {model!r}")
    if model == "bayes":
        k = 1
        check_clustering_inputs(mdp, features, demos, max_clusters=1, prior_scale=prior_scale,
                                temperature=temperature, lapse=lapse,
                                allow_impossible=allow_impossible)
    else:
        k = check_clustering_inputs(mdp, features, demos, max_clusters=max_clusters,
                                    alpha=alpha, prior_scale=prior_scale,
                                    temperature=temperature, lapse=lapse,
                                    allow_impossible=allow_impossible)
    _check_sampler(num_chains, num_warmup, num_samples, chain_method, target_accept_prob,
                   max_tree_depth, init_spread)
    if temperature_scale is not None:
        temperature_scale = check_positive("temperature_scale", temperature_scale)
    threshold = default_min_mass(demos.num_demos, min_mass)
    if progress_bar is None:
        progress_bar = sys.stderr.isatty()
    config = NUTSConfig(model=model, num_clusters=k, alpha=float(alpha),
                        prior_mean=float(prior_mean), prior_scale=float(prior_scale),
                        temperature=float(temperature), num_chains=int(num_chains),
                        num_warmup=int(num_warmup), num_samples=int(num_samples),
                        target_accept_prob=float(target_accept_prob),
                        max_tree_depth=int(max_tree_depth), progress=bool(progress_bar),
                        likelihood_scale=check_positive("likelihood_scale", likelihood_scale),
                        lapse=float(lapse), temperature_scale=temperature_scale)
    centre = _centre(init, config, features.num_features)
    spread = float(init_spread) if init_spread is not None else (2.0 if init is None else 0.1)
    problem = make_problem(mdp, features, demos, allow_impossible=allow_impossible)
    mesh = None
    if chain_method == "parallel":
        mesh = chain_mesh(config.num_chains)
        if 1 < mesh.size < len(jax.devices()):
            warnings.warn(f"chain_method='parallel': {config.num_chains} chains split evenly "
                          f"over {mesh.size} of the {len(jax.devices())} devices",
                          stacklevel=2)
        if mesh.size == 1:
            warnings.warn(f"chain_method='parallel': the {config.num_chains} chains cannot be "
                          f"split evenly over more than one of the {len(jax.devices())} "
                          f"device(s); the chains run vectorized on one", stacklevel=2)
            mesh = None
    token = open_progress(config) if config.progress else -1
    sampling_start = time.perf_counter()
    try:
        draws = jax.tree.map(np.asarray, sample(as_typed_key(key), centre, np.float32(spread),
                                                problem, np.int32(token), config=config,
                                                mesh=mesh))
    finally:
        close_progress(token)
    sampling_s = time.perf_counter() - sampling_start
    n = demos.num_demos
    resp = draws.responsibilities[:, :, :n]
    pointwise = draws.log_likelihood[:, :, :n].astype(float)
    weights, mixing = draws.weights.astype(float), np.exp(draws.log_mixing.astype(float))
    stats = {"diverging": draws.diverging, "energy": draws.energy, "lp": draws.lp,
             "n_steps": draws.n_steps, "tree_depth": tree_depth(draws.n_steps),
             "step_size": draws.step_size, "acceptance_rate": draws.acceptance_rate}
    extras = {"model": model, "num_chains": config.num_chains,
              "num_warmup": config.num_warmup, "num_samples": config.num_samples,
              "chain_method": chain_method,
              "chain_devices": 1 if mesh is None else int(mesh.size),
              "sampling_s": sampling_s,
              "prior_mean": config.prior_mean,
              "prior_scale": config.prior_scale, "temperature": config.temperature,
              "temperature_scale": config.temperature_scale,
              "lapse": config.lapse,
              "likelihood_scale": config.likelihood_scale,
              "init": None if init is None else init.method, "init_spread": spread,
              "divergences": int(draws.diverging.sum()),
              "warmup_divergences": int(draws.warmup_divergences.sum()),
              "step_size": draws.step_size[:, -1].astype(float).tolist()}
    stats_dims = {}
    # With an inferred temperature the draws' weights w = T u are identified only through
    # u = w / T: relabel, diagnose and summarise the scaled weights u T0 (the raw ones are
    # recovered exactly, T being one number per draw).
    scale = 1.0
    if temperature_scale is not None:
        t = draws.temperature.astype(float)
        scale = (config.temperature / t)[..., None, None]
    scaled = weights * scale
    if model != "bayes":
        before = _diagnostics(scaled)
        out = relabel_draws(scaled, mixing, resp, by=relabel_by, min_mass=threshold)
        scaled, mixing, resp = out.weights, out.mixing, out.responsibilities
        stats["slot"] = out.slots
        stats_dims["slot"] = ["cluster"]
        extras.update(max_clusters=k, alpha=config.alpha, min_mass=threshold, relabel={
            "by": relabel_by, "iterations": out.iterations, "converged": out.converged,
            "permuted_draws": out.num_permuted.astype(int).tolist(),
            "kept_labels": out.kept.astype(int).tolist(), "kept_mass": out.mass.tolist(),
            "dropped_slots": k - len(out.mass),
            "dropped_mass": out.dropped_mass, "r_hat_max_before": before[0],
            "ess_bulk_min_before": before[1]})
    r_hat, ess = _diagnostics(scaled)
    extras.update(r_hat_max=r_hat, ess_bulk_min=ess)
    mean_resp = resp.mean(axis=(0, 1))
    order = np.argsort(-mean_resp.sum(axis=0), kind="stable")
    scaled, mixing, resp = scaled[:, :, order], mixing[:, :, order], resp[..., order]
    if "slot" in stats:
        stats["slot"] = stats["slot"][..., order]
    weights = scaled / scale
    inferred = {}
    if temperature_scale is not None:
        inferred = {"temperature": t, "scaled_weights": scaled}
        t_rhat, t_ess = _diagnostics(t[..., None])
        raw_rhat, raw_ess = _diagnostics(weights)
        extras.update(temperature_mean=float(t.mean()), temperature_sd=float(t.std()),
                      temperature_r_hat=t_rhat, temperature_ess_bulk=t_ess,
                      raw_r_hat_max=raw_rhat, raw_ess_bulk_min=raw_ess)
        r_hat = max(r_hat, t_rhat)
    method = "bayes" if model == "bayes" else "nuts"
    tree = posterior_tree(
        weights=weights, log_likelihood=pointwise, feature_names=features.names, demos=demos,
        inference="mcmc", mixing=None if model == "bayes" else mixing, sample_stats=stats,
        sample_stats_dims=stats_dims, more_posterior=inferred,
        attrs={"method": method, "model": model, "lapse": config.lapse,
               "temperature": config.temperature})
    draws_total = pointwise.shape[0] * pointwise.shape[1]
    lppd = scipy.special.logsumexp(pointwise.reshape(draws_total, n), axis=0) \
        - np.log(draws_total)
    return IRLResult.from_clusters(
        method, features.names, scaled.mean(axis=(0, 1)), mixing.mean(axis=(0, 1)),
        mean_resp[:, order], lppd, history=pointwise.sum(axis=-1).mean(axis=0),
        converged=bool(r_hat < RHAT_CONVERGED), runtime_s=time.perf_counter() - start_time,
        extras=extras, posterior=tree)
