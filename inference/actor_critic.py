"""Advantage actor-critic (A2C with GAE) in JAX and optax, with a value prior for the critic.

PureJaxRL-style: `make_train(config, env, env_params)` returns `train(key)`, one `jit`, a
`lax.scan` over updates and over rollout steps, environments and seeds `vmap`ped. The
environment is passed in (gymnax-style functions in a `bcirl.models.Environment`, re-exported
here), so this module knows nothing about gridworlds or automata.

Observations are discrete indices in `[0, P)`. The actor and critic are either tables over
them (`network="tabular"`) or small MLPs on a feature matrix `features[obs]` (`"mlp"`).

A value prior `V0 (P,)` enters in one of two equivalent-in-spirit ways (Ng et al. 1999;
Wiewiora 2003):

- `prior="init"`: the critic is `V(o) = V0[o] + residual(o)` with the residual starting at
  zero, so a tabular critic starts as the table V0 and a neural critic starts at V0.
- `prior="shaping"`: the reward is shaped, `r + gamma * (1 - done) * V0(o') - V0(o)`, and the
  critic starts at zero. Shaping is potential-based, so the optimal policy is unchanged.

A zero prior is plain A2C, so with and without the prior share one compiled `train`.
The environment's `info` must have a boolean `success` field (episode ended in success).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcirl.models import Environment, InputError
from bcirl.models import _validation as v

from .learning_curves import rolling_mean_return, rolling_success_rate, steps_to_success

__all__ = ["ActorCriticConfig", "Environment", "AgentParams", "TrainState", "Transition",
           "UpdateMetrics", "TrainResult", "Kernels", "build_kernels", "make_train",
           "greedy_policy", "policy_probabilities", "rolling_success_rate", "rolling_mean_return",
           "steps_to_success"]


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig:
    """Hyperparameters (immutable).

    Attributes:
        num_seeds: independent runs, `vmap`ped inside `train`.
        num_envs: environments per run, `vmap`ped.
        num_steps: rollout length per update (the n of n-step returns).
        num_updates: gradient updates per run.
        discount: gamma in (0, 1).
        gae_lambda: GAE lambda in [0, 1].
        actor_lr, critic_lr: Adam learning rates.
        entropy_coef: weight of the entropy bonus.
        network: `"tabular"` or `"mlp"`.
        hidden: MLP hidden width (two tanh layers).
        prior: how a value prior is used, `"init"` or `"shaping"`.
    """

    num_seeds: int = 16
    num_envs: int = 64
    num_steps: int = 8
    num_updates: int = 300
    discount: float = 0.99
    gae_lambda: float = 0.9
    actor_lr: float = 0.05
    critic_lr: float = 0.5
    entropy_coef: float = 0.05
    network: str = "tabular"
    hidden: int = 64
    prior: str = "init"

    def __post_init__(self):
        # Strict types and finite numbers: a NaN learning rate passed `lr <= 0` and trained a
        # non-finite agent in silence; a count of 2.5 updates is a mistake to report.
        for name in ("num_seeds", "num_envs", "num_steps", "num_updates", "hidden"):
            v.integer_in(name, getattr(self, name), 1)
        v.real_scalar("discount", self.discount, low=0.0, high=1.0,
                      expected="lie in (0, 1)")
        v.real_scalar("gae_lambda", self.gae_lambda, low=0.0, high=1.0, open_interval=False,
                      expected="lie in [0, 1]")
        for name in ("actor_lr", "critic_lr"):
            v.real_scalar(name, getattr(self, name), low=0.0, expected="be a finite number > 0")
        v.real_scalar("entropy_coef", self.entropy_coef, low=0.0, open_interval=False,
                      expected="be a finite number >= 0")
        if self.network not in ("tabular", "mlp"):
            raise InputError(f"network must be 'tabular' or 'mlp', got {self.network!r}")
        if self.prior not in ("init", "shaping"):
            raise InputError(f"prior must be 'init' or 'shaping', got {self.prior!r}")

    @property
    def steps_per_update(self) -> int:
        """Environment steps per update and run: `num_envs * num_steps`."""
        return self.num_envs * self.num_steps


class AgentParams(NamedTuple):
    """Actor and critic: tables `(P, A)` and `(P,)`, or tuples of `(w, b)` MLP layers."""

    actor: Any
    critic: Any


class TrainState(NamedTuple):
    """One run's state: agent, optimiser states, `num_envs` environments and episode sums.

    Attributes:
        agent: `AgentParams`.
        actor_opt, critic_opt: optax states.
        env_state: batched environment state (leading axis `num_envs`).
        obs: `(num_envs,)` current observations.
        episode_return: `(num_envs,)` true return of the running episodes.
        env_steps: `()` environment steps taken so far.
    """

    agent: AgentParams
    actor_opt: Any
    critic_opt: Any
    env_state: Any
    obs: jax.Array
    episode_return: jax.Array
    env_steps: jax.Array


class Transition(NamedTuple):
    """One rollout step over the environments (each `(num_envs,)`).

    Attributes: `obs`, `action`, `reward` (the trained-on, possibly shaped reward), `done`,
    `value` (critic at `obs`), `success`, `finished_return` (true return of episodes that
    ended at this step, else 0).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    done: jax.Array
    value: jax.Array
    success: jax.Array
    finished_return: jax.Array


