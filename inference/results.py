"""The result every fit returns, and its `summary.json` form (the CLI contract)."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import numpy as np

from bcirl.models import InputError

__all__ = ["IRLResult"]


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

    def predict(self, mdp, features, demos, temperature: float = 1.0) -> dict[str, Any]:
        """Cluster responsibilities and marginal log-likelihood of new demonstrations."""
        from .prediction import predict_clusters

        return predict_clusters(mdp, features, demos, self.weights, self.mixing, temperature)

    def summary(self) -> dict[str, Any]:
        """The `summary.json` fields of the contract (plus `converged`, `history`, extras)."""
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
            "history": np.asarray(self.history, float).tolist(),
        }
        out.update(self.extras)
        return out

    def save(self, directory: str | os.PathLike) -> str:
        """Write `directory/summary.json`; returns its path."""
        os.makedirs(directory, exist_ok=True)
        path = os.path.join(directory, "summary.json")
        with open(path, "w") as f:
            json.dump(self.summary(), f, indent=1)
        return path
