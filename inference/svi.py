"""Behaviour clustering by stochastic variational inference on `dp_mixture_irl`.

Two phases, both NumPyro `SVI` on the same program (`bcirl.models.dp_mixture_irl`):

1. MAP (`AutoDelta`) with deterministic annealing of the likelihood: the factor is scaled by
   `beta` rising geometrically from `anneal_start` to 1 over the first `anneal_fraction` of
   the steps. At small beta the prior dominates and all truncation slots sit together near
   the base measure's mean; as beta grows they split where the data demand it (Rose 1998;
   Ueda & Nakano 1998), so the fit does not lock into the first partition it sees. Several
   restarts (different symmetry-breaking jitter) run in parallel with `vmap`; the one with
   the best final objective wins.
2. With `guide="normal"`, `AutoNormal` (mean-field Gaussian in the unconstrained space),
   started at the MAP, refines an approximate posterior at beta = 1.

The MAP phase can instead start at a fitted clustering (an `IRLResult`, e.g. from `fit_em`),
unannealed; with several starts each runs both phases and the highest AutoNormal ELBO wins.
`bcirl fit --method svi` (the `METHODS` registry) starts from both the annealed start and an EM
fit; `fit_svi` itself never runs EM (pass its result). Annealing is a
greedy divisive search and the MAP objective has no Occam factor: on the block gridworld of
tests/test_svi.py (horizon 60) the annealed start ends in a wrong partition on seed 1 (ARI
0.63; its MAP objective beats the true partition's by 3.5 nats thanks to a one-demonstration
cluster) and with four clusters on seed 0, while the ELBO, which does pay for each cluster's
posterior precision, prefers the EM start by about 25 nats in both cases.

Both use optax Adam with an exponential learning-rate decay. The learned number of clusters is
the number of clusters whose expected mass (the posterior expectation of the summed
responsibilities, over guide draws for `AutoNormal`) reaches `min_mass` demonstrations.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    log_stick_breaking,
)

from ._clustering import (
    check_clustering_inputs,
    check_counts,
    check_positive,
    check_start_lapse,
    default_min_mass,
    keep_clusters,
    kept_slots,
)
from ._svi_phases import (
    SVISettings,
    annealed_starts,
    annealing_schedule,
    expected_responsibilities,
    map_phase,
    starts_from_clusters,
    vi_phase,
)
from .posterior_tree import posterior_tree
from .results import IRLResult

__all__ = ["SVISettings", "annealing_schedule", "expected_responsibilities", "fit_svi"]


def _check_settings(guide, num_steps, vi_steps, restarts, learning_rate, vi_learning_rate,
                    anneal_fraction, anneal_start):
    if guide not in ("normal", "delta"):
        raise InputError(f"guide must be 'normal' (AutoNormal) or 'delta' (AutoDelta, MAP), "
                         f"got {guide!r}")
    check_counts(num_steps=num_steps, restarts=restarts)
    check_counts(minimum=0, vi_steps=vi_steps)
    check_positive("learning_rate", learning_rate)
    check_positive("vi_learning_rate", vi_learning_rate)
    if not 0.0 <= anneal_fraction <= 1.0:
        raise InputError(f"anneal_fraction must lie in [0, 1], got {anneal_fraction}")
    if not 0.0 < anneal_start <= 1.0:
        raise InputError(f"anneal_start must lie in (0, 1], got {anneal_start}")


def _check_inits(init, features, guide, vi_steps, lapse: float = 0.0) -> list:
    inits = [init] if isinstance(init, (str, IRLResult)) else list(init)
    if not inits:
        raise InputError("init must name at least one start")
    for spec in inits:
        if isinstance(spec, str):
            if spec != "anneal":
                raise InputError(f"init must be 'anneal', a fitted IRLResult (e.g. from fit_em) "
                                 f"or a sequence of them, got {spec!r}")
        elif not isinstance(spec, IRLResult):
            raise InputError(f"init must be 'anneal', a fitted IRLResult (e.g. from fit_em) or "
                             f"a sequence of them, got {type(spec).__name__}")
        elif np.ndim(spec.weights) != 2 or np.shape(spec.weights)[1] != features.num_features:
            raise InputError(f"init has weights of shape {np.shape(spec.weights)}, but the "
                             f"features have D={features.num_features}")
        else:
            check_start_lapse(spec, lapse)
    if len(inits) > 1 and (guide != "normal" or int(vi_steps) == 0):
        raise InputError("several inits are ranked by their AutoNormal ELBO: they need "
                         "guide='normal' and vi_steps > 0")
    return inits


def _run_candidate(k_map, k_vi, spec, mdp, features, demos, settings: SVISettings, *, guide,
                   restarts, progress):
    """The MAP phase from one start, then (AutoNormal) the VI phase.

    Returns a dict: `init` (its name), `point` (the medians), `resp (N, K)` expected
    responsibilities, `history`, `posterior` (or None), `restart_losses` and `score`, the
    mean ELBO over the last tenth of the VI steps (the MAP objective without a VI phase).
    """
    name = spec if isinstance(spec, str) else spec.method
    if name == "anneal":
        keys = jax.random.split(k_map, restarts)
        starts = annealed_starts(keys, features.num_features, settings)
    else:
        keys = k_map[None]
        starts = jax.tree.map(lambda x: x[None],
                              starts_from_clusters(spec.weights, spec.mixing, settings))
    map_params, map_losses = map_phase(keys, starts, mdp, features, demos, settings,
                                        anneal=name == "anneal")
    final = np.asarray(map_losses[:, -1])
    best = int(np.argmin(np.where(np.isfinite(final), final, np.inf)))
    point = {site: value[best] for site, value in map_params.items()}
    history = -np.asarray(map_losses[best])
    score = float(history[-1])
    if progress:
        print(f"svi ({name}): MAP phase done, objective {score:.1f}", file=sys.stderr)
    posterior = None
    if guide == "normal" and settings.vi_steps > 0:
        point, vi_losses, resp, draw_w, draw_mix, pointwise, log_p, log_q, *_ = vi_phase(
            k_vi, point, mdp, features, demos, settings)
        elbo = -np.asarray(vi_losses)
        history = np.concatenate([history, elbo])
        # One-particle ELBO estimates are noisy: rank starts by a mean over the last steps.
        score = float(np.mean(elbo[-max(1, settings.vi_steps // 10):]))
        # Guide draws with a chain axis of one; `fit_svi` keeps the reported clusters.
        posterior = {"weights": np.asarray(draw_w)[None], "mixing": np.asarray(draw_mix)[None],
                     "log_likelihood": np.asarray(pointwise)[None],
                     "lp": np.asarray(log_p)[None], "log_q": np.asarray(log_q)[None]}
        if progress:
            print(f"svi ({name}): AutoNormal phase done, ELBO {score:.1f}", file=sys.stderr)
    else:
        ll = cluster_log_likelihoods(mdp, features, demos, point["weights"],
                                     temperature=settings.temperature, lapse=settings.lapse)
        resp = cluster_responsibilities(log_stick_breaking(point.get("beta", jnp.zeros(0))),
                                        ll)
    return {"init": name, "point": point, "resp": resp, "history": history,
            "posterior": posterior, "restart_losses": final.tolist(), "score": score}


def fit_svi(
    key: jax.Array,
    mdp: TabularMDP,
    features: Features,
    demos: Demonstrations,
    *,
    max_clusters: int = 10,
    alpha: float = 1.0,
    alpha_prior: tuple[float, float] | None = None,
    guide: str = "normal",
    init: str | IRLResult | Sequence[str | IRLResult] = "anneal",
    prior_mean: float = 0.0,
    prior_scale: float = 1.0,
    temperature: float = 1.0,
    lapse: float = 0.0,
    num_steps: int = 2000,
    learning_rate: float = 0.05,
    restarts: int = 4,
    anneal_fraction: float = 0.6,
    anneal_start: float = 0.02,
    vi_steps: int = 1000,
    vi_learning_rate: float = 0.01,
    num_samples: int = 100,
    min_mass: float | None = None,
    progress: bool | None = None,
    allow_impossible: bool = False,
) -> IRLResult:
    """Fit the truncated Dirichlet-process mixture of rewards by SVI.

    Args:
        key: PRNG key; the fit is a deterministic function of it.
        mdp, features, demos: the problem (validated).
        max_clusters: the stick-breaking truncation.
        alpha: DP concentration (> 0); ignored with `alpha_prior`.
        alpha_prior: `(shape, rate)` of a Gamma prior on alpha, to learn it.
        guide: `"normal"` (AutoNormal after the MAP phase) or `"delta"` (AutoDelta: MAP).
        init: where the MAP phase starts. `"anneal"` (default): all slots at the base mean,
            likelihood annealed, `restarts` runs. An `IRLResult` (e.g. from `fit_em` with the
            same prior, whose split and merge moves search the partitions; SVI then refines
            it and gives the posterior): at its clusters.
            From a fitted clustering the MAP phase runs once, unannealed; free slots keep a
            little mass, so SVI can still move demonstrations or empty a cluster. A sequence
            of starts (e.g. `("anneal", em_result)`, with `guide="normal"`) runs each and
            keeps the one with the highest ELBO, averaged over the last tenth of the VI steps.
        prior_mean, prior_scale: Gaussian base measure over each cluster's weights.
        temperature: demonstrator temperature.
        lapse: the epsilon-Boltzmann lapse of the likelihood (`fit_em`); pass an EM start
            fitted with the same lapse.
        num_steps, learning_rate: MAP phase; Adam with exponential decay to a tenth.
        restarts: parallel annealed MAP restarts (`vmap`); the best final objective wins.
        anneal_fraction, anneal_start: the likelihood-annealing ramp of the MAP phase.
        vi_steps, vi_learning_rate: AutoNormal phase (`guide="normal"` only).
        num_samples: guide draws for the expected masses and the ArviZ posterior.
        min_mass: a cluster counts when its expected mass reaches this many demonstrations
            (default: 5% of N, at least 1).
        progress: print a line per phase (default: when stderr is a terminal).
        allow_impossible: accept demonstrations with moves of probability 0 under the MDP
            (refused by default; see `Demonstrations.check_mdp`).

    Returns:
        `IRLResult` (method `"svi"`) with the learned clusters only, sorted by mass: `weights
        (K', D)` (guide medians), `mixing (K',)`, `responsibilities (N, K')`,
        per-demonstration marginal log-likelihood, `history` = ELBO per step (the MAP
        phase's ELBO is tempered while annealing); `extras` holds `expected_mass`
        (truncation,), `guide`, `elbo`, `restart_losses`, `init` (the chosen start) and
        `candidates` (per start: `init`, `elbo`, `num_clusters`, `expected_mass`), and
        `slots`, the truncation slot of each reported cluster; `posterior` (AutoNormal only)
        is the ArviZ DataTree of the guide draws (`posterior_tree`, `inference =
        "variational"`, one chain): the reported clusters' weights and mixing (renormalised
        over them) and the exact pointwise log-likelihoods.

    Raises:
        InputError: `max_clusters < 1`, `alpha <= 0`, an unknown guide or init, bad settings,
            or demonstrations that do not fit the MDP.
    """
    start = time.perf_counter()
    k = check_clustering_inputs(mdp, features, demos, max_clusters=max_clusters,
                                alpha=None if alpha_prior is not None else alpha,
                                prior_scale=prior_scale, temperature=temperature,
                                lapse=lapse, allow_impossible=allow_impossible)
    _check_settings(guide, num_steps, vi_steps, restarts, learning_rate, vi_learning_rate,
                    anneal_fraction, anneal_start)
    inits = _check_inits(init, features, guide, vi_steps, float(lapse))
    if alpha_prior is not None:
        if len(alpha_prior) != 2 or min(float(x) for x in alpha_prior) <= 0:
            raise InputError(f"alpha_prior must be (shape, rate) > 0, got {alpha_prior!r}")
        alpha_prior = (float(alpha_prior[0]), float(alpha_prior[1]))
    threshold = default_min_mass(demos.num_demos, min_mass)
    if progress is None:
        progress = sys.stderr.isatty()
    settings = SVISettings(
        truncation=k, alpha=float(alpha), alpha_prior=alpha_prior,
        prior_mean=float(prior_mean), prior_scale=float(prior_scale),
        temperature=float(temperature), lapse=float(lapse), num_steps=int(num_steps),
        learning_rate=float(learning_rate), anneal_fraction=float(anneal_fraction),
        anneal_start=float(anneal_start), vi_steps=int(vi_steps),
        vi_learning_rate=float(vi_learning_rate), num_samples=int(num_samples))
    k_map, k_vi = jax.random.split(key)
    runs = []
    for i, spec in enumerate(inits):
        runs.append(_run_candidate(jax.random.fold_in(k_map, i), jax.random.fold_in(k_vi, i),
                                   spec, mdp, features, demos, settings, guide=guide,
                                   restarts=int(restarts), progress=progress))
    chosen = max(range(len(runs)), key=lambda i: runs[i]["score"])
    run = runs[chosen]
    expected_mass = np.asarray(run["resp"].sum(axis=0))
    weights, mixing, resp_kept, per_demo = keep_clusters(
        mdp, features, demos, np.asarray(run["point"]["weights"]), expected_mass,
        temperature=temperature, lapse=float(lapse), min_mass=threshold)
    # The summary's cluster order (`IRLResult.from_clusters`: by decreasing mass, stable).
    order = np.argsort(-resp_kept.sum(axis=0), kind="stable")
    slots = kept_slots(expected_mass, threshold)[order]
    weights, mixing, resp_kept = weights[order], mixing[order], resp_kept[:, order]
    posterior = None
    if run["posterior"] is not None:
        draws = run["posterior"]
        mix = draws["mixing"][..., slots]
        posterior = posterior_tree(
            weights=draws["weights"][:, :, slots], log_likelihood=draws["log_likelihood"],
            feature_names=features.names, demos=demos, inference="variational",
            mixing=mix / mix.sum(axis=-1, keepdims=True),
            sample_stats={"lp": draws["lp"], "log_q": draws["log_q"]},
            attrs={"method": "svi", "model": "dp", "guide": "AutoNormal",
                   "lapse": float(lapse)})
    history = run["history"]
    candidates = [{"init": r["init"], "elbo": r["score"],
                   "num_clusters": int(np.sum(np.asarray(r["resp"].sum(axis=0)) >= threshold)),
                   "expected_mass": np.asarray(r["resp"].sum(axis=0)).tolist()}
                  for r in runs]
    extras = {"init": run["init"], "guide": guide, "max_clusters": k, "alpha": float(alpha),
              "prior_mean": float(prior_mean), "prior_scale": float(prior_scale),
              "temperature": float(temperature), "lapse": float(lapse),
              "expected_mass": expected_mass.tolist(), "min_mass": threshold,
              "elbo": float(history[-1]), "restart_losses": run["restart_losses"],
              "candidates": candidates}
    return IRLResult.from_clusters(
        "svi", features.names, weights, mixing, resp_kept, per_demo, history=history,
        converged=bool(np.isfinite(history[-1])), runtime_s=time.perf_counter() - start,
        extras=extras | {"slots": slots.astype(int).tolist()}, posterior=posterior,
    )
