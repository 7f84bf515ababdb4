"""Tabular Q-learning on a product task, plain or with counterfactual experience (CRM).

The baselines of the reward-machine papers (Toro Icarte et al. 2018, 2022): one environment
per run, epsilon-greedy with random tie-breaking, a constant learning rate and optimistic
initial values (their defaults: lr 0.1, epsilon 0.1, gamma 0.9, q_init 2). *Cross-product*
Q-learning learns `Q(q * S + s, a)` from the experience it has. *CRM* (counterfactual
reasoning about reward machines) updates, after every real step, every machine state q
with the experience the step would have given in q (`counterfactual(params, obs, info)`,
e.g. `bcirl.tasks.ltl_rm.counterfactual`), so one step trains all `Q` rows of a cell.

All pure JAX: `build_kernels(config, env, counterfactual)` gives `init(key, params)` and
`step(key, state, params) -> (state, StepInfo)`; `train` (jitted at module level, static in the
config and the functions) runs `num_seeds` runs `vmap`ped, `lax.scan` over steps, and every
`eval_every` steps scores the greedy policy with `evaluate(params, actions (P,)) -> ()`.

The environment's `info` needs `entered` (the observation entered, before any auto-reset)
and `timeout` (the episode was cut by the time limit: bootstrap through it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Environment, InputError
from bcirl.models import _validation as v

__all__ = ["QLearningConfig", "QState", "QStepInfo", "QResult", "QKernels", "build_kernels",
           "train"]


@dataclasses.dataclass(frozen=True)
class QLearningConfig:
    """Hyperparameters (immutable, hashable: a static argument of `train`).

    Attributes:
        num_seeds: independent runs, `vmap`ped.
        num_steps: environment steps per run (rounded down to a multiple of `eval_every`).
        eval_every: steps between greedy evaluations.
        learning_rate: constant step size in (0, 1].
        epsilon: exploration probability in [0, 1].
        discount: gamma in (0, 1).
        q_init: initial value of every Q entry (optimism drives exploration).
        counterfactual: learn from every machine state's view of each step (CRM).
    """

    num_seeds: int = 16
    num_steps: int = 100_000
    eval_every: int = 1_000
    learning_rate: float = 0.1
    epsilon: float = 0.1
    discount: float = 0.9
    q_init: float = 2.0
    counterfactual: bool = False

    def __post_init__(self):
        # Strict types and finite numbers (a NaN q_init trained in silence to scores of 0).
        for name in ("num_seeds", "num_steps", "eval_every"):
            v.integer_in(name, getattr(self, name), 1)
        if self.num_steps < self.eval_every:
            raise InputError(f"num_steps ({self.num_steps}) must be >= eval_every "
                             f"({self.eval_every})")
        v.real_scalar("learning_rate", self.learning_rate, low=0.0, expected="lie in (0, 1]")
        if self.learning_rate > 1.0:
            raise InputError(f"learning_rate must lie in (0, 1], got {self.learning_rate}")
        v.real_scalar("epsilon", self.epsilon, low=0.0, high=1.0, open_interval=False,
                      expected="lie in [0, 1]")
        v.real_scalar("discount", self.discount, low=0.0, high=1.0, expected="lie in (0, 1)")
        v.real_scalar("q_init", self.q_init)
        if not isinstance(self.counterfactual, bool | np.bool_):
            raise InputError(f"counterfactual must be True or False, got {self.counterfactual!r}")

    @property
    def num_evals(self) -> int:
        return self.num_steps // self.eval_every


class QState(NamedTuple):
    """One run: `q (P, A)` values, the environment state, `obs ()` and `steps ()`."""

    q: jax.Array
    env_state: Any
    obs: jax.Array
    steps: jax.Array


class QStepInfo(NamedTuple):
    """Per step (each `()`): the experience `obs`, `action`, `reward`, `entered` (the
    observation entered, before any reset), `done`, `timeout`, `success`, and `updates`
    (Q entries changed)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    entered: jax.Array
    done: jax.Array
    timeout: jax.Array
    success: jax.Array
    updates: jax.Array


class QResult(NamedTuple):
    """`q (seeds, P, A)` final values; `eval_steps (E,)`; `eval_return (seeds, E)` greedy
    returns after each `eval_every` steps; `episodes (seeds,)` and `successes (seeds,)`
    counted during training."""

    q: jax.Array
    eval_steps: jax.Array
    eval_return: jax.Array
    episodes: jax.Array
    successes: jax.Array


