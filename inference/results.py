"""The result every fit returns, and its `summary.json` form (the CLI contract)."""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numpy as np

from bcirl.models import InputError
from bcirl.models.jsonio import read_json, write_json

__all__ = ["IRLResult", "load_summary"]

#: the arrays of a fit that must be finite for its summary to be written
_FINITE_FIELDS = ("weights", "mixing", "responsibilities", "per_demo_log_likelihood")


@dataclasses.dataclass(frozen=True)
class IRLResult:
    """A fitted reward model.

    Attributes:
        method: name of the fitting method (`maxent`, `margin`, `em`, ...).
        weights: `(K, D)` reward weights, one row per cluster (K = 1 for single-reward fits).
        mixing: `(K,)` cluster probabilities.
        responsibilities: `(N, K)` posterior cluster probabilities of each demonstration.
        per_demo_log_likelihood: `(N,)` log-likelihood of each demonstration under the fit
            (marginalised over clusters).
        feature_names: D names.
        history: objective per iteration (log-likelihood or ELBO), for plots.
        converged: whether the stopping criterion was met.
        runtime_s: wall time of the fit.
        extras: method-specific outputs (JSON-serialisable), e.g. margins or ELBO.
        posterior: for the Bayesian methods, an ArviZ DataTree or a dict of groups for
            `arviz.from_dict`, e.g. `{"posterior": {"w": (chain, draw, K, D)},
            "log_likelihood": {"demos": (chain, draw, N)}}`; None for point estimates.
    """

    method: str
    weights: np.ndarray
    mixing: np.ndarray
    responsibilities: np.ndarray
    per_demo_log_likelihood: np.ndarray
    feature_names: tuple[str, ...]
    history: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    converged: bool = True
    runtime_s: float = 0.0
    extras: dict[str, Any] = dataclasses.field(default_factory=dict)
    posterior: Any = None

    @classmethod
    def from_clusters(cls, method: str, feature_names, weights, mixing, responsibilities,
                      per_demo_log_likelihood, *, history, converged: bool, runtime_s: float,
                      extras: dict[str, Any], posterior=None) -> IRLResult:
        """A clustering fit's result, clusters sorted by decreasing mass (stable).

        Args:
            weights: `(K, D)`; mixing: `(K,)` (renormalised); responsibilities: `(N, K)`;
            per_demo_log_likelihood: `(N,)`; the rest as the attributes.
        """
        weights, mixing, resp = (np.asarray(x, float)
                                 for x in (weights, mixing, responsibilities))
        order = np.argsort(-resp.sum(axis=0), kind="stable")
        return cls(method=method, weights=weights[order],
                   mixing=mixing[order] / mixing.sum(), responsibilities=resp[:, order],
                   per_demo_log_likelihood=np.asarray(per_demo_log_likelihood, float),
                   feature_names=tuple(feature_names), history=np.asarray(history, float),
                   converged=bool(converged), runtime_s=float(runtime_s), extras=extras,
                   posterior=posterior)

    @property
    def num_clusters(self) -> int:
        return int(np.asarray(self.weights).shape[0])

    @property
    def assignments(self) -> np.ndarray:
        """`(N,)` most probable cluster of each demonstration."""
        return np.argmax(np.asarray(self.responsibilities), axis=1)

    @property
    def log_likelihood(self) -> float:
        return float(np.sum(self.per_demo_log_likelihood))

    def to_arviz(self):
        """The posterior as an ArviZ DataTree (`posterior`, `log_likelihood`, ... groups).

        Raises:
            InputError: the method gives a point estimate (no posterior).
        """
        if self.posterior is None:
            raise InputError(f"method {self.method!r} gives a point estimate, not a posterior")
        if isinstance(self.posterior, dict):
            import arviz

            return arviz.from_dict(self.posterior)
        return self.posterior

    def predict(self, mdp, features, demos, temperature: float | None = None
                ) -> dict[str, Any]:
        """Cluster responsibilities and marginal log-likelihood of new demonstrations (under
        the fit's lapse and, unless `temperature` is given, temperature: `extras["lapse"]`,
        `extras["temperature"]`, else 0 and 1)."""
        from .prediction import predict_clusters

        if temperature is None:
            temperature = float(self.extras.get("temperature", 1.0))
        return predict_clusters(mdp, features, demos, self.weights, self.mixing, temperature,
                                lapse=float(self.extras.get("lapse", 0.0)))

    def check_finite(self) -> None:
        """Raise `InputError` unless the fitted arrays are finite (a diverged fit must not be
        written as if it were a result).

        Raises:
            InputError: names the first non-finite array and the first offending index.
        """
        for name in _FINITE_FIELDS:
            values = np.asarray(getattr(self, name), float)
            bad = np.argwhere(~np.isfinite(values))
            if bad.size:
                index = tuple(int(i) for i in bad[0])
                raise InputError(
                    f"the fit produced non-finite {name} ({values[index]} at {list(index)}): "
                    f"the {self.method} optimisation diverged; nothing was written (rescale "
                    f"the features or use gentler options, e.g. a smaller l2)")

    def summary(self) -> dict[str, Any]:
        """The `summary.json` fields of the contract (plus `converged`, `history`, extras).

        Diagnostic series (`history`, the extras) hold None (JSON null) where a value is not
        finite (e.g. the score of a diverged restart), so the summary is strict JSON; the
        contract arrays are left as they are (see `check_finite`).
        """
        out = {
            "method": self.method,
            "num_clusters": self.num_clusters,
            "feature_names": list(self.feature_names),
            "weights": np.asarray(self.weights, float).tolist(),
            "mixing": np.asarray(self.mixing, float).tolist(),
            "responsibilities": np.asarray(self.responsibilities, float).tolist(),
            "assignments": self.assignments.astype(int).tolist(),
            "log_likelihood": self.log_likelihood,
            "per_demo_log_likelihood": np.asarray(self.per_demo_log_likelihood, float).tolist(),
            "runtime_s": float(self.runtime_s),
            "converged": bool(self.converged),
            "history": _finite_or_none(np.asarray(self.history, float).tolist()),
        }
        out.update(_finite_or_none(dict(self.extras)))
        return out

    def save(self, directory: str | os.PathLike) -> str:
        """Write `directory/summary.json` (strict JSON, atomically); returns its path.

        Raises:
            InputError: the fitted arrays are not finite (nothing is written).
        """
        self.check_finite()
        os.makedirs(directory, exist_ok=True)
        return write_json(os.path.join(directory, "summary.json"), self.summary())


