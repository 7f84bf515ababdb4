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
        allow_impossible: bool = False):
    return fit_em(key, mdp, features, demos, max_clusters=max_clusters, alpha=alpha,
                  allow_impossible=allow_impossible)


def _svi(key, mdp, features, demos, *, max_clusters: int = 10, alpha: float = 1.0,
         allow_impossible: bool = False):
    """SVI from two starts, the annealed one and an EM fit with the same prior; the higher
    AutoNormal ELBO wins (the annealed start alone over-splits on the block worlds)."""
    em = fit_em(jax.random.fold_in(jax.random.split(key)[0], 1), mdp, features, demos,
                max_clusters=max_clusters, alpha=alpha, allow_impossible=allow_impossible)
    return fit_svi(key, mdp, features, demos, max_clusters=max_clusters, alpha=alpha,
                   init=("anneal", em), allow_impossible=allow_impossible)


#: method name -> `Method`
METHODS: dict[str, Method] = {
    "maxent": Method(_maxent, ("l2", "max_iterations", "allow_impossible"),
                     "maximum causal entropy IRL, one reward (L-BFGS)"),
    "margin": Method(_margin, ("allow_impossible",),
                     "projection-method apprenticeship learning (baseline)"),
    "em": Method(_em, ("max_clusters", "alpha", "allow_impossible"),
                 "behaviour clustering, Dirichlet-process mixture by EM"),
    "svi": Method(_svi, ("max_clusters", "alpha", "allow_impossible"),
                  "behaviour clustering, Dirichlet-process mixture by SVI (posterior), started "
                  "from annealing and from an EM fit"),
}
