"""Experiments that put a task and a learner together (above `tasks` and `inference`, which
do not import each other).

The LTL-accelerated actor-critic (Rajasekaran, part II): the same compiled A2C trained with
and without the heuristic value prior of a specification, and its learning curves.

    experiment = build_experiment(spec, layout)      # bcirl.tasks.ltl_experiment
    config = actor_critic_config(experiment, steps=1_000_000)
    summary = summarise(compare(key, experiment, config))
    bcirl.plots.plot_curves(summary)
"""

from __future__ import annotations

import jax
import numpy as np

from bcirl.inference import actor_critic as ac
from bcirl.tasks.ltl_experiment import Experiment

__all__ = ["VARIANTS", "MLP_LR", "actor_critic_config", "compare", "summarise", "speedup"]

VARIANTS = ("prior", "no_prior")
MLP_LR = 0.003  # Adam learning rate for network="mlp" (the tabular defaults are larger)


def actor_critic_config(experiment: Experiment, *, steps: int, seeds: int = 16,
                        envs: int = 64, network: str = "tabular",
                        prior: str = "init") -> ac.ActorCriticConfig:
    """The learner for `steps` environment steps per seed (rounded up to whole updates), at
    the experiment's discount; the MLP learner gets `MLP_LR`.

    Raises:
        InputError: bad hyperparameters (from `ActorCriticConfig`).
    """
    per_update = envs * ac.ActorCriticConfig().num_steps
    rates = dict(actor_lr=MLP_LR, critic_lr=MLP_LR) if network == "mlp" else {}
    return ac.ActorCriticConfig(num_seeds=seeds, num_envs=envs,
                                num_updates=max(1, -(-steps // per_update)), network=network,
                                prior=prior, discount=experiment.discount, **rates)


def compare(key: jax.Array, experiment: Experiment, config: ac.ActorCriticConfig,
            priors: dict[str, np.ndarray] | None = None) -> dict[str, ac.TrainResult]:
    """Train `config.num_seeds` runs per variant with one compiled `train`.

    Args:
        key: PRNG key (the same seeds for every variant).
        experiment: from `bcirl.tasks.ltl_experiment.build_experiment`.
        config: learner hyperparameters.
        priors: variant name -> `(P,)` prior; default the heuristic prior (`"prior"`) and
            zeros (`"no_prior"`).

    Returns:
        variant name -> `TrainResult`.
    """
    if priors is None:
        priors = dict(zip(VARIANTS, (experiment.prior, np.zeros_like(experiment.prior)),
                          strict=True))
    train = ac.make_train(config, experiment.env, experiment.params)
    return {name: jax.block_until_ready(train(key, p)) for name, p in priors.items()}


def _band(x: np.ndarray) -> dict[str, list[float]]:
    return {"mean": np.mean(x, 0).tolist(), "p5": np.percentile(x, 5, 0).tolist(),
            "p95": np.percentile(x, 95, 0).tolist()}


def summarise(results: dict[str, ac.TrainResult], *, threshold: float = 0.9,
              window: int = 4) -> dict[str, dict]:
    """Curves (mean and 5/95% band over seeds) and steps-to-`threshold` per variant.

    Returns:
        variant name -> `{"env_steps", "success_rate", "return", "steps_to_threshold"
        (per seed, None where never reached), "median_steps_to_threshold" (None unless more
        than half the seeds reached it), "reached", "seeds"}`, as plain lists and numbers
        (ready for JSON).
    """
    out = {}
    for name, res in results.items():
        m = jax.tree.map(np.asarray, res.metrics)
        rate = ac.rolling_success_rate(m, window)
        returns = ac.rolling_mean_return(m, window)
        steps = ac.steps_to_success(m, threshold, window)
        finite = np.isfinite(steps)
        out[name] = {
            "env_steps": m.env_steps[0].tolist(),
            "success_rate": _band(rate),
            "return": _band(returns),
            "steps_to_threshold": [float(s) if np.isfinite(s) else None for s in steps],
            "median_steps_to_threshold": float(np.median(steps)) if finite.mean() > 0.5
            else None,
            "reached": int(finite.sum()),
            "seeds": int(len(steps)),
        }
    return out


def speedup(summary: dict[str, dict]) -> float | None:
    """Median steps to the threshold without the prior over those with it (None unless both
    medians exist)."""
    with_prior = summary["prior"]["median_steps_to_threshold"]
    without = summary["no_prior"]["median_steps_to_threshold"]
    return without / with_prior if with_prior and without else None