def _finite_or_none(value: Any) -> Any:
    """`value` with every NaN or infinite number (also in nested lists / dicts) as None."""
    if isinstance(value, np.ndarray | np.generic):
        value = value.tolist()
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def load_summary(path: str | os.PathLike, features=None) -> dict[str, Any]:
    """Read and validate a fit's `summary.json` (what `bcirl predict` reads back).

    Args:
        path: the file, or the fit folder holding it.
        features: the `Features` of the fit's `mdp.npz`: when given, the weights must have
            its D columns and `feature_names`, where present, must be its names.

    Returns:
        The summary as a dict, with `weights (K, D)` and `mixing (K,)` as float arrays.

    Raises:
        InputError: the file is missing, not strict JSON or not an object; or a field is
            missing, of the wrong type or shape, not finite, or `mixing` is not a probability
            vector. The message names the file and the field.
    """
    from .prediction import check_mixture

    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "summary.json")
    if not os.path.isfile(path):
        raise InputError(f"no fit found: {path} does not exist (run `bcirl fit` first)")
    summary = read_json(path)
    if not isinstance(summary, dict):
        raise InputError(f"{path} must hold a JSON object with the fit's fields, got a "
                         f"{type(summary).__name__}")
    weights = _number_array(summary, "weights", 2, path)
    mixing = _number_array(summary, "mixing", 1, path)
    num_features = weights.shape[1] if features is None else features.num_features
    check_mixture(weights, mixing, num_features, what=path)
    count = summary.get("num_clusters", weights.shape[0])
    if isinstance(count, bool) or count != weights.shape[0]:
        raise InputError(f"{path}: num_clusters is {count!r} but weights has "
                         f"{weights.shape[0]} row(s)")
    names = summary.get("feature_names")
    if features is not None and names is not None and names != list(features.names):
        raise InputError(f"{path}: feature_names {names!r} are not those of the fit's MDP "
                         f"{list(features.names)!r}")
    return {**summary, "weights": weights, "mixing": mixing}


def _number_array(summary: dict, name: str, ndim: int, path: str) -> np.ndarray:
    """`summary[name]` as a float array of `ndim` dimensions (nested JSON lists of numbers)."""
    shape = "a list of numbers" if ndim == 1 else "a list of lists of numbers (K x D)"
    if name not in summary:
        raise InputError(f"{path}: the field {name!r} is missing")

    def leaves(value, depth):
        if depth == 0:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"{path}: {name} must be {shape}, found {value!r:.40}")
            try:
                return float(value)
            except OverflowError:
                raise InputError(f"{path}: {name} holds a number too large for a float") \
                    from None
        if not isinstance(value, list):
            raise InputError(f"{path}: {name} must be {shape}, found {value!r:.40}")
        return [leaves(v, depth - 1) for v in value]

    try:
        array = np.array(leaves(summary[name], ndim), float)
    except ValueError as err:
        if isinstance(err, InputError):
            raise
        raise InputError(f"{path}: {name} must be {shape} with rows of one length") from None
    if array.ndim != ndim or array.size == 0:
        raise InputError(f"{path}: {name} must be {shape} with at least one cluster")
    return array
