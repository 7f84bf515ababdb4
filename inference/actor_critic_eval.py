"""The actor-critic with its greedy policy scored during training (for learning curves that
compare with other learners on one scale, e.g. `bcirl.inference.q_learning`).

`train_evaluated` composes `actor_critic.build_kernels` by hand: a `lax.scan` over chunks of
`eval_every` updates, each followed by `evaluate(params, actions (P,))` of the greedy actor,
the `num_seeds` runs `vmap`ped. It draws its keys as `make_train` does (one key per update
from the run's training key), so with the same key its updates are `make_train`'s. It is
jitted at module level, static in the configuration and the functions, so a second call
with other parameters or another prior of the same shapes compiles nothing. Tabular networks
only (the environment must be hashable, so its `features` must be None).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Environment, InputError

from .actor_critic import ActorCriticConfig, AgentParams, UpdateMetrics, build_kernels

__all__ = ["EvaluatedResult", "train_evaluated"]


class EvaluatedResult(NamedTuple):
    """`eval_steps (E,)` environment steps per run at each evaluation; `eval_return (seeds,
    E)` the greedy scores; `metrics`: the `UpdateMetrics` with leaves `(seeds, U)`; `agent`:
    the final `AgentParams` (leading axis seeds)."""

    eval_steps: jax.Array
    eval_return: jax.Array
    metrics: UpdateMetrics
    agent: AgentParams


def _check(config: ActorCriticConfig, eval_every: int) -> None:
    if config.network != "tabular":
        raise InputError("train_evaluated supports network='tabular' only")
    if isinstance(eval_every, bool) or not isinstance(eval_every, int | np.integer) or not (
            1 <= eval_every <= config.num_updates) or config.num_updates % eval_every:
        # a remainder was dropped in silence: 5 updates at eval_every 2 ran 4
        raise InputError(f"eval_every must be an integer in [1, num_updates = "
                         f"{config.num_updates}] that divides num_updates, got {eval_every!r}")


@partial(jax.jit, static_argnames=("config", "env", "evaluate", "eval_every"))
def _train(key, params, prior, *, config, env, evaluate, eval_every):
    kernels = build_kernels(config, env, params)
    num_evals = config.num_updates // eval_every
    observations = jnp.arange(int(env.num_observations))

    def run(key):
        k_init, k_train = jax.random.split(key)  # the keys of make_train's run, so the
        state = kernels.init(k_init, prior)      # updates are the same as make_train's
        keys = jax.random.split(k_train, config.num_updates)[:num_evals * eval_every]

        def chunk(state, ks):
            state, metrics = jax.lax.scan(lambda s, kk: kernels.update(kk, s, prior), state, ks)
            actions = jnp.argmax(kernels.logits(state.agent, observations), axis=-1)
            return state, (evaluate(params, actions), metrics)

        state, (scores, metrics) = jax.lax.scan(
            chunk, state, keys.reshape(num_evals, eval_every, *keys.shape[1:]))
        return scores, jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), metrics), state.agent

    scores, metrics, agent = jax.vmap(run)(jax.random.split(key, config.num_seeds))
    steps = (jnp.arange(num_evals) + 1) * eval_every * config.steps_per_update
    return EvaluatedResult(steps, scores, metrics, agent)


def train_evaluated(key: jax.Array, params: Any, prior: jax.Array, *,
                    config: ActorCriticConfig, env: Environment, evaluate: Callable,
                    eval_every: int) -> EvaluatedResult:
    """Train `config.num_seeds` actor-critic runs, scoring the greedy actor every
    `eval_every` updates (`num_updates // eval_every` evaluations).

    Args:
        key: PRNG key.
        params: the environment parameters (traced).
        prior: `(P,)` value prior V0 (zeros: no prior), used as `config.prior` says.
        config: hyperparameters (static; `network="tabular"`).
        env: the environment (static, `features` None).
        evaluate: `(params, actions (P,) int) -> ()`, hashable (static).
        eval_every: updates between evaluations.

    Raises:
        InputError: a non-tabular network, `eval_every` out of range, or a prior of the
            wrong shape.
    """
    _check(config, eval_every)
    prior = jnp.asarray(prior, jnp.float32)
    if prior.shape != (int(env.num_observations),):
        raise InputError(f"prior must have shape ({int(env.num_observations)},), got "
                         f"{prior.shape}")
    return _train(key, params, prior, config=config, env=env, evaluate=evaluate,
                  eval_every=int(eval_every))
