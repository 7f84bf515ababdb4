"""Judging trajectory predictions by what they do to planning, beside ADE and FDE.

A prediction of the other agents' trajectories is scored by the regret it causes the ego
planner under a (learned) reward `w . Phi`: plan against the prediction, evaluate the plan
against the truth,

    regret = max_u R_true(u) - R_true(u_pred),   u_pred = argmax_u R_pred(u),

where `R_true` / `R_pred` are `w . Phi` with the true / predicted others. Both maximisations
are the damped Newton search of `models.trajectory_likelihood.optimal_controls`; the plan
against the truth is the better of the searches started from zero controls and from `u_pred`,
so the regret is never negative, and a perfect prediction gives 0 up to rounding (the same
search plans against both, in separate computations the compiler may round differently). The
optimum is local: the regret is relative to the best plan the planner finds.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import InputError
from bcirl.models import _validation as v
from bcirl.models.trajectory import (
    Scene,
    TrajectoryModel,
    check_scenes,
    live_steps,
    positions,
    rollout,
    trajectory_features,
)
from bcirl.models.trajectory_likelihood import optimal_controls

__all__ = ["PredictionScore", "ade", "fde", "plan", "planning_regret", "score_predictions"]


class PredictionScore(NamedTuple):
    """Scores of predictions (leading axis P for P predictions).

    Attributes:
        regret: reward lost by planning against the prediction (>= 0).
        ade: average displacement error over the real agents and steps 1..L (m; L the
            scene's length, T by default).
        fde: final displacement error at step L, averaged over the real agents (m).
        min_distance: the smallest distance between the ego's plan and the true others over
            steps 0..L (m).
        plan: `(T, 2)` the controls planned against the prediction.
        best_plan: `(T, 2)` the plan against the truth the regret is measured from.
    """

    regret: jax.Array
    ade: jax.Array
    fde: jax.Array
    min_distance: jax.Array
    plan: jax.Array
    best_plan: jax.Array


def ade(predicted: jax.Array, truth: jax.Array, mask: jax.Array,
        live: jax.Array | None = None) -> jax.Array:
    """Average displacement error of `(M, T + 1, 2)` trajectories over the agents with
    `mask (M,)` 1 and steps 1..T (step 0 is observed); with `live (T,)` (`live_steps`: 1
    for steps 1..L) over steps 1..L only."""
    err = jnp.linalg.norm(predicted[:, 1:] - truth[:, 1:], axis=-1)  # (M, T)
    live = jnp.ones(err.shape[1], err.dtype) if live is None else live
    return jnp.sum(mask[:, None] * live[None] * err) / (jnp.sum(mask) * jnp.sum(live))


def fde(predicted: jax.Array, truth: jax.Array, mask: jax.Array,
        live: jax.Array | None = None) -> jax.Array:
    """Final displacement error (step T; with `live (T,)`, step L = `sum(live)`), averaged
    over the agents with mask 1."""
    last = -1 if live is None else jnp.sum(live).astype(jnp.int32)
    err = jnp.linalg.norm(predicted[:, last] - truth[:, last], axis=-1)
    return jnp.sum(mask * err) / jnp.sum(mask)


def _reward(model, scene, weights, controls):
    return jnp.dot(weights, trajectory_features(model, scene, controls))


def plan(model: TrajectoryModel, scene: Scene, weights: jax.Array, *,
         iterations: int = 30) -> jax.Array:
    """`(T, 2)` locally optimal controls of `w . Phi` in `scene` from zero controls."""
    init = jnp.zeros((scene.horizon, 2), weights.dtype)
    return optimal_controls(model, scene, weights, init, iterations=iterations)


def planning_regret(model: TrajectoryModel, scene: Scene, weights: jax.Array,
                    predicted: jax.Array, *, iterations: int = 30) -> PredictionScore:
    """Score one prediction of the others (pure; see the module docstring).

    Args:
        model: features and dynamics of the ego's reward.
        scene: the true scene (one, no batch axis).
        weights: `(D,)` the reward weights (e.g. learned by `fit_trajectory_maxent`).
        predicted: `(M, T + 1, 2)` predicted positions of the others.
        iterations: Newton steps per plan.

    Returns:
        `PredictionScore` (scalars and the `(T, 2)` plans).
    """
    believed = scene._replace(others=predicted)
    u_pred = plan(model, believed, weights, iterations=iterations)
    u_zero = plan(model, scene, weights, iterations=iterations)
    u_warm = optimal_controls(model, scene, weights, u_pred, iterations=iterations)
    r_zero, r_warm = (_reward(model, scene, weights, u) for u in (u_zero, u_warm))
    best_plan = jnp.where(r_warm > r_zero, u_warm, u_zero)
    regret = jnp.maximum(jnp.maximum(r_zero, r_warm) - _reward(model, scene, weights, u_pred),
                         0.0)
    ego, _ = positions(model, rollout(model, scene.start, u_pred))
    dist = jnp.linalg.norm(ego[None] - scene.others, axis=-1)  # (M, T + 1)
    live = live_steps(scene)  # (T,): steps 1..L; the padding past the length is not scored
    counted = (scene.others_mask[:, None] > 0) & (jnp.concatenate([jnp.ones(1), live]) > 0)
    min_distance = jnp.min(jnp.where(counted, dist, jnp.inf))
    mask = scene.others_mask
    return PredictionScore(regret, ade(predicted, scene.others, mask, live),
                           fde(predicted, scene.others, mask, live), min_distance, u_pred,
                           best_plan)


@functools.partial(jax.jit, static_argnames=("model", "iterations"))
def _score(scene, weights, predictions, *, model, iterations):
    return jax.vmap(lambda p: planning_regret(model, scene, weights, p,
                                              iterations=iterations))(predictions)


def score_predictions(model: TrajectoryModel, scene: Scene, weights, predictions, *,
                      iterations: int = 30) -> PredictionScore:
    """Score P predictions of the others in one scene: regret, ADE, FDE, closest approach.

    Args:
        model: the ego's reward features and dynamics.
        scene: one true `Scene` (no batch axis).
        weights: `(D,)` reward weights.
        predictions: `(P, M, T + 1, 2)` predicted positions of the others.
        iterations: Newton steps per plan.

    Returns:
        `PredictionScore` with leading axis P.

    Raises:
        InputError: a bad scene, weights or predictions (shape, NaN).
    """
    scene = check_scenes(scene, batched=False)
    w = v.real_array("weights", weights)
    if w.shape != (model.num_features,):
        raise InputError(f"weights must have shape ({model.num_features},), got {w.shape}")
    preds = v.real_array("predictions", predictions)
    want = (scene.others.shape[0], scene.others.shape[1], 2)
    if preds.ndim != 4 or preds.shape[1:] != want or preds.shape[0] == 0:
        raise InputError(f"predictions must have shape (P, M, T + 1, 2) with P >= 1 and "
                         f"(M, T + 1, 2) = {want} as the scene's others, got {preds.shape}")
    dtype = jnp.result_type(float)
    return _score(scene, jax.device_put(w.astype(dtype)), jax.device_put(preds.astype(dtype)),
                  model=model, iterations=v.integer_in("iterations", iterations, 1))


def as_numpy(score: PredictionScore) -> dict[str, np.ndarray]:
    """The score as a dict of NumPy arrays (for tables and JSON)."""
    return {name: np.asarray(value) for name, value in score._asdict().items()}
