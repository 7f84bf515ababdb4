"""A gymnax-style gridworld whose task is a temporal-logic specification (the thesis experiment).

The environment state is a product state: the grid cell and the automaton (DFA) state. The
automaton reads the label of the cell entered, `q' = delta[q, labels[s']]`, and starts from
`q0 = delta[initial, labels[s0]]`. Reward: `success_reward` (+10) on entering an accepting
automaton state, `sink_penalty` (-5) on entering a dead automaton state (one from which no
accepting state is reachable: for `... & G !o` specifications, entering an obstacle), and
`step_reward` (0) otherwise. The episode ends on either, or after `max_steps` steps.

Observations are discrete product indices `obs = q * S + s` in `[0, Q * S)`, so a tabular
agent indexes a `(Q * S, A)` table and a value prior `V0 (Q, S)` is `V0.reshape(-1)`.
`observation_features` gives a `(Q * S, D)` feature matrix for neural agents.

The functions follow gymnax: `reset_env(key, params)`, `step_env(key, state, action, params)`,
and the auto-resetting `step` for `vmap`ped rollouts. `EnvParams` is a pytree, so parameters
`vmap` too.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import InputError, TabularMDP

__all__ = [
    "EnvParams",
    "EnvState",
    "StepInfo",
    "make_params",
    "reset_env",
    "step_env",
    "step",
    "num_observations",
    "observation_features",
    "dead_states",
    "optimal_values",
    "success_probability",
    "policy_values",
]


class EnvParams(NamedTuple):
    """Static description of one labelled gridworld x automaton task (a pytree).

    Attributes:
        next_states: `(S, A, K)` int32 successor cells of the grid MDP.
        next_cdf: `(S, A, K)` float32 cumulative successor probabilities.
        labels: `(S,)` int32 label of each cell (bit i set iff atom i holds there).
        coords: `(S, 2)` float32 cell (row, col) scaled to [0, 1], for neural features.
        delta: `(Q, L)` int32 automaton transitions, `L = 2 ** num_atoms`.
        accepting: `(Q,)` bool accepting automaton states.
        dead: `(Q,)` bool automaton states from which acceptance is unreachable.
        initial_q: `()` int32 automaton state before the first label is read.
        start_cdf: `(S,)` float32 cumulative start-cell distribution.
        success_reward: `()` reward on entering an accepting state.
        sink_penalty: `()` reward on entering a dead state.
        step_reward: `()` reward on every other step.
        max_steps: `()` int32 episode length limit.
    """

    next_states: jax.Array
    next_cdf: jax.Array
    labels: jax.Array
    coords: jax.Array
    delta: jax.Array
    accepting: jax.Array
    dead: jax.Array
    initial_q: jax.Array
    start_cdf: jax.Array
    success_reward: jax.Array
    sink_penalty: jax.Array
    step_reward: jax.Array
    max_steps: jax.Array


class EnvState(NamedTuple):
    """Attributes: `cell`, `q` (automaton state) and `time`, each `()` int32 (or batched)."""

    cell: jax.Array
    q: jax.Array
    time: jax.Array


class StepInfo(NamedTuple):
    """Why a step ended the episode (each `()` bool): `success`, `violated`, `timeout`."""

    success: jax.Array
    violated: jax.Array
    timeout: jax.Array


def dead_states(delta, accepting) -> np.ndarray:
    """`(Q,)` bool: automaton states from which no accepting state is reachable.

    Args:
        delta: `(Q, L)` transitions.
        accepting: `(Q,)` bool.
    """
    delta, live = np.asarray(delta), np.asarray(accepting, bool).copy()
    while True:  # backward reachability; at most Q rounds
        grown = live | live[delta].any(axis=1)
        if (grown == live).all():
            return ~live
        live = grown


def make_params(
    mdp: TabularMDP,
    labels,
    delta,
    accepting,
    initial_q: int,
    *,
    width: int,
    start=None,
    success_reward: float = 10.0,
    sink_penalty: float = -5.0,
    step_reward: float = 0.0,
    max_steps: int = 100,
) -> EnvParams:
    """Build and validate `EnvParams` from a grid MDP, cell labels and a DFA.

    Args:
        mdp: the grid MDP over `S` cells (`grid_mdp`); its transitions are used, not its reward.
        labels: `(S,)` int label of each cell.
        delta: `(Q, L)` int DFA transitions (`L` a power of two covering every label).
        accepting: `(Q,)` bool.
        initial_q: the DFA's initial state (before reading the start cell's label).
        width: grid width (for the coordinate features).
        start: start cell (int) or `(S,)` start distribution; default `mdp.initial`.
        success_reward, sink_penalty, step_reward: the rewards.
        max_steps: episode length limit (>= 1).

    Raises:
        InputError: on shapes that do not fit together, labels outside the DFA's alphabet, a
            start cell whose automaton state is already accepting or dead, or `max_steps < 1`.
    """
    num_cells = mdp.num_states
    labels = np.asarray(labels)
    delta = np.asarray(delta)
    accepting = np.asarray(accepting, bool)
    if labels.shape != (num_cells,) or not np.issubdtype(labels.dtype, np.integer):
        raise InputError(f"labels must be ({num_cells},) integers, got {labels.shape}")
    if delta.ndim != 2 or accepting.shape != (delta.shape[0],):
        raise InputError(f"delta (Q, L) {delta.shape} and accepting (Q,) {accepting.shape} "
                         "do not fit together")
    if ((delta < 0) | (delta >= delta.shape[0])).any():
        raise InputError("delta holds automaton states outside [0, Q)")
    if labels.min() < 0 or labels.max() >= delta.shape[1]:
        raise InputError(f"labels must lie in [0, {delta.shape[1]}), the DFA's alphabet")
    if not 0 <= int(initial_q) < delta.shape[0]:
        raise InputError(f"initial_q {initial_q} outside [0, {delta.shape[0]})")
    if int(max_steps) < 1:
        raise InputError(f"max_steps must be >= 1, got {max_steps}")
    if start is None:
        start = np.asarray(mdp.initial)
    elif np.ndim(start) == 0:
        if not 0 <= int(start) < num_cells:
            raise InputError(f"start cell {start} outside [0, {num_cells})")
        start = np.eye(num_cells)[int(start)]
    start = np.asarray(start, float)
    if start.shape != (num_cells,) or (start < 0).any() or abs(start.sum() - 1) > 1e-6:
        raise InputError(f"start must be a cell or a ({num_cells},) distribution")
    dead = dead_states(delta, accepting)
    cells = np.flatnonzero(start > 0)
    q_start = delta[int(initial_q), labels[cells]]
    if accepting[q_start].any():
        raise InputError(f"the specification is already satisfied in start cell "
                         f"{int(cells[accepting[q_start]][0])}; nothing is left to learn")
    if dead[q_start].any():
        raise InputError(f"start cell {int(cells[dead[q_start]][0])} already violates the "
                         "specification (e.g. an obstacle); start the agent elsewhere")
    rows, cols = np.divmod(np.arange(num_cells), width)
    height = max(int(rows.max()), 1)
    coords = np.stack([rows / height, cols / max(width - 1, 1)], axis=1)
    f32 = jnp.float32
    return EnvParams(
        next_states=jnp.asarray(mdp.next_states, jnp.int32),
        next_cdf=jnp.asarray(np.cumsum(np.asarray(mdp.next_probs), axis=-1), f32),
        labels=jnp.asarray(labels, jnp.int32),
        coords=jnp.asarray(coords, f32),
        delta=jnp.asarray(delta, jnp.int32),
        accepting=jnp.asarray(accepting),
        dead=jnp.asarray(dead),
        initial_q=jnp.asarray(int(initial_q), jnp.int32),
        start_cdf=jnp.asarray(np.cumsum(start), f32),
        success_reward=jnp.asarray(success_reward, f32),
        sink_penalty=jnp.asarray(sink_penalty, f32),
        step_reward=jnp.asarray(step_reward, f32),
        max_steps=jnp.asarray(int(max_steps), jnp.int32),
    )


def num_observations(params: EnvParams) -> int:
    """`Q * S`, the number of discrete observations (static)."""
    return params.delta.shape[0] * params.labels.shape[0]


def _observe(state: EnvState, params: EnvParams) -> jax.Array:
    return state.q * params.labels.shape[0] + state.cell


def _draw(key: jax.Array, cdf: jax.Array) -> jax.Array:
    """Index drawn from the last axis of a cumulative distribution `cdf`."""
    u = jax.random.uniform(key, (), cdf.dtype)
    return jnp.minimum(jnp.sum(u >= cdf), cdf.shape[-1] - 1).astype(jnp.int32)


def reset_env(key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """Draw a start cell; the automaton reads its label.

    Returns:
        `(obs, state)`: `obs ()` int32 product index and the `EnvState`.
    """
    cell = _draw(key, params.start_cdf)
    q = params.delta[params.initial_q, params.labels[cell]]
    state = EnvState(cell, q, jnp.zeros((), jnp.int32))
    return _observe(state, params), state


def step_env(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, StepInfo]:
    """One move of the agent and one automaton transition (no reset).

    Args:
        key: PRNG key (for slip).
        state: current `EnvState`.
        action: `()` int in [0, A).
        params: `EnvParams`.

    Returns:
        `(obs, state, reward, done, info)`: next observation `()` int32, next state, reward
        `()` float32, `done ()` bool and a `StepInfo`.
    """
    k = _draw(key, params.next_cdf[state.cell, action])
    cell = params.next_states[state.cell, action, k]
    q = params.delta[state.q, params.labels[cell]]
    time = state.time + 1
    success, violated = params.accepting[q], params.dead[q]
    timeout = (time >= params.max_steps) & ~success & ~violated
    reward = jnp.where(success, params.success_reward,
                       jnp.where(violated, params.sink_penalty, params.step_reward))
    new_state = EnvState(cell, q, time)
    info = StepInfo(success, violated, timeout)
    return _observe(new_state, params), new_state, reward, success | violated | timeout, info


def step(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, StepInfo]:
    """`step_env`, then a fresh `reset_env` wherever the episode ended (gymnax auto-reset).

    Returns the same as `step_env`, except that `obs` and `state` are the reset ones where
    `done` (reward, done and info still describe the step taken).
    """
    key_step, key_reset = jax.random.split(key)
    obs, new_state, reward, done, info = step_env(key_step, state, action, params)
    obs_reset, state_reset = reset_env(key_reset, params)
    new_state = jax.tree.map(lambda a, b: jnp.where(done, a, b), state_reset, new_state)
    return jnp.where(done, obs_reset, obs), new_state, reward, done, info


def observation_features(params: EnvParams) -> jax.Array:
    """`(Q * S, S + 2 + Q)` features per observation: cell one-hot, coordinates, DFA one-hot."""
    num_q, num_cells = params.delta.shape[0], params.labels.shape[0]
    q, cell = jnp.divmod(jnp.arange(num_q * num_cells), num_cells)
    return jnp.concatenate([jax.nn.one_hot(cell, num_cells), params.coords[cell],
                            jax.nn.one_hot(q, num_q)], axis=1)


def _product_successors(params: EnvParams):
    """Successor product indices `(Q*S, A, K)`, probabilities, rewards and ends, by entry."""
    num_cells = params.labels.shape[0]
    probs = jnp.diff(params.next_cdf, axis=-1, prepend=0.0)  # (S, A, K)
    q_next = params.delta[:, params.labels[params.next_states]]  # (Q, S, A, K)
    obs_next = q_next * num_cells + params.next_states[None]
    reward = jnp.where(params.accepting[q_next], params.success_reward,
                       jnp.where(params.dead[q_next], params.sink_penalty, params.step_reward))
    ends = params.accepting[q_next] | params.dead[q_next]
    flat = (-1,) + obs_next.shape[2:]
    return (obs_next.reshape(flat), jnp.broadcast_to(probs, q_next.shape).reshape(flat),
            reward.reshape(flat), ends.reshape(flat))


def optimal_values(params: EnvParams, discount: float, iterations: int = 500) -> jax.Array:
    """Optimal discounted values `(Q, S)` of the product task without the time limit.

    Hard value iteration on the product: `V(p) = max_a sum_k P_k (r_k + discount (1 - end_k)
    V(p'_k))`; values of accepting and dead product states are 0 (the episode has ended).
    """
    nxt, probs, reward, ends = _product_successors(params)

    def backup(v, _):
        q = jnp.sum(probs * (reward + discount * jnp.where(ends, 0.0, v[nxt])), axis=-1)
        return q.max(axis=-1), None

    v, _ = jax.lax.scan(backup, jnp.zeros(nxt.shape[0]), None, length=iterations)
    return v.reshape(params.delta.shape[0], -1)


def policy_values(params: EnvParams, policy: jax.Array, discount: float,
                  iterations: int = 1000) -> jax.Array:
    """Discounted values `(Q, S)` of `policy (Q * S, A)` without the time limit (as
    `optimal_values`, with the policy's average in place of the max)."""
    nxt, probs, reward, ends = _product_successors(params)

    def backup(v, _):
        q = jnp.sum(probs * (reward + discount * jnp.where(ends, 0.0, v[nxt])), axis=-1)
        return jnp.sum(policy * q, axis=-1), None

    v, _ = jax.lax.scan(backup, jnp.zeros(nxt.shape[0]), None, length=iterations)
    return v.reshape(params.delta.shape[0], -1)


def success_probability(params: EnvParams, policy: jax.Array) -> jax.Array:
    """Exact probability that `policy` satisfies the specification within `max_steps`.

    Args:
        params: `EnvParams`.
        policy: `(Q * S, A)` action probabilities per observation.

    Returns:
        `()` probability, averaged over the start distribution. Not for `jit` over `params`
        (`max_steps` sets the loop length).
    """
    nxt, probs, _, ends = _product_successors(params)
    num_obs = nxt.shape[0]
    acc = params.accepting[nxt // params.labels.shape[0]]
    weight = policy[:, :, None] * probs  # (P, A, K)
    start = jnp.diff(params.start_cdf, prepend=0.0)
    q0 = params.delta[params.initial_q, params.labels]
    dist = jnp.zeros(num_obs).at[q0 * params.labels.shape[0] + jnp.arange(start.shape[0])].add(
        start)

    def advance(carry, _):
        d, won = carry
        flow = d[:, None, None] * weight
        won = won + jnp.sum(jnp.where(acc, flow, 0.0))
        d = jnp.zeros(num_obs).at[nxt.reshape(-1)].add(jnp.where(ends, 0.0, flow).reshape(-1))
        return (d, won), None

    (_, won), _ = jax.lax.scan(advance, (dist, jnp.zeros(())), None,
                                 length=int(params.max_steps))
    return won
