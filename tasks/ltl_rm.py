"""Reward-machine views of an LTL-gridworld task, pure JAX: counterfactual experience and
exact evaluation of a deterministic policy.

An LTL-gridworld task (`ltl_gridworld.EnvParams`) is a reward machine in the sense of Toro
Icarte et al.: the automaton state q is the machine state, and the reward depends on the
transition `q -> q'` it makes on the letter of the cell entered. Counterfactual reasoning
(CRM) uses this: one real step `(s, a, s')` is a valid experience `((q, s), a, r(q, q'),
(q', s'))` for *every* non-terminal machine state q, since the grid move does not depend on
q. `counterfactual` returns all of them; `bcirl.inference.q_learning` learns from them.

`greedy_return` evaluates a deterministic policy exactly: the discounted return from the
start distribution within a horizon, by propagating the state distribution (`lax.scan`), so
it runs inside a learner's `jit` (unlike `ltl_gridworld.policy_values`, built in NumPy).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .ltl_gridworld import EnvParams, StepInfo

__all__ = ["Counterfactual", "counterfactual", "greedy_return", "GreedyReturn"]


class Counterfactual(NamedTuple):
    """One real step seen from every machine state (each `(Q,)`).

    Attributes:
        obs: `q * S + s`, the observation acted in, had the machine been in q.
        next_obs: `q' * S + s'`, the observation entered.
        reward: `r(q, q')`: success reward on entering an accepting q', the penalty on
            entering a dead q', the step reward otherwise.
        terminal: whether q' ends the episode (accepting or dead).
        valid: whether q is a state the episode can act in (neither accepting nor dead).
    """

    obs: jax.Array
    next_obs: jax.Array
    reward: jax.Array
    terminal: jax.Array
    valid: jax.Array


def _entering(params: EnvParams, q_next: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The reward of entering automaton states `q_next` and whether they end the episode."""
    reward = jnp.where(params.accepting[q_next], params.success_reward,
                       jnp.where(params.dead[q_next], params.sink_penalty, params.step_reward))
    return reward, params.accepting[q_next] | params.dead[q_next]


def counterfactual(params: EnvParams, obs: jax.Array, info: StepInfo) -> Counterfactual:
    """The real step from observation `obs` (entering `info.entered`) for every machine state.

    Args:
        params: the task.
        obs: `()` int, the observation the action was taken in.
        info: the step's `StepInfo` (its `entered` observation, before any reset).

    Returns:
        A `Counterfactual` with `(Q,)` leaves; the real experience is row `obs // S`.
    """
    num_cells = params.labels.shape[0]
    q = jnp.arange(params.delta.shape[0])
    cell, cell_next = obs % num_cells, info.entered % num_cells
    q_next = params.delta[q, params.labels[cell_next]]
    reward, terminal = _entering(params, q_next)
    valid = ~(params.accepting[q] | params.dead[q])
    return Counterfactual(q * num_cells + cell, q_next * num_cells + cell_next, reward,
                          terminal, valid)


def greedy_return(params: EnvParams, actions: jax.Array, discount: float,
                  horizon: int) -> jax.Array:
    """Expected discounted return of the deterministic policy `actions` from the start.

    Args:
        params: the task.
        actions: `(Q * S,)` int, the action taken at every observation.
        discount: gamma.
        horizon: steps to follow the policy (static; e.g. the episode limit).

    Returns:
        `()` float32, `E[sum_t gamma^t r_{t+1}]` over at most `horizon` steps.
    """
    num_q, num_cells = params.delta.shape[0], params.labels.shape[0]
    p = jnp.arange(num_q * num_cells)
    q, cell = p // num_cells, p % num_cells
    succ = params.next_states[cell, actions]  # (P, K)
    probs = jnp.diff(params.next_cdf[cell, actions], axis=-1, prepend=0.0)
    q_next = params.delta[q[:, None], params.labels[succ]]
    reward, terminal = _entering(params, q_next)
    target = q_next * num_cells + succ
    step_reward = jnp.sum(probs * reward, axis=-1)  # (P,)
    flow = probs * ~terminal
    start = jnp.diff(params.start_cdf, prepend=0.0)
    q0 = params.delta[params.initial_q, params.labels]
    mass = jnp.zeros(num_q * num_cells).at[q0 * num_cells + jnp.arange(num_cells)].add(start)

    def one(carry, _):
        mass, weight, total = carry
        total = total + weight * jnp.sum(mass * step_reward)
        mass = jnp.zeros_like(mass).at[target.reshape(-1)].add(
            (mass[:, None] * flow).reshape(-1))
        return (mass, weight * discount, total), None

    init = (mass, jnp.ones(()), jnp.zeros(()))
    (_, _, total), _ = jax.lax.scan(one, init, None, length=horizon)
    return total


@dataclasses.dataclass(frozen=True)
class GreedyReturn:
    """`greedy_return` with its discount and horizon bound: a hashable
    `(params, actions) -> ()` evaluator for the learners' jitted `train` functions."""

    discount: float
    horizon: int

    def __call__(self, params: EnvParams, actions: jax.Array) -> jax.Array:
        return greedy_return(params, actions, self.discount, self.horizon)