class UpdateMetrics(NamedTuple):
    """Per update (stacked over updates, and seeds, by `train`).

    Attributes: `env_steps` (cumulative, at the end of the update), `episodes` and
    `successes` (episodes that ended in this update's rollout), `return_sum` (their true
    returns), `success_rate`, `mean_return` (0 where no episode ended), `actor_loss`,
    `critic_loss`, `entropy`.
    """

    env_steps: jax.Array
    episodes: jax.Array
    successes: jax.Array
    return_sum: jax.Array
    success_rate: jax.Array
    mean_return: jax.Array
    actor_loss: jax.Array
    critic_loss: jax.Array
    entropy: jax.Array


class TrainResult(NamedTuple):
    """`agent`: final `AgentParams` (leading axis `num_seeds`); `metrics`: `UpdateMetrics`
    with leaves `(num_seeds, num_updates)`."""

    agent: AgentParams
    metrics: UpdateMetrics


class Kernels(NamedTuple):
    """Pure pieces of one run (no `jit`): `init(key, prior)`, `rollout_step(key, state, prior)
    -> (state, Transition)`, `learn(state, transitions, prior) -> (state, UpdateMetrics)`,
    `update(key, state, prior) -> (state, UpdateMetrics)`, `logits(agent, obs)` and
    `value(agent, obs, prior)`."""

    init: Callable[..., TrainState]
    rollout_step: Callable[..., tuple[TrainState, Transition]]
    learn: Callable[..., tuple[TrainState, UpdateMetrics]]
    update: Callable[..., tuple[TrainState, UpdateMetrics]]
    logits: Callable[..., jax.Array]
    value: Callable[..., jax.Array]


def _mlp_init(key: jax.Array, sizes: tuple[int, ...]) -> tuple:
    """Layers `(w, b)`; the last layer starts at zero (uniform policy, zero residual)."""
    keys = jax.random.split(key, len(sizes) - 1)
    layers = []
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:], strict=True)):
        scale = 0.0 if i == len(sizes) - 2 else 1.0 / np.sqrt(n_in)
        layers.append((scale * jax.random.normal(k, (n_in, n_out)), jnp.zeros(n_out)))
    return tuple(layers)


def _mlp_apply(layers: tuple, x: jax.Array) -> jax.Array:
    for w, b in layers[:-1]:
        x = jnp.tanh(x @ w + b)
    w, b = layers[-1]
    return x @ w + b


