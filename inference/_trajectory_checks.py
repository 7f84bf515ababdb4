"""Checks shared by the continuous-trajectory fits (`trajectory_maxent`, `relent`) and the
command line's `"trajectory"` method: what makes a fit's answer meaningless although the
optimiser stopped on its tolerance (internal)."""

from __future__ import annotations

import numpy as np

__all__ = ["MAX_WEIGHT", "diverged"]

#: weights beyond this are a fit that ran off: the features are O(1-100), so the reward would
#: be a hard maximum, far outside any demonstrator's temperature of 1
MAX_WEIGHT = 1e6


def _growing(weight_history, window: int = 5, growth: float = 1.5,
             floor: float = 100.0) -> bool:
    """Whether the weights were still growing geometrically when the fit stopped: the norm
    rose by more than `growth` over the last `window` steps and exceeds `floor`. Where the
    likelihood has its supremum at infinity the gradient shrinks like 1 / |w|, so the
    optimiser's gradient (or relative-change) tolerance reports convergence part of the way
    there (a heuristic test)."""
    history = np.asarray(weight_history, float)
    if history.ndim != 2 or len(history) <= window:
        return False
    end, before = np.linalg.norm(history[-1]), np.linalg.norm(history[-1 - window])
    return bool(end > floor and end > growth * before)


def diverged(weights, weight_history) -> bool:
    """Whether a fit ran off towards infinity: a weight beyond `MAX_WEIGHT`, or the weight
    norm still growing geometrically (over 1.5x in the last 5 steps, above 100)."""
    largest = float(np.max(np.abs(np.asarray(weights, float))))
    return not largest <= MAX_WEIGHT or _growing(weight_history)
