"""The registry of fitting methods, read by the command line (`bcirl fit --method NAME`).

Each entry is a `Method`: a fit function, the names of the options it takes (the CLI passes
exactly those) and the data it reads. Tabular methods (`data="tabular"`, `bcirl fit --mdp M
--demos D`) have one calling convention, `fit(key, mdp, features, demos, **options) ->
IRLResult`; continuous-trajectory methods (`data="trajectories"`, `bcirl fit --trajectories
F`) take `fit(key, data: TrajectoryData, **options) -> IRLResult`. A new method is a new file
in `inference/` plus one entry here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from bcirl.models import InputError
from bcirl.models.trajectory_io import TrajectoryData

from ._trajectory_checks import check_proposal_scale
from .em import fit_em
from .margin import fit_margin
from .maxent import fit_maxent
from .nuts import fit_nuts
from .relent import fit_relent
from .results import IRLResult
from .svi import fit_svi
from .trajectory_maxent import fit_trajectory_maxent, live_step_mask

__all__ = ["Method", "METHODS"]


class Method(NamedTuple):
    """A registered fitting method.

    Attributes:
        fit: `(key, mdp, features, demos, **options) -> IRLResult` for tabular data, or
            `(key, data: TrajectoryData, **options) -> IRLResult` for trajectories.
        options: the keyword options `fit` takes (e.g. `("l2", "max_iterations")`).
        description: one line for `--help`.
        data: `"tabular"` (`mdp.npz` + `demos.npz`) or `"trajectories"`
            (`trajectories.npz`).
    """

    fit: Callable[..., IRLResult]
    options: tuple[str, ...]
    description: str
    data: str = "tabular"


def _maxent(key, mdp, features, demos, *, l2: float = 0.0, max_iterations: int = 200,
            lapse: float = 0.0, allow_impossible: bool = False):
    del key  # deterministic
    return fit_maxent(mdp, features, demos, l2=l2, max_iterations=max_iterations,
                      lapse=lapse, allow_impossible=allow_impossible)


def _margin(key, mdp, features, demos, *, allow_impossible: bool = False):
    del key
    return fit_margin(mdp, features, demos, allow_impossible=allow_impossible)


def _em(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
        max_iterations: int = 100, restarts: int = 4, refine_rounds: int = 3,
        occam: str = "fisher", refit: str = "optax", prior_scale: float = 1.0,
        temperature: float = 1.0, lapse: float = 0.0, allow_impossible: bool = False):
    return fit_em(key, mdp, features, demos, max_clusters=max_clusters, alpha=alpha,
                  max_iterations=max_iterations, restarts=restarts,
                  refine_rounds=refine_rounds, occam=occam, refit=refit,
                  prior_scale=prior_scale, temperature=temperature, lapse=lapse,
                  allow_impossible=allow_impossible)


def _with_em_start(result: IRLResult, occam: str, refit: str) -> IRLResult:
    """`result` with its EM start's Occam factor and refit optimiser in the extras
    (`summary.json`'s `occam` and `refit`)."""
    return dataclasses.replace(result, extras={**result.extras, "occam": occam,
                                               "refit": refit})


def _svi(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
         refine_rounds: int = 3, occam: str = "fisher", refit: str = "optax",
         prior_scale: float = 1.0, temperature: float = 1.0, lapse: float = 0.0,
         allow_impossible: bool = False):
    """SVI from two starts, the annealed one and an EM fit with the same prior and
    temperature (refined by `refine_rounds`, its evidence's Occam factor by `occam`); the
    higher AutoNormal ELBO wins (the annealed start alone over-splits on the block worlds)."""
    em = fit_em(jax.random.fold_in(jax.random.split(key)[0], 1), mdp, features, demos,
                max_clusters=max_clusters, alpha=alpha, refine_rounds=refine_rounds,
                occam=occam, refit=refit, prior_scale=prior_scale, temperature=temperature,
                lapse=lapse, allow_impossible=allow_impossible)
    return _with_em_start(fit_svi(key, mdp, features, demos, max_clusters=max_clusters,
                               alpha=alpha, prior_scale=prior_scale, temperature=temperature,
                               lapse=lapse, init=("anneal", em),
                               allow_impossible=allow_impossible),
                          occam, refit)


def _bayes(key, mdp, features, demos, *, prior_scale: float = 1.0, temperature: float = 1.0,
           temperature_scale: float | None = None,
           lapse: float = 0.0, num_chains: int = 4, num_warmup: int = 500,
           num_samples: int = 500, allow_impossible: bool = False):
    return fit_nuts(key, mdp, features, demos, model="bayes", prior_scale=prior_scale,
                    temperature=temperature, temperature_scale=temperature_scale,
                    lapse=lapse, num_chains=num_chains,
                    num_warmup=num_warmup, num_samples=num_samples,
                    allow_impossible=allow_impossible)


def _nuts(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
          prior_scale: float = 1.0, temperature: float = 1.0,
          temperature_scale: float | None = None, lapse: float = 0.0,
          num_chains: int = 4, num_warmup: int = 500, num_samples: int = 500,
          refine_rounds: int = 3,
          occam: str = "fisher", refit: str = "optax", allow_impossible: bool = False):
    """NUTS on the DP mixture, its chains started at an EM fit with the same prior (refined
    by `refine_rounds`; from the prior mean, chains of a DP mixture settle in different
    partitions, which no relabelling can reconcile)."""
    em = fit_em(jax.random.fold_in(key, 1), mdp, features, demos, max_clusters=max_clusters,
                alpha=alpha, prior_scale=prior_scale, temperature=temperature, lapse=lapse,
                refine_rounds=refine_rounds, occam=occam, refit=refit,
                allow_impossible=allow_impossible)
    return _with_em_start(fit_nuts(key, mdp, features, demos, model="dp", init=em,
                                max_clusters=max_clusters, alpha=alpha,
                                prior_scale=prior_scale, temperature=temperature,
                                temperature_scale=temperature_scale,
                                lapse=lapse, num_chains=num_chains, num_warmup=num_warmup,
                                num_samples=num_samples, allow_impossible=allow_impossible),
                       occam, refit)


def _check_not_diverged(result, partition: str, num_samples: int) -> None:
    # the fits themselves test it (`status` "diverged"); the command line refuses it
    if result.extras["status"] != "diverged":
        return
    largest = float(np.max(np.abs(result.weights)))
    if partition == "importance":
        raise InputError(
            f"the importance-sampled fit diverged (largest |weight| {largest:.3g}, median "
            f"effective sample size {np.median(result.extras['ess']):.3g} of "
            f"{num_samples} per scene): the sampled perturbations of the demonstrations "
            f"are worse than the demonstrations in some feature direction, so the "
            f"estimated likelihood grows without bound along it; use --partition laplace, "
            f"a smaller --proposal-scale, or bound the weights with --l2")
    raise InputError(
        f"the fit diverged (largest |weight| {largest:.3g}, still growing when it stopped): "
        f"the likelihood of these demonstrations keeps rising along some weight direction "
        f"(e.g. a feature that does not vary across them), so it has no maximum; bound the "
        f"weights with --l2 or change the features")


def _trajectory(key, data: TrajectoryData, *, partition: str = "laplace", l2: float = 0.0,
                max_iterations: int = 100, num_samples: int = 1000,
                proposal_scale: float | None = None):
    """MaxEnt IRL over control sequences, `p(u) ∝ exp(w . Phi(u))`, by L-BFGS, with the
    partition function by the Laplace expansion around each demonstration (`"laplace"`,
    `fit_trajectory_maxent`) or by importance sampling from `num_samples` Gaussian
    perturbations of sd `proposal_scale` (default 1) around each demonstration
    (`"importance"`: the dual of
    relative-entropy IRL with a uniform baseline, `fit_relent`, which is that likelihood;
    `key` draws the perturbations). The result's `method` is `"trajectory"`; `extras`
    record `partition` and the `estimator` (`"trajectory_maxent"` or `"relent"`).

    Raises:
        InputError: an unknown partition; data no weights give a finite Laplace
            likelihood (the MaxEnt distribution is improper for these features, checked
            for both partitions); a proposal sd below 1% of the controls' RMS (see
            `fit_relent`); or a fit that diverged (weights beyond 1e6, or still
            growing geometrically when the optimiser stopped).
    """
    if partition not in ("laplace", "importance"):
        raise InputError(f"partition must be 'laplace' or 'importance', got {partition!r}")
    if partition == "laplace" and proposal_scale is not None:
        raise InputError("proposal_scale (--proposal-scale) is the importance sampler's: "
                         "it applies to partition 'importance' only")
    if partition == "importance":  # before any fit: a negligible proposal means nothing
        check_proposal_scale("proposal_scale (--proposal-scale)",
                             1.0 if proposal_scale is None else proposal_scale, data.controls,
                             live_step_mask(data.scenes))
    # The Laplace fit also tells whether the MaxEnt distribution is proper at all; an
    # importance-sampled estimate is finite even where it is not, so it is checked first.
    laplace = fit_trajectory_maxent(data.model, data.scenes, data.controls, l2=l2,
                                    max_iterations=max_iterations if partition == "laplace"
                                    else 1)
    if laplace.extras["status"] == "improper":
        raise InputError(
            f"no weights give these demonstrations a finite Laplace likelihood under the "
            f"features {list(data.model.features)}: exp(w . Phi) is not integrable along "
            f"some control direction (a control channel no feature penalises; include "
            f"'effort'), so the MaxEnt distribution is improper")
    if partition == "laplace":
        result = laplace
    else:
        result = fit_relent(key, data.model, data.scenes, data.controls,
                            num_samples=num_samples,
                            scale=1.0 if proposal_scale is None else proposal_scale, l2=l2,
                            max_iterations=max_iterations)
    _check_not_diverged(result, partition, num_samples)
    extras = {**result.extras, "partition": partition, "estimator": result.method}
    return dataclasses.replace(result, method="trajectory", extras=extras)


_SAMPLER = ("prior_scale", "temperature", "temperature_scale", "lapse", "num_chains",
            "num_warmup", "num_samples")

#: method name -> `Method`
METHODS: dict[str, Method] = {
    "maxent": Method(_maxent, ("l2", "max_iterations", "lapse", "allow_impossible"),
                     "maximum causal entropy IRL, one reward (L-BFGS)"),
    "margin": Method(_margin, ("allow_impossible",),
                     "projection-method apprenticeship learning (baseline)"),
    "em": Method(_em, ("max_clusters", "alpha", "max_iterations", "restarts",
                       "refine_rounds", "occam", "refit", "prior_scale", "temperature",
                       "lapse", "allow_impossible"),
                 "behaviour clustering, Dirichlet-process mixture by EM"),
    "svi": Method(_svi, ("max_clusters", "alpha", "refine_rounds", "occam", "refit",
                         "prior_scale", "temperature", "lapse", "allow_impossible"),
                  "behaviour clustering, Dirichlet-process mixture by SVI (posterior), started "
                  "from annealing and from an EM fit"),
    "bayes": Method(_bayes, _SAMPLER + ("allow_impossible",),
                    "Bayesian IRL, one reward, posterior by NUTS (writes posterior.nc)"),
    "nuts": Method(_nuts, ("max_clusters", "alpha") + _SAMPLER
                   + ("refine_rounds", "occam", "refit", "allow_impossible"),
                   "behaviour clustering, Dirichlet-process mixture, posterior by NUTS started "
                   "from an EM fit, draws relabelled (writes posterior.nc)"),
    "trajectory": Method(_trajectory, ("partition", "l2", "max_iterations", "proposal_scale"),
                         "MaxEnt IRL over continuous control sequences (--trajectories), "
                         "Laplace or importance-sampled partition function (L-BFGS)",
                         data="trajectories"),
}