def _gae(transitions: Transition, last_value: jax.Array, discount: float, lam: float):
    """Advantages and value targets, `(T, N)` each, by a reverse `lax.scan`."""

    def back(carry, t: Transition):
        gae, next_value = carry
        live = 1.0 - t.done.astype(jnp.float32)
        delta = t.reward + discount * live * next_value - t.value
        gae = delta + discount * lam * live * gae
        return (gae, t.value), gae

    _, adv = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value), transitions,
                          reverse=True)
    return adv, adv + transitions.value


def build_kernels(config: ActorCriticConfig, env: Environment, env_params: Any) -> Kernels:
    """The pure per-run kernels for `config` on `env` (compose them, or use `make_train`).

    Raises:
        InputError: `network="mlp"` without `env.features` of shape `(P, D)`.
    """
    num_obs, num_actions = int(env.num_observations), int(env.num_actions)
    tabular = config.network == "tabular"
    if not tabular and (env.features is None or env.features.shape[0] != num_obs):
        raise InputError(f"network='mlp' needs env.features of shape ({num_obs}, D)")
    features = None if tabular else jnp.asarray(env.features, jnp.float32)
    actor_tx, critic_tx = optax.adam(config.actor_lr), optax.adam(config.critic_lr)
    gamma = config.discount

    def logits(agent: AgentParams, obs: jax.Array) -> jax.Array:
        return agent.actor[obs] if tabular else _mlp_apply(agent.actor, features[obs])

    def value(agent: AgentParams, obs: jax.Array, prior: jax.Array) -> jax.Array:
        residual = agent.critic[obs] if tabular else _mlp_apply(agent.critic, features[obs])[
            ..., 0]
        return residual + (prior[obs] if config.prior == "init" else 0.0)

    def init(key: jax.Array, prior: jax.Array) -> TrainState:
        k_actor, k_critic, k_env = jax.random.split(key, 3)
        if tabular:
            agent = AgentParams(jnp.zeros((num_obs, num_actions)), jnp.zeros(num_obs))
        else:
            d, h = features.shape[1], config.hidden
            agent = AgentParams(_mlp_init(k_actor, (d, h, h, num_actions)),
                                _mlp_init(k_critic, (d, h, h, 1)))
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_env, config.num_envs), env_params)
        return TrainState(agent, actor_tx.init(agent.actor), critic_tx.init(agent.critic),
                          env_state, obs, jnp.zeros(config.num_envs), jnp.zeros((), jnp.int32))

    def rollout_step(key: jax.Array, state: TrainState, prior: jax.Array):
        k_act, k_env = jax.random.split(key)
        action = jax.random.categorical(k_act, logits(state.agent, state.obs))
        obs, env_state, reward, done, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, config.num_envs), state.env_state, action, env_params)
        trained = reward
        if config.prior == "shaping":
            trained = reward + gamma * jnp.where(done, 0.0, prior[obs]) - prior[state.obs]
        episode_return = state.episode_return + reward
        transition = Transition(state.obs, action, trained, done,
                                value(state.agent, state.obs, prior), info.success,
                                jnp.where(done, episode_return, 0.0))
        state = state._replace(env_state=env_state, obs=obs,
                               episode_return=jnp.where(done, 0.0, episode_return),
                               env_steps=state.env_steps + config.num_envs)
        return state, transition

    def loss(agent: AgentParams, t: Transition, adv: jax.Array, target: jax.Array, prior):
        logp = jax.nn.log_softmax(logits(agent, t.obs))
        logp_a = jnp.take_along_axis(logp, t.action[..., None], axis=-1)[..., 0]
        entropy = -jnp.mean(jnp.sum(jnp.exp(logp) * logp, axis=-1))
        actor_loss = -jnp.mean(logp_a * adv)
        critic_loss = 0.5 * jnp.mean((value(agent, t.obs, prior) - target) ** 2)
        return actor_loss - config.entropy_coef * entropy + critic_loss, (
            actor_loss, critic_loss, entropy)

    def learn(state: TrainState, transitions: Transition, prior: jax.Array):
        last_value = value(state.agent, state.obs, prior)
        adv, target = _gae(transitions, last_value, gamma, config.gae_lambda)
        grads, (actor_loss, critic_loss, entropy) = jax.grad(loss, has_aux=True)(
            state.agent, transitions, adv, target, prior)
        actor_step, actor_opt = actor_tx.update(grads.actor, state.actor_opt)
        critic_step, critic_opt = critic_tx.update(grads.critic, state.critic_opt)
        agent = AgentParams(optax.apply_updates(state.agent.actor, actor_step),
                            optax.apply_updates(state.agent.critic, critic_step))
        episodes = jnp.sum(transitions.done)
        successes = jnp.sum(transitions.success)
        return_sum = jnp.sum(transitions.finished_return)
        denominator = jnp.maximum(episodes, 1)
        metrics = UpdateMetrics(state.env_steps, episodes, successes, return_sum,
                                successes / denominator, return_sum / denominator,
                                actor_loss, critic_loss, entropy)
        return state._replace(agent=agent, actor_opt=actor_opt, critic_opt=critic_opt), metrics

    def update(key: jax.Array, state: TrainState, prior: jax.Array):
        def one(s, k):
            return rollout_step(k, s, prior)

        state, transitions = jax.lax.scan(one, state, jax.random.split(key, config.num_steps))
        return learn(state, transitions, prior)

    return Kernels(init, rollout_step, learn, update, logits, value)


