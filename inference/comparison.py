"""Model comparison on held-out demonstrations: K-fold cross-validation by refitting, and
ArviZ's `compare` over K-fold and PSIS-LOO estimates alike.

PSIS-LOO (`arviz.loo` of a fit's `to_arviz()`) needs no refit, but it is unreliable for IRL:
each demonstration carries dozens of steps of evidence, so leaving one out moves the posterior
far, the importance weights are heavy-tailed and many Pareto k exceed 0.7. K-fold refits the
model once per fold without that fold's demonstrations and scores each held-out demonstration
by its log predictive density under the refit,

    elpd_i = log p(demo_i | the other folds) = log mean_m sum_k pi_mk p(demo_i | w_mk),

over the refit's draws m (NUTS or SVI draws; for MaxEnt, margin and EM, one draw, the point
estimate: a plug-in density, which ignores the fit's uncertainty). The density is that of the
learned clusters; the DP's extra "new cluster" term (`predict_behaviours`) is not included.
`elpd = sum_i elpd_i`, with standard error `sqrt(N var(elpd_i))` (Vehtari et al. 2017).

Every refit of one method has the same bucketed shapes (the training sets differ in size by at
most one), so the folds share one compiled program; the held-out density is evaluated for all
N demonstrations under every refit (one program too) and kept for the fold's own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import logsumexp

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models._arguments import check_lapse, check_temperature

from .base import as_typed_key
from .prediction import draw_log_likelihoods, posterior_draws
from .results import IRLResult

__all__ = ["KFold", "make_folds", "held_out_log_density", "kfold", "compare"]


class KFold(NamedTuple):
    """A K-fold cross-validation estimate (NumPy arrays).

    Attributes:
        method: the name of the method refitted.
        elpd: `sum_i elpd_i`, the expected log predictive density of new demonstrations.
        se: its standard error, `sqrt(N var(elpd_i))`.
        pointwise: `(N,)` `elpd_i`, each demonstration's log density under the fit made
            without its fold.
        folds: `(N,)` the fold of each demonstration, in `[0, num_folds)`.
        num_folds: K.
        p: effective number of parameters `lpd - elpd` (`lpd`: the in-sample log density
            of the fit on all demonstrations), or None when no full fit was given.
        fits: the K refits, fold by fold.
    """

    method: str
    elpd: float
    se: float
    pointwise: np.ndarray
    folds: np.ndarray
    num_folds: int
    p: float | None
    fits: tuple[IRLResult, ...]

    def to_arviz(self):
        """The estimate as ArviZ's `ELPDDataLOOKFold`, which `arviz.compare` ranks beside
        PSIS-LOO results (dimension `demo`)."""
        import arviz
        import xarray

        n = len(self.pointwise)
        return arviz.ELPDDataLOOKFold(
            elpd=self.elpd, se=self.se,
            p=float("nan") if self.p is None else self.p, n_samples=n, n_data_points=n,
            scale="log", warning=False, good_k=0.7,
            elpd_i=xarray.DataArray(self.pointwise, dims=("demo",)),
            pareto_k=None, n_folds=self.num_folds)


def make_folds(key: jax.Array, num_demos: int, num_folds: int, *,
               stratify: Any = None) -> np.ndarray:
    """`(N,)` fold indices in `[0, K)`, balanced (sizes differ by at most one) and random per
    key; with `stratify (N,)` labels, each label's demonstrations are dealt over the folds in
    turn, so every fold holds about the same share of each.

    Raises:
        InputError: `num_folds` not an integer in `[2, N]`, or `stratify` of another length.
    """
    if isinstance(num_demos, bool) or not isinstance(num_demos, int | np.integer) \
            or num_demos < 2:
        raise InputError(f"num_demos must be an integer >= 2, got {num_demos!r}")
    if isinstance(num_folds, bool) or not isinstance(num_folds, int | np.integer) \
            or not 2 <= num_folds <= num_demos:
        raise InputError(f"num_folds must be an integer in [2, {num_demos}] (the number of "
                         f"demonstrations), got {num_folds!r}")
    # A NumPy generator seeded by the key's bits: no JAX program per N.
    key = as_typed_key(key)
    if jnp.ndim(key) != 0:
        raise InputError(f"key must be one PRNG key, got a batch of shape {jnp.shape(key)}")
    order = np.random.default_rng(np.asarray(jax.random.key_data(key))).permutation(num_demos)
    if stratify is not None:
        stratify = np.asarray(stratify)
        if stratify.shape != (num_demos,):
            raise InputError(f"stratify must have shape ({num_demos},), got {stratify.shape}")
        try:
            order = order[np.argsort(stratify[order], kind="stable")]
        except TypeError:
            raise InputError("stratify must be labels of one sortable kind (e.g. integers), "
                             f"got {stratify[:5].tolist()!r:.60}") from None
    folds = np.empty(num_demos, np.int64)
    folds[order] = np.arange(num_demos) % num_folds
    return folds


def held_out_log_density(fit: IRLResult, mdp: TabularMDP, features: Features,
                         demos: Demonstrations, *, temperature: float | None = None,
                         max_draws: int = 200) -> np.ndarray:
    """`(N,)` `log mean_m sum_k pi_mk p(demo | w_mk)` under the fit's draws (its posterior,
    else its point estimate), in float64, under the fit's own lapse and (unless `temperature`
    is given) temperature: an `IRLResult`'s `extras`, a DataTree's `attrs`, else 0 and 1."""
    draws = posterior_draws(fit, max_draws=max_draws)
    recorded = fit.extras if isinstance(fit, IRLResult) else getattr(fit, "attrs", {})
    lapse = check_lapse(recorded.get("lapse", 0.0))
    if temperature is None:
        temperature = recorded.get("temperature", 1.0)
    check_temperature(temperature)
    ll = draw_log_likelihoods(mdp, features, demos, draws, temperature, lapse)  # (M, N, K)
    with np.errstate(divide="ignore"):
        joint = np.log(draws.mixing)[:, None, :] + ll
    return logsumexp(logsumexp(joint, axis=-1), axis=0) - np.log(len(draws.weights))


def _method(method: str | Callable, options: dict) -> tuple[str, Callable]:
    from .methods import METHODS

    if callable(method):
        return getattr(method, "__name__", "method"), method
    tabular = [name for name, entry in METHODS.items() if entry.data == "tabular"]
    if not isinstance(method, str) or method not in tabular:
        raise InputError(f"method must be one of {', '.join(tabular)} or a fit function, "
                         f"got {method!r}")
    unknown = sorted(set(options) - set(METHODS[method].options))
    if unknown:  # before any refit
        raise InputError(f"{unknown[0]} is not an option of method {method!r} (it takes: "
                         f"{', '.join(METHODS[method].options)})")
    return method, METHODS[method].fit


def kfold(key: jax.Array, method: str | Callable, mdp: TabularMDP, features: Features,
          demos: Demonstrations, *, num_folds: int = 5, folds: Any = None,
          stratify: Any = None, full_fit: IRLResult | None = None, **options) -> KFold:
    """K-fold cross-validation of a fitting method by demonstration.

    Args:
        key: PRNG key; `k_folds, k_fit = split(key)`: the folds (when not given) are
            `make_folds(k_folds, ...)` and fold `j` is refitted with `fold_in(k_fit, j)`.
        method: a name of `bcirl.inference.METHODS` (`"maxent"`, `"em"`, `"nuts"`, ...) or a
            function with their convention `fit(key, mdp, features, demos, **options)`.
        mdp, features, demos: the problem (N demonstrations).
        num_folds: K (ignored when `folds` is given).
        folds: `(N,)` fold indices in `[0, K)` to use instead of random ones.
        stratify: `(N,)` labels to balance over the folds (e.g. known behaviours).
        full_fit: the method's fit on all demonstrations, for the effective number of
            parameters `p = lpd - elpd`.
        **options: passed to every refit (e.g. `max_clusters=6`). The held-out folds are
            scored under each refit's own temperature and lapse (its `extras`), so
            `temperature=` and `lapse=` here apply to the refits and their scores alike.

    Returns:
        `KFold`.

    Raises:
        InputError: bad folds (fewer than two, or a gap), an unknown method or an option
            it does not take.
    """
    name, fit = _method(method, options)
    n = demos.num_demos
    k_folds, k_fit = jax.random.split(key)
    if folds is None:
        folds = make_folds(k_folds, n, num_folds, stratify=stratify)
    else:
        folds = np.asarray(folds)
        if folds.shape != (n,) or folds.dtype.kind not in "iu" or folds.min() < 0:
            raise InputError(f"folds must be ({n},) non-negative integers, got shape "
                             f"{folds.shape} and dtype {folds.dtype}")
    num_folds = int(folds.max()) + 1
    if num_folds < 2:
        raise InputError("folds must name at least two folds")
    empty = sorted(set(range(num_folds)) - set(folds.tolist()))
    if empty:
        raise InputError(f"folds must number the folds 0..{num_folds - 1} without gaps; "
                         f"fold {empty[0]} holds no demonstration")
    pointwise = np.full(n, np.nan)
    fits = []
    for j in range(num_folds):
        held = folds == j  # never all: there are >= 2 non-empty folds
        refit = fit(jax.random.fold_in(k_fit, j), mdp, features, demos.take(~held), **options)
        fits.append(refit)
        density = held_out_log_density(refit, mdp, features, demos)
        pointwise[held] = density[held]
    elpd = float(pointwise.sum())
    se = float(np.sqrt(n * np.var(pointwise)))
    p = None
    if full_fit is not None:
        lpd = held_out_log_density(full_fit, mdp, features, demos)
        p = float(lpd.sum() - elpd)
    return KFold(name, elpd, se, pointwise, folds, num_folds, p, tuple(fits))


def compare(estimates: dict[str, Any], **kwargs):
    """`arviz.compare` of named estimates: `KFold` results, ArviZ ELPD data (e.g.
    `arviz.loo(fit.to_arviz())`) or DataTrees with a `log_likelihood` group (PSIS-LOO is
    computed for those). Returns ArviZ's table (a DataFrame ranked by elpd, with `elpd_diff`
    and `dse`, the paired standard error of the difference)."""
    import arviz

    if not isinstance(estimates, dict) or len(estimates) < 2:
        raise InputError("compare needs a dict of at least two named estimates")
    converted = {name: e.to_arviz() if isinstance(e, KFold) else e
                 for name, e in estimates.items()}
    return arviz.compare(converted, **kwargs)
