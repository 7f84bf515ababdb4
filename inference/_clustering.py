"""Pieces shared by the clustering fits (EM, SVI): validation and result building. (EM's
seeding and M-step are in `_em_seed`.)"""

from __future__ import annotations

import math
import warnings

import jax.numpy as jnp
import numpy as np
import scipy.special

from bcirl.models import InputError
from bcirl.models._arguments import check_lapse
from bcirl.models._validation import real_scalar
from bcirl.models.mixture import check_problem, cluster_log_likelihoods

from ._laplace import check_occam

__all__ = [
    "cap_clusters",
    "check_clustering_inputs",
    "check_start_lapse",
    "check_counts",
    "check_occam",
    "check_positive",
    "default_min_mass",
    "keep_clusters",
    "kept_slots",
]


def check_clustering_inputs(mdp, features, demos, *, max_clusters, alpha=None,
                            prior_scale=1.0, temperature=1.0, lapse=0.0,
                            allow_impossible: bool = False) -> int:
    """Validate a clustering problem; returns `max_clusters` as an int, capped at the
    number of demonstrations (see `cap_clusters`).

    Raises:
        InputError: `max_clusters < 1`, `alpha <= 0`, a non-positive `prior_scale` or
            `temperature`, a `lapse` outside [0, 1), or data that do not fit the MDP.
    """
    if isinstance(max_clusters, bool) or int(max_clusters) != max_clusters \
            or int(max_clusters) < 1:
        raise InputError(f"max_clusters (K) must be an integer >= 1, got {max_clusters!r}")
    for name, value in (("alpha", alpha), ("prior_scale", prior_scale),
                        ("temperature", temperature)):
        if value is None:
            continue
        if not np.isfinite(float(value)) or float(value) <= 0:
            hint = " (the DP/CRP concentration; try alpha=1.0)" if name == "alpha" else ""
            raise InputError(f"{name} must be a positive number, got {value!r}{hint}")
    check_lapse(lapse)
    check_problem(mdp, features, demos, allow_impossible=allow_impossible)
    return cap_clusters(int(max_clusters), demos.num_demos)


def check_start_lapse(start, lapse: float) -> None:
    """A fitted start (`IRLResult`) of SVI or NUTS must have been fitted under the same lapse
    (compared to a relative 1e-6: a float32 lapse is recorded with float32 rounding)."""
    recorded = float(start.extras.get("lapse", 0.0))
    if not math.isclose(recorded, lapse, rel_tol=1e-6):
        raise InputError(f"init was fitted with lapse={recorded}, but this fit has "
                         f"lapse={lapse}: fit the start with the same likelihood")


def cap_clusters(max_clusters: int, num_demos: int) -> int:
    """`max_clusters` capped at N, the number of demonstrations, with a `UserWarning` saying
    so when it is: a cluster needs at least one demonstration, so more than N slots cannot
    be filled and only cost time (100000 slots for 6 demonstrations ran for minutes)."""
    if max_clusters <= num_demos:
        return max_clusters
    warnings.warn(f"max_clusters={max_clusters} capped to {num_demos}, the number of "
                  f"demonstrations", UserWarning, stacklevel=4)
    return num_demos


def check_counts(minimum: int = 1, **counts) -> None:
    """Raise `InputError` naming the first of `counts` that is not an integer >= `minimum`."""
    for name, value in counts.items():
        try:  # strings, None, NaN and infinities are refused here, not deep inside
            whole = int(value)
            ok = not isinstance(value, bool) and whole == value and whole >= minimum
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value) -> float:
    """`value` as a float; `InputError` unless it is a finite positive real number (a Python
    or NumPy number or a 0-d numeric array; not a bool or a string)."""
    return real_scalar(name, value, low=0.0, expected="be positive (a finite number > 0)")


def default_min_mass(num_demos: int, min_mass: float | None) -> float:
    """The reporting threshold on a cluster's mass: 5% of the demonstrations, at least 1."""
    if min_mass is None:
        return max(1.0, 0.05 * num_demos)
    if not np.isfinite(float(min_mass)) or float(min_mass) < 0:
        raise InputError(f"min_mass must be a non-negative number, got {min_mass!r}")
    return float(min_mass)


def kept_slots(mass, min_mass: float, slots=None) -> np.ndarray:
    """`(K',)` indices of the clusters `keep_clusters` keeps (mass >= `min_mass` among
    `slots`, the largest always), in slot order."""
    mass = np.asarray(mass, float)
    slots = np.ones(len(mass), bool) if slots is None else np.asarray(slots, bool)
    mass = np.where(slots, mass, 0.0)
    keep = slots & (mass >= min_mass)
    keep[np.argmax(mass)] = True
    return np.flatnonzero(keep)


def keep_clusters(mdp, features, demos, weights, mass, *, temperature: float, lapse: float,
                  min_mass: float, slots=None, num_demos: int | None = None):
    """Drop clusters whose mass is below `min_mass` and re-evaluate the rest.

    The log-likelihoods are computed for all K rows of `weights` on `demos` as given (which
    may be a fit's padded, bucketed demonstrations), so the program is the one of every fit of
    those shapes; the selection and the E-step are NumPy, so a new number of kept clusters or
    of demonstrations compiles nothing.

    Args:
        weights: `(K, D)`; mass: `(K,)` expected number of demonstrations per cluster.
        slots: `(K,)` bool, the rows that hold clusters at all (default all).
        num_demos: the real demonstrations, the first rows of `demos` (default all).

    Returns:
        `(weights (K', D), mixing (K',), responsibilities (N, K'), per-demo log-likelihood
        (N,))`, where the kept clusters' mixing is their mass renormalised and the dropped
        clusters' demonstrations are re-assigned by an E-step. The largest cluster is always
        kept.
    """
    weights, mass = np.asarray(weights, float), np.asarray(mass, float)
    keep = kept_slots(mass, min_mass, slots)
    loglik = np.asarray(cluster_log_likelihoods(
        mdp, features, demos, jnp.asarray(weights, jnp.result_type(float)),
        temperature=temperature, lapse=lapse), float)
    n = demos.num_demos if num_demos is None else int(num_demos)
    loglik, weights, mass = loglik[:n, keep], weights[keep], mass[keep]
    joint = np.log(mass / mass.sum()) + loglik
    per_demo = scipy.special.logsumexp(joint, axis=1)
    resp = np.exp(joint - per_demo[:, None])
    return weights, mass / mass.sum(), resp, per_demo