def make_train(config: ActorCriticConfig, env: Environment, env_params: Any,
               value_prior: Any = None) -> Callable[..., TrainResult]:
    """Build the jitted `train(key, value_prior=None) -> TrainResult` for `num_seeds` runs.

    Args:
        config: hyperparameters.
        env: the environment functions and sizes.
        env_params: its parameters pytree (closed over, shared by all runs).
        value_prior: default `(P,)` value prior V0 (zeros: no prior). `train` may be given
            another one of the same shape without recompiling.

    Returns:
        `train(key, value_prior=None)`: runs `num_seeds` independent trainings of
        `num_updates` updates each; metrics leaves are `(num_seeds, num_updates)`.

    Raises:
        InputError: a prior that is not a finite `(P,)` array.
    """
    kernels = build_kernels(config, env, env_params)
    num_obs = int(env.num_observations)

    def check(prior):
        prior = np.zeros(num_obs) if prior is None else np.asarray(prior, float)
        if prior.shape != (num_obs,) or not np.isfinite(prior).all():
            raise InputError(f"value_prior must be a finite ({num_obs},) array, got shape "
                             f"{prior.shape}")
        return jnp.asarray(prior, jnp.float32)

    default_prior = check(value_prior)

    def run(key: jax.Array, prior: jax.Array) -> TrainResult:
        k_init, k_train = jax.random.split(key)
        state = kernels.init(k_init, prior)
        state, metrics = jax.lax.scan(lambda s, k: kernels.update(k, s, prior), state,
                                      jax.random.split(k_train, config.num_updates))
        return TrainResult(state.agent, metrics)

    batched = jax.jit(jax.vmap(run, in_axes=(0, None)))

    def train(key: jax.Array, value_prior: Any = None) -> TrainResult:
        prior = default_prior if value_prior is None else check(value_prior)
        return batched(jax.random.split(key, config.num_seeds), prior)

    return train


def policy_probabilities(config: ActorCriticConfig, env: Environment, agent: AgentParams):
    """`(P, A)` action probabilities of one run's actor at every observation."""
    kernels = build_kernels(config, env, None)
    return jax.nn.softmax(kernels.logits(agent, jnp.arange(int(env.num_observations))))


def greedy_policy(config: ActorCriticConfig, env: Environment, agent: AgentParams):
    """`(P, A)` one-hot greedy policy of one run's actor."""
    probs = policy_probabilities(config, env, agent)
    return jax.nn.one_hot(jnp.argmax(probs, axis=-1), probs.shape[-1])
