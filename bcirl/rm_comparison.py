"""Reward-machine baselines against the LTL-accelerated actor-critic, side by side under one
budget of environment steps (above `tasks` and `inference`, which do not import each other).

Learners (`LEARNERS`), all pure JAX, seeds `vmap`ped and steps `lax.scan`ned:

- `q_learning`: tabular cross-product Q-learning on `(q, s)` (Toro Icarte et al.'s defaults:
  lr 0.1, epsilon 0.1, q_init 2);
- `crm`: the same with counterfactual experience (every machine state learns from each step);
- `ac`: the project's tabular actor-critic without a prior;
- `ac_init`: with the reach-avoid prior V0 as the critic's initialisation;
- `ac_shaping`: with V0 as a potential-based shaping of the reward.

Each is scored on the same scale: the exact discounted return of its greedy policy from the
start (`tasks.ltl_rm.greedy_return`) every `eval_every` steps, divided by the optimal return.

    task = office_task("coffee")
    curve = run_learner("crm", task, jax.random.key(0), budget=100_000, seeds=16)
    curve.normalised      # (seeds, E) greedy return / optimal return
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import numpy as np

from bcirl.inference import q_learning as ql
from bcirl.inference.actor_critic import ActorCriticConfig
from bcirl.inference.actor_critic_eval import train_evaluated
from bcirl.inference.learning_curves import steps_to_fraction
from bcirl.models import InputError
from bcirl.tasks import ltl_rm

__all__ = ["LEARNERS", "AC_CONFIG", "EVAL_HORIZON", "Curve", "run_learner", "steps_to_90"]

LEARNERS = ("q_learning", "crm", "ac", "ac_init", "ac_shaping")
EVAL_HORIZON = 200  # steps of a greedy evaluation (the Office tasks take 15 to 40)
# The actor-critic on reward 1 and discount 0.9: values are small (0.03-0.2 at the start),
# and Adam moves a table entry by about its learning rate per update whatever the gradient's
# scale, so the critic's step must be small against them (0.002; the thesis grid's 0.5 suits
# values up to 10) and so must the entropy bonus. Chosen on development key 0 (a sweep over
# the critic and actor steps and the entropy on the mail and adcb tasks), never on the
# benchmark's key; see the README for the runs with earlier choices.
AC_CONFIG = dict(num_envs=16, num_steps=8, gae_lambda=0.95, actor_lr=0.1, critic_lr=0.002,
                 entropy_coef=0.0002)


class Curve(NamedTuple):
    """A learner's greedy scores: `steps (E,)`, `normalised (seeds, E)`."""

    learner: str
    steps: np.ndarray
    normalised: np.ndarray


def run_learner(learner: str, task, key: jax.Array, *, budget: int, seeds: int = 16,
                eval_every: int = 2_048) -> Curve:
    """Train `seeds` runs of `learner` on `task` for `budget` environment steps each.

    Args:
        learner: one of `LEARNERS`.
        task: an `office_world.OfficeTask` (or anything with `params`, `env`, `prior`,
            `discount` and `optimal_return` of an LTL-gridworld task).
        key: PRNG key (split into the runs).
        budget: environment steps per run.
        seeds: runs.
        eval_every: environment steps between greedy evaluations (a multiple of the
            actor-critic's 128 steps per update; default 2048).

    Raises:
        InputError: an unknown learner or an `eval_every` the actor-critic cannot honour.
    """
    evaluate = ltl_rm.GreedyReturn(float(task.discount), EVAL_HORIZON)
    if learner in ("q_learning", "crm"):
        config = ql.QLearningConfig(num_seeds=seeds, num_steps=budget, eval_every=eval_every,
                                    discount=float(task.discount),
                                    counterfactual=learner == "crm")
        out = ql.train(key, task.params, config=config, env=task.env, evaluate=evaluate,
                       counterfactual=ltl_rm.counterfactual)
        steps, scores = out.eval_steps, out.eval_return
    elif learner in ("ac", "ac_init", "ac_shaping"):
        per_update = AC_CONFIG["num_envs"] * AC_CONFIG["num_steps"]
        if isinstance(eval_every, bool) or not isinstance(eval_every, int) or eval_every < 1 \
                or eval_every % per_update:
            raise InputError(f"eval_every must be a positive multiple of {per_update} steps, got "
                             f"{eval_every!r}")
        if budget < eval_every:
            raise InputError(f"budget ({budget}) must be >= eval_every ({eval_every})")
        config = ActorCriticConfig(num_seeds=seeds, num_updates=budget // per_update,
                                   discount=float(task.discount),
                                   prior="shaping" if learner == "ac_shaping" else "init",
                                   **AC_CONFIG)
        config = dataclasses.replace(config, num_updates=config.num_updates
                                     - config.num_updates % (eval_every // per_update))
        prior = np.zeros_like(task.prior) if learner == "ac" else task.prior
        out = train_evaluated(key, task.params, prior, config=config, env=task.env,
                              evaluate=evaluate, eval_every=eval_every // per_update)
        steps, scores = out.eval_steps, out.eval_return
    else:
        raise InputError(f"unknown learner {learner!r}; choose from {list(LEARNERS)}")
    return Curve(learner, np.asarray(steps), np.asarray(scores) / float(task.optimal_return))


def steps_to_90(curve: Curve) -> np.ndarray:
    """`(seeds,)` steps until the greedy return first reaches 90% of the optimum (inf: not
    within the budget)."""
    return steps_to_fraction(curve.steps, curve.normalised, 1.0, 0.9)
