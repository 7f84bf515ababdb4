"""The ArviZ form of every posterior (NUTS draws, SVI guide draws): one DataTree layout.

Dimensions and coordinates are the same for every method:

    chain, draw      sample dimensions
    cluster          0..K-1, the clusters of the fit's `summary.json`, in its order
    feature          the feature names (`Features.names`)
    demo, step       0..N-1 demonstrations, 0..T-1 time steps

Groups: `posterior` (`weights (chain, draw, cluster, feature)`, `mixing (chain, draw,
cluster)` for mixtures, and with an inferred temperature `temperature (chain, draw)` and
`scaled_weights (chain, draw, cluster, feature)`), `log_likelihood` (`demonstrations (chain,
draw, demo)`: the exact marginal log-likelihood of each demonstration, clusters summed out,
which is what `arviz.loo` needs), `sample_stats` (MCMC: `diverging`, `energy`, `lp`, `n_steps`,
`tree_depth`, `step_size`, `acceptance_rate`, ...; variational: `lp`, the model's log joint
density at the draw, and `log_q`, the guide's log density there, so that
`arviz.loo_approximate_posterior(tree, tree.sample_stats.lp, tree.sample_stats.log_q)` corrects
PSIS-LOO for the approximation), and `observed_data` (the demonstrations:
`states`, `actions (demo, step)`, `lengths (demo)`). The root and the posterior group carry
the attribute `inference`: `"mcmc"` (exact, asymptotically) or `"variational"` (an
approximation, e.g. AutoNormal: its intervals are typically too narrow).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bcirl.models import Demonstrations, InputError

__all__ = ["INFERENCE_KINDS", "posterior_tree"]

#: the values of the `inference` attribute
INFERENCE_KINDS = ("mcmc", "variational")

_DIMS = {
    "weights": ["cluster", "feature"],
    "scaled_weights": ["cluster", "feature"],
    "temperature": [],
    "mixing": ["cluster"],
    "demonstrations": ["demo"],
    "states": ["demo", "step"],
    "actions": ["demo", "step"],
    "lengths": ["demo"],
}


def posterior_tree(
    *,
    weights: np.ndarray,
    log_likelihood: np.ndarray,
    feature_names,
    demos: Demonstrations | dict[str, np.ndarray],
    inference: str,
    mixing: np.ndarray | None = None,
    sample_stats: dict[str, np.ndarray] | None = None,
    sample_stats_dims: dict[str, list[str]] | None = None,
    more_posterior: dict[str, np.ndarray] | None = None,
    attrs: dict[str, Any] | None = None,
):
    """Build the DataTree of a posterior.

    Args:
        weights: `(C, S, K, D)` draws (C chains, S draws per chain, K clusters).
        log_likelihood: `(C, S, N)` per-demonstration marginal log-likelihood of each draw.
        feature_names: D names.
        demos: the N (unpadded) demonstrations, stored in `observed_data`: `Demonstrations`
            (`states`, `actions`, `lengths`), or a mapping of named arrays whose axes are
            `(demo, step, ...)` (e.g. continuous `controls (N, T, 2)`; further axes are
            `{name}_component`).
        inference: `"mcmc"` or `"variational"`.
        mixing: `(C, S, K)` draws, or None (one reward).
        sample_stats: name -> `(C, S, ...)` per-draw statistics.
        sample_stats_dims: name -> dimension names after `chain, draw`, for statistics with
            more axes (e.g. `["cluster"]`).
        more_posterior: further posterior variables of known layout: `temperature (C, S)`
            (an inferred temperature) and `scaled_weights (C, S, K, D)` (`weights * T0 / T`,
            the identified weights at the fixed temperature T0).
        attrs: more attributes for the root and the posterior group (JSON-like scalars).

    Returns:
        `xarray.DataTree`.

    Raises:
        InputError: an unknown `inference` kind or inconsistent shapes.
    """
    import arviz

    if inference not in INFERENCE_KINDS:
        raise InputError(f"inference must be one of {INFERENCE_KINDS}, got {inference!r}")
    weights = np.asarray(weights)
    log_likelihood = np.asarray(log_likelihood)
    names = [str(n) for n in feature_names]
    if weights.ndim != 4 or weights.shape[-1] != len(names):
        raise InputError(f"weights must be (chain, draw, cluster, feature={len(names)}), got "
                         f"shape {weights.shape}")
    if isinstance(demos, Demonstrations):
        observed = {"states": np.asarray(demos.states), "actions": np.asarray(demos.actions),
                    "lengths": np.asarray(demos.lengths)}
    else:
        observed = {str(k): np.asarray(x) for k, x in dict(demos).items()}
        if not observed or any(x.ndim < 1 for x in observed.values()) or len(
                {x.shape[0] for x in observed.values()}) != 1:
            raise InputError("demos must be Demonstrations or named arrays sharing a leading "
                             "demo axis")
    n = next(iter(observed.values())).shape[0]
    if log_likelihood.shape != weights.shape[:2] + (n,):
        raise InputError(f"log_likelihood must be (chain, draw, demo) = "
                         f"{weights.shape[:2] + (n,)}, got {log_likelihood.shape}")
    posterior = {"weights": weights}
    if mixing is not None:
        mixing = np.asarray(mixing)
        if mixing.shape != weights.shape[:3]:
            raise InputError(f"mixing must be (chain, draw, cluster) = {weights.shape[:3]}, "
                             f"got {mixing.shape}")
        posterior["mixing"] = mixing
    if more_posterior and set(more_posterior) != {"temperature", "scaled_weights"}:
        raise InputError(f"more_posterior takes temperature and scaled_weights together (an "
                         f"inferred temperature), got {sorted(more_posterior)}")
    for name, x in (more_posterior or {}).items():
        x = np.asarray(x)
        want = weights.shape[:2] + (weights.shape[2:] if name == "scaled_weights" else ())
        if name not in ("temperature", "scaled_weights") or x.shape != want:
            raise InputError(f"more_posterior takes temperature (chain, draw) and "
                             f"scaled_weights (chain, draw, cluster, feature), got {name} of "
                             f"shape {x.shape}")
        posterior[name] = x
    data = {
        "posterior": posterior,
        "log_likelihood": {"demonstrations": log_likelihood},
        "observed_data": observed,
    }
    dims = dict(_DIMS)
    for name, x in observed.items():
        dims.setdefault(name, ["demo", "step", *(f"{name}_component",) * (x.ndim > 2)][:x.ndim])
    if sample_stats:
        data["sample_stats"] = {k: np.asarray(v) for k, v in sample_stats.items()}
        dims.update(sample_stats_dims or {})
    coords = {"cluster": np.arange(weights.shape[2]), "feature": names,
              "demo": np.arange(n)}
    steps = [x.shape[1] for x in observed.values() if x.ndim > 1]
    if steps:
        coords["step"] = np.arange(steps[0])
    labels = {"inference": inference, **(attrs or {})}
    group_attrs = {"/": labels, "posterior": labels}
    return arviz.from_dict(data, coords=coords, dims=dims, attrs=group_attrs)
