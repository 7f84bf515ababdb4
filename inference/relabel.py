"""Label switching: relabel mixture draws against a reference by Hungarian matching.

A mixture's likelihood is invariant to permuting its clusters, so MCMC chains (and one chain
that crosses between modes) label the same behaviour differently, and every per-cluster
diagnostic (r_hat, ESS) or posterior mean is meaningless until the draws are relabelled.
`relabel_draws` gives each draw of each chain the permutation of its slots that best matches
a reference (Stephens 2000, with the squared distance between responsibility columns, or
between weight rows, as the cost; `scipy.optimize.linear_sum_assignment` finds the best
permutation exactly), re-estimates the reference as the mean of the relabelled draws, and
repeats until no permutation changes. Slots that hold almost no demonstrations (the unused
tail of a truncation) are dropped afterwards; their mass is reported.

Plain NumPy: it runs once per fit on the host, so a new number of draws compiles nothing.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from bcirl.models import InputError

__all__ = ["Relabelled", "relabel_draws"]


class Relabelled(NamedTuple):
    """Relabelled mixture draws, occupied clusters only, sorted by decreasing mass.

    Attributes:
        weights: `(C, S, K', D)` weights of the kept clusters.
        mixing: `(C, S, K')` mixing proportions, renormalised per draw over the kept clusters.
        responsibilities: `(C, S, N, K')` responsibilities, renormalised per draw over the
            kept clusters (the exact responsibilities given that the demonstration belongs
            to one of them).
        slots: `(C, S, K')` int, the slot of the draw that became each kept cluster.
        kept: `(K',)` int, the reference label of each kept cluster.
        mass: `(K',)` posterior mean number of demonstrations per kept cluster.
        dropped_mass: posterior mean number of demonstrations in the dropped slots.
        num_permuted: `(C,)` int, draws of each chain whose labels were permuted.
        iterations: rounds of matching until no permutation changed.
        converged: whether that happened within `max_iterations`.
    """

    weights: np.ndarray
    mixing: np.ndarray
    responsibilities: np.ndarray
    slots: np.ndarray
    kept: np.ndarray
    mass: np.ndarray
    dropped_mass: float
    num_permuted: np.ndarray
    iterations: int
    converged: bool


def _costs(reference: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """`(C, S, K, K)`: entry `[..., j, k]` is `|reference[:, j] - draws[..., :, k]|^2`.

    reference: `(M, K)`; draws: `(C, S, M, K)` (responsibilities `M = N`, or weights
    transposed, `M = D`).
    """
    cross = np.einsum("mj,csmk->csjk", reference, draws)
    return (np.sum(reference**2, axis=0)[:, None] - 2.0 * cross
            + np.sum(draws**2, axis=-2)[..., None, :])


def _assign(costs: np.ndarray) -> np.ndarray:
    """`(C, S, K)` int: per draw, `perm[j]` = the slot that becomes label j (Hungarian)."""
    flat = costs.reshape((-1,) + costs.shape[-2:])
    perms = np.stack([linear_sum_assignment(c)[1] for c in flat])
    return perms.reshape(costs.shape[:-1])


def _take(values: np.ndarray, perms: np.ndarray, axis: int) -> np.ndarray:
    """`values` with its cluster axis `axis` permuted per draw by `perms (C, S, K)`."""
    index = perms.reshape(perms.shape[:2] + (1,) * (axis - 2) + perms.shape[2:]
                          + (1,) * (values.ndim - axis - 1))
    return np.take_along_axis(values, index, axis=axis)


def relabel_draws(
    weights: np.ndarray,
    mixing: np.ndarray,
    responsibilities: np.ndarray,
    *,
    by: str = "responsibilities",
    min_mass: float = 1.0,
    max_iterations: int = 20,
) -> Relabelled:
    """Relabel mixture draws per chain and per draw, then keep the occupied clusters.

    The reference starts as chain 0's mean (of the responsibilities or of the weights);
    each draw gets the permutation minimising the squared distance to it, the reference
    becomes the mean of all relabelled draws, and this repeats until no permutation changes.
    A cluster is kept if its posterior mean mass (expected number of demonstrations) is at
    least `min_mass`; the largest is always kept.

    Args:
        weights: `(C, S, K, D)` draws of the cluster weights (C chains, S draws).
        mixing: `(C, S, K)` draws of the mixing proportions.
        responsibilities: `(C, S, N, K)` per-draw exact responsibilities.
        by: `"responsibilities"` (default: which demonstrations a cluster explains; robust
            when clusters have similar weights) or `"weights"`.
        min_mass: the occupancy threshold, in demonstrations.
        max_iterations: rounds of matching at most.

    Returns:
        `Relabelled`.

    Raises:
        InputError: inconsistent shapes, an unknown `by`, or bad thresholds.
    """
    weights, mixing, resp = (np.asarray(x, float) for x in (weights, mixing,
                                                             responsibilities))
    if weights.ndim != 4 or mixing.shape != weights.shape[:3] or resp.ndim != 4 \
            or resp.shape[:2] + resp.shape[3:] != weights.shape[:3]:
        raise InputError(f"relabel_draws needs weights (C, S, K, D), mixing (C, S, K) and "
                         f"responsibilities (C, S, N, K) with one C, S and K; got "
                         f"{weights.shape}, {mixing.shape} and {resp.shape}")
    if by not in ("responsibilities", "weights"):
        raise InputError(f"by must be 'responsibilities' or 'weights', got {by!r}")
    if not np.isfinite(min_mass) or min_mass < 0:
        raise InputError(f"min_mass must be a number >= 0, got {min_mass!r}")
    if isinstance(max_iterations, bool) or int(max_iterations) < 1:
        raise InputError(f"max_iterations must be an integer >= 1, got {max_iterations!r}")
    # The matched quantity, with the cluster axis last: (C, S, M, K).
    signal = resp if by == "responsibilities" else np.swapaxes(weights, -1, -2)
    num_c, num_s, num_k = mixing.shape
    perms = np.broadcast_to(np.arange(num_k), (num_c, num_s, num_k))
    reference = signal[0].mean(axis=0)
    converged, iterations = False, 0
    while not converged and iterations < int(max_iterations):
        new = _assign(_costs(reference, signal))
        converged = np.array_equal(new, perms)
        perms, iterations = new, iterations + 1
        reference = _take(signal, perms, axis=3).mean(axis=(0, 1))
    resp = _take(resp, perms, axis=3)
    mass = resp.sum(axis=2).mean(axis=(0, 1))  # (K,) expected demonstrations per label
    keep = mass >= min_mass
    keep[np.argmax(mass)] = True
    kept = np.flatnonzero(keep)
    kept = kept[np.argsort(-mass[kept], kind="stable")]
    slots = perms[..., kept]
    resp = resp[..., kept]
    resp = resp / np.maximum(resp.sum(axis=-1, keepdims=True), np.finfo(float).tiny)
    mix = _take(mixing, perms, axis=2)[..., kept]
    mix = mix / np.maximum(mix.sum(axis=-1, keepdims=True), np.finfo(float).tiny)
    identity = np.arange(num_k)
    return Relabelled(
        weights=_take(weights, perms, axis=2)[:, :, kept], mixing=mix, responsibilities=resp,
        slots=slots, kept=kept, mass=mass[kept], dropped_mass=float(mass[~keep].sum()),
        num_permuted=np.sum(np.any(perms != identity, axis=-1), axis=1),
        iterations=iterations, converged=converged)
