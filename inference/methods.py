"""The registry of fitting methods, read by the command line (`bcirl fit --method NAME`).

Each entry is a `Method`: a fit function with one calling convention,
`fit(key, mdp, features, demos, **options) -> IRLResult`, and the names of the options it
takes (the CLI passes exactly those). A new method is a new file in `inference/` plus one
entry here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax

from .em import fit_em
from .margin import fit_margin
from .maxent import fit_maxent
from .nuts import fit_nuts
from .results import IRLResult
from .svi import fit_svi

__all__ = ["Method", "METHODS"]


class Method(NamedTuple):
    """A registered fitting method.

    Attributes:
        fit: `(key, mdp, features, demos, **options) -> IRLResult`.
        options: the keyword options `fit` takes (e.g. `("l2", "max_iterations")`).
        description: one line for `--help`.
    """

    fit: Callable[..., IRLResult]
    options: tuple[str, ...]
    description: str


def _maxent(key, mdp, features, demos, *, l2: float = 0.0, max_iterations: int = 200,
            allow_impossible: bool = False):
    del key  # deterministic
    return fit_maxent(mdp, features, demos, l2=l2, max_iterations=max_iterations,
                      allow_impossible=allow_impossible)


def _margin(key, mdp, features, demos, *, allow_impossible: bool = False):
    del key
    return fit_margin(mdp, features, demos, allow_impossible=allow_impossible)


def _em(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
        max_iterations: int = 100, restarts: int = 4, allow_impossible: bool = False):
    return fit_em(key, mdp, features, demos, max_clusters=max_clusters, alpha=alpha,
                  max_iterations=max_iterations, restarts=restarts,
                  allow_impossible=allow_impossible)


def _svi(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
         allow_impossible: bool = False):
    """SVI from two starts, the annealed one and an EM fit with the same prior; the higher
    AutoNormal ELBO wins (the annealed start alone over-splits on the block worlds)."""
    em = fit_em(jax.random.fold_in(jax.random.split(key)[0], 1), mdp, features, demos,
                max_clusters=max_clusters, alpha=alpha, allow_impossible=allow_impossible)
    return fit_svi(key, mdp, features, demos, max_clusters=max_clusters, alpha=alpha,
                   init=("anneal", em), allow_impossible=allow_impossible)


def _bayes(key, mdp, features, demos, *, prior_scale: float = 1.0, temperature: float = 1.0,
           num_chains: int = 4, num_warmup: int = 500, num_samples: int = 500,
           allow_impossible: bool = False):
    return fit_nuts(key, mdp, features, demos, model="bayes", prior_scale=prior_scale,
                    temperature=temperature, num_chains=num_chains, num_warmup=num_warmup,
                    num_samples=num_samples, allow_impossible=allow_impossible)


def _nuts(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
          prior_scale: float = 1.0, temperature: float = 1.0, num_chains: int = 4,
          num_warmup: int = 500, num_samples: int = 500, allow_impossible: bool = False):
    """NUTS on the DP mixture, its chains started at an EM fit with the same prior (from
    the prior mean, chains of a DP mixture settle in different partitions, which no
    relabelling can reconcile)."""
    em = fit_em(jax.random.fold_in(key, 1), mdp, features, demos, max_clusters=max_clusters,
                alpha=alpha, prior_scale=prior_scale, temperature=temperature,
                allow_impossible=allow_impossible)
    return fit_nuts(key, mdp, features, demos, model="dp", init=em, max_clusters=max_clusters,
                    alpha=alpha, prior_scale=prior_scale, temperature=temperature,
                    num_chains=num_chains, num_warmup=num_warmup, num_samples=num_samples,
                    allow_impossible=allow_impossible)


_SAMPLER = ("prior_scale", "temperature", "num_chains", "num_warmup", "num_samples")

#: method name -> `Method`
METHODS: dict[str, Method] = {
    "maxent": Method(_maxent, ("l2", "max_iterations", "allow_impossible"),
                     "maximum causal entropy IRL, one reward (L-BFGS)"),
    "margin": Method(_margin, ("allow_impossible",),
                     "projection-method apprenticeship learning (baseline)"),
    "em": Method(_em, ("max_clusters", "alpha", "max_iterations", "restarts",
                       "allow_impossible"),
                 "behaviour clustering, Dirichlet-process mixture by EM"),
    "svi": Method(_svi, ("max_clusters", "alpha", "allow_impossible"),
                  "behaviour clustering, Dirichlet-process mixture by SVI (posterior), started "
                  "from annealing and from an EM fit"),
    "bayes": Method(_bayes, _SAMPLER + ("allow_impossible",),
                    "Bayesian IRL, one reward, posterior by NUTS (writes posterior.nc)"),
    "nuts": Method(_nuts, ("max_clusters", "alpha") + _SAMPLER + ("allow_impossible",),
                   "behaviour clustering, Dirichlet-process mixture, posterior by NUTS started "
                   "from an EM fit, draws relabelled (writes posterior.nc)"),
}