class QKernels(NamedTuple):
    """`init(key, params) -> QState`, `step(key, state, params) -> (QState, QStepInfo)`."""

    init: Callable[..., QState]
    step: Callable[..., tuple[QState, QStepInfo]]


def _greedy(key: jax.Array, values: jax.Array) -> jax.Array:
    """An action of maximal value, ties broken uniformly at random."""
    best = values >= jnp.max(values)
    return jax.random.categorical(key, jnp.where(best, 0.0, -jnp.inf))


def build_kernels(config: QLearningConfig, env: Environment,
                  counterfactual: Callable | None = None) -> QKernels:
    """The pure kernels of one run.

    Raises:
        InputError: `config.counterfactual` without a `counterfactual` function.
    """
    if config.counterfactual and counterfactual is None:
        raise InputError("counterfactual=True needs a counterfactual(params, obs, info) "
                         "function (e.g. bcirl.tasks.ltl_rm.counterfactual)")
    num_obs, num_actions = int(env.num_observations), int(env.num_actions)
    gamma, lr = config.discount, config.learning_rate

    def init(key: jax.Array, params: Any) -> QState:
        obs, env_state = env.reset(key, params)
        return QState(jnp.full((num_obs, num_actions), config.q_init, jnp.float32),
                      env_state, obs, jnp.zeros((), jnp.int32))

    def step(key: jax.Array, state: QState, params: Any) -> tuple[QState, QStepInfo]:
        k_explore, k_random, k_greedy, k_env = jax.random.split(key, 4)
        q = state.q
        explore = jax.random.uniform(k_explore) < config.epsilon
        action = jnp.where(explore, jax.random.randint(k_random, (), 0, num_actions),
                           _greedy(k_greedy, q[state.obs]))
        obs, env_state, reward, done, info = env.step(k_env, state.env_state, action, params)
        if config.counterfactual:
            cf = counterfactual(params, state.obs, info)
            target = cf.reward + gamma * jnp.where(cf.terminal, 0.0,
                                                   jnp.max(q[cf.next_obs], axis=-1))
            change = jnp.where(cf.valid, lr * (target - q[cf.obs, action]), 0.0)
            q = q.at[cf.obs, action].add(change)
            updates = jnp.sum(cf.valid)
        else:
            terminal = done & ~info.timeout
            target = reward + gamma * jnp.where(terminal, 0.0, jnp.max(q[info.entered]))
            q = q.at[state.obs, action].add(lr * (target - q[state.obs, action]))
            updates = jnp.ones((), jnp.int32)
        new_state = QState(q, env_state, obs, state.steps + 1)
        return new_state, QStepInfo(state.obs, action, reward, info.entered, done,
                                    info.timeout, info.success, updates)

    return QKernels(init, step)


@partial(jax.jit, static_argnames=("config", "env", "evaluate", "counterfactual"))
def train(key: jax.Array, params: Any, *, config: QLearningConfig, env: Environment,
          evaluate: Callable, counterfactual: Callable | None = None) -> QResult:
    """Run `config.num_seeds` Q-learning runs side by side and score their greedy policies.

    Args:
        key: PRNG key (split into one per run).
        params: the environment parameters (traced: other tasks of the same shapes reuse
            the compiled program).
        config: hyperparameters (static).
        env: the environment (static: hashable, so `features` must be None).
        evaluate: `(params, actions (P,) int) -> ()` score of a deterministic policy.
        counterfactual: `(params, obs, info) -> ` per-machine-state experiences (`obs`,
            `next_obs`, `reward`, `terminal`, `valid`, each `(Q,)`), for CRM.

    Returns:
        A `QResult`.
    """
    kernels = build_kernels(config, env, counterfactual)

    def run(key):
        k_init, k_train = jax.random.split(key)
        state = kernels.init(k_init, params)

        def chunk(state, k):
            def one(s, kk):
                return kernels.step(kk, s, params)

            state, infos = jax.lax.scan(one, state, jax.random.split(k, config.eval_every))
            score = evaluate(params, jnp.argmax(state.q, axis=-1))
            return state, (score, jnp.sum(infos.done), jnp.sum(infos.success))

        state, (scores, episodes, successes) = jax.lax.scan(
            chunk, state, jax.random.split(k_train, config.num_evals))
        return state.q, scores, jnp.sum(episodes), jnp.sum(successes)

    q, scores, episodes, successes = jax.vmap(run)(jax.random.split(key, config.num_seeds))
    steps = (jnp.arange(config.num_evals) + 1) * config.eval_every
    return QResult(q, steps, scores, episodes, successes)
