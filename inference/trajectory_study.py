"""The feature-set study of the driving paper (its Table 2): fit trajectory MaxEnt IRL on the
same demonstrations with the four features and with subsets of them, and report the learned
weights, the final NLL and whether the fit converged.

Why some subsets fail (`status "improper"`): the MaxEnt distribution `p(u) ∝ exp(w . Phi(u))`
over controls is a proper distribution only if every direction in control space is penalised.
The last acceleration moves only the final speed and the last turn rate only the final
heading, which no position (hence neither the goal nor the proximity feature) sees; only the
control-effort feature of that channel curves the reward there. Without it `-H` is singular
(or indefinite, through the one-step-ahead prediction term), the Laplace integral diverges and
no weights give a finite likelihood: the fit cannot start, let alone converge. The paper's
heading-only fit "does not converge" for a reason of this kind; here the velocity-only fit
fails as well, for the same reason on the other channel.

Also visible: `proximity` and `predicted_proximity` are almost collinear at 0.1 s (the
one-step-ahead prediction is nearly the next position), so the data identify their sum well
and their difference poorly (the fit splits the sum about evenly, as the paper's 0.366 /
0.352); dropping the prediction term moves its weight onto the proximity term.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from bcirl.models.trajectory import FEATURES, Scene, TrajectoryModel

from .trajectory_maxent import _config, _fit, make_trajectory_problem, select_features

__all__ = ["STUDY_SUBSETS", "StudyRow", "feature_set_study", "study_table"]

#: The subsets of the study (the paper's rows 1-4, and the issue's "no prediction term").
STUDY_SUBSETS: dict[str, tuple[str, ...]] = {
    "all": ("goal", "effort", "proximity", "predicted_proximity"),
    "velocity_control": ("goal", "effort_velocity", "predicted_proximity"),
    "heading_control": ("goal", "effort_heading", "predicted_proximity"),
    "no_control": ("goal", "predicted_proximity"),
    "no_prediction": ("goal", "effort", "proximity"),
}


class StudyRow(NamedTuple):
    """One fit of the study.

    Attributes:
        name: the subset's name.
        features: its feature names.
        weights: `(D,)` learned weights.
        final_nll: mean NLL per demonstration at the end (inf where improper).
        converged: whether L-BFGS met its tolerance.
        status: `"converged"`, `"improper"` (no finite likelihood), `"diverged"` (the weights
            ran off: no maximum) or `"max_iterations"`.
        iterations: L-BFGS steps.
        history: `(steps,)` NLL per step; weight_history: `(steps, D)`.
        runtime_s: wall time of the fit (the first row's includes the expansion of every
            feature, which the fits share).
    """

    name: str
    features: tuple[str, ...]
    weights: np.ndarray
    final_nll: float
    converged: bool
    status: str
    iterations: int
    history: np.ndarray
    weight_history: np.ndarray
    runtime_s: float


def feature_set_study(scenes: Scene, controls, *, base: TrajectoryModel | None = None,
                      subsets: dict[str, tuple[str, ...]] | None = None,
                      max_iterations: int = 100) -> list[StudyRow]:
    """Fit each feature subset to the same demonstrations.

    Args:
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` demonstrations.
        base: dynamics, dt and radius shared by the fits (default `TrajectoryModel()`).
        subsets: name -> feature names (default `STUDY_SUBSETS`).
        max_iterations: L-BFGS cap per fit.

    Returns:
        One `StudyRow` per subset, in order.

    Raises:
        InputError: bad scenes, controls or feature names.
    """
    base = TrajectoryModel() if base is None else base
    models = {name: TrajectoryModel(features=tuple(features), dynamics=base.dynamics,
                                    dt=base.dt, radius=base.radius)
              for name, features in (STUDY_SUBSETS if subsets is None else subsets).items()}
    config, max_iterations = _config(0.0, max_iterations, 1e-5, 1e-9)
    if not models:
        return []
    # One expansion of the features of all the subsets serves each (it takes its rows):
    # expanding per subset compiled and ran a program per feature set for the same derivatives.
    union = tuple(f for f in FEATURES if any(f in m.features for m in models.values()))
    full = TrajectoryModel(features=union, dynamics=base.dynamics, dt=base.dt,
                           radius=base.radius)
    start = time.perf_counter()
    problem = make_trajectory_problem(full, scenes, controls)
    n = int(np.asarray(scenes.start).shape[0])
    rows = []
    for name, model in models.items():
        fit = _fit(model, select_features(problem, full, model), n,
                   start if not rows else time.perf_counter(), config,
                   max_iterations=max_iterations, init_weights=None, progress=None)
        history = np.asarray(fit.history, float)
        rows.append(StudyRow(
            name=name, features=model.features, weights=np.asarray(fit.weights[0], float),
            final_nll=float(history[-1]) if len(history) else float("inf"),
            converged=fit.converged, status=fit.extras["status"],
            iterations=fit.extras["iterations"], history=history,
            weight_history=np.asarray(fit.extras["weight_history"], float),
            runtime_s=fit.runtime_s))
    return rows


def study_table(rows: list[StudyRow]) -> str:
    """A Markdown table of the study (weights to 3 decimals; improper fits say so)."""
    lines = ["| subset | features | learned weights | final NLL | converged |",
             "|---|---|---|---|---|"]
    for row in rows:
        weights = ("not defined (improper)" if row.status == "improper"
                   else "[" + ", ".join(f"{w:.3f}" for w in row.weights) + "]")
        nll = f"{row.final_nll:.3f}" if np.isfinite(row.final_nll) else "inf"
        lines.append(f"| {row.name} | {', '.join(row.features)} | {weights} | {nll} | "
                     f"{'yes' if row.converged else 'no (' + row.status + ')'} |")
    return "\n".join(lines)
