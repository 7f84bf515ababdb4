"""Learning curves from per-update training metrics: rolling success rate, mean return,
and environment steps until a success threshold (for any learner whose metrics have
`episodes`, `successes`, `return_sum` and `env_steps` fields, `(..., U)` over updates)."""

from __future__ import annotations

import numpy as np

__all__ = ["rolling_success_rate", "rolling_mean_return", "steps_to_success", "steps_to_fraction"]


def _rolling(x, window: int) -> np.ndarray:
    c = np.cumsum(np.asarray(x, float), axis=-1)
    return c - np.concatenate([np.zeros(c.shape[:-1] + (window,)), c], axis=-1)[..., :c.shape[-1]]


def rolling_success_rate(metrics, window: int) -> np.ndarray:
    """Success rate over the episodes that ended in the last `window` updates, `(..., U)`."""
    episodes = _rolling(metrics.episodes, window)
    return np.where(episodes > 0, _rolling(metrics.successes, window) / np.maximum(episodes, 1),
                    0.0)


def rolling_mean_return(metrics, window: int) -> np.ndarray:
    """Mean true return of the episodes that ended in the last `window` updates, `(..., U)`."""
    episodes = _rolling(metrics.episodes, window)
    return np.where(episodes > 0, _rolling(metrics.return_sum, window) / np.maximum(episodes, 1),
                    0.0)


def steps_to_success(metrics, threshold: float = 0.9,
                     window: int = 4) -> np.ndarray:
    """Environment steps until the rolling success rate first reaches `threshold`.

    Returns:
        `(...)` float steps (counted at the end of the update), `inf` where never reached.
    """
    rate = rolling_success_rate(metrics, window)
    steps = np.asarray(metrics.env_steps, float)
    reached = rate >= threshold
    first = np.argmax(reached, axis=-1)
    at = np.take_along_axis(steps, first[..., None], axis=-1)[..., 0]
    return np.where(reached.any(axis=-1), at, np.inf)


def steps_to_fraction(eval_steps, scores, optimum, fraction: float = 0.9) -> np.ndarray:
    """Steps until a greedy score first reaches `fraction` of the optimum.

    Args:
        eval_steps: `(E,)` environment steps at each evaluation.
        scores: `(..., E)` scores (e.g. greedy returns) at those steps.
        optimum: the optimal score (scalar or broadcastable to `(...)`).
        fraction: the threshold as a fraction of the optimum.

    Returns:
        `(...)` float steps, `inf` where never reached.
    """
    scores = np.asarray(scores, float)
    reached = scores >= fraction * np.asarray(optimum, float)[..., None] - 1e-9
    first = np.argmax(reached, axis=-1)
    return np.where(reached.any(axis=-1), np.asarray(eval_steps, float)[first], np.inf)
