"""A gymnax-style gridworld whose task is a temporal-logic specification (the thesis experiment).

The environment state is a product state: the grid cell and the automaton (DFA) state. The
automaton reads the letter of the cell entered, `q' = delta[q, labels[s']]`, and starts from
`q0 = delta[initial, labels[s0]]`. `labels` are letter ids, columns of the automaton table
`delta (Q, L)`: the atom valuations themselves for a full table (`dfa.delta`, at most 16
atoms), or positions in `letters` for `dfa.table(letters)` with `letters, ids =
ltl.alphabet(valuations)`, which stays small whatever the number of atoms.

Reward: `success_reward` (+10) on entering an accepting automaton state, `sink_penalty` (-5)
on entering a dead automaton state (one from which no accepting state is reachable: for
`... & G !o` specifications, entering an obstacle), and `step_reward` (0) otherwise. The
episode ends on either, or after `max_steps` steps.

Observations are discrete product indices `obs = q * S + s` in `[0, Q * S)`, so a tabular
agent indexes a `(Q * S, A)` table and a value prior `V0 (Q, S)` is `V0.reshape(-1)`.
`observation_features` gives a `(Q * S, D)` feature matrix for neural agents.

The functions follow gymnax: `reset_env(key, params)`, `step_env(key, state, action, params)`,
and the auto-resetting `step` for `vmap`ped rollouts; `environment(params)` bundles them as a
`bcirl.models.Environment` for RL learners. `EnvParams` is a pytree, so parameters `vmap` too.

For evaluation, `optimal_values`, `policy_values` and `success_probability` solve the task
exactly on its product MDP (`bcirl.tasks.ltl.table_product_mdp`) with `bcirl.models`' value
iteration and expected returns.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import Environment, InputError, TabularMDP, expected_return, value_iteration

from .ltl import table_product_mdp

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
    "environment",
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
        labels: `(S,)` int32 letter id of each cell (a column of `delta`).
        coords: `(S, 2)` float32 cell (row, col) scaled to [0, 1], for neural features.
        delta: `(Q, L)` int32 automaton transitions over the L letters.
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
    """Why a step ended the episode (each `()` bool): `success`, `violated`, `timeout`; and
    `entered`, the `()` int32 observation the step entered (before any auto-reset), which
    counterfactual learners need (`bcirl.tasks.ltl_rm`)."""

    success: jax.Array
    violated: jax.Array
    timeout: jax.Array
    entered: jax.Array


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
        labels: `(S,)` int letter id of each cell, in `[0, L)`.
        delta: `(Q, L)` int DFA transitions over the letters (`dfa.table(letters)`, or
            `dfa.delta` with the valuations as ids).
        accepting: `(Q,)` bool.
        initial_q: the DFA's initial state (before reading the start cell's label).
        width: grid width (for the coordinate features).
        start: start cell (int) or `(S,)` start distribution; default `mdp.initial`.
        success_reward, sink_penalty, step_reward: the rewards.
        max_steps: episode length limit (>= 1).

    Raises:
        InputError: on shapes that do not fit together, labels outside the DFA's alphabet,
            a start cell whose automaton state is
            already accepting or dead, or `max_steps < 1`.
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
        cell, start = int(start), np.zeros(num_cells)  # one-hot (np.eye would be S x S)
        start[cell] = 1.0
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
    obs = _observe(new_state, params)
    info = StepInfo(success, violated, timeout, obs)
    return obs, new_state, reward, success | violated | timeout, info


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


def environment(params: EnvParams) -> Environment:
    """The task as a `bcirl.models.Environment` (auto-resetting `step`, observation features),
    for any learner that takes one, e.g. `bcirl.inference.actor_critic.make_train`."""
    return Environment(reset_env, step, num_observations(params), params.next_states.shape[1],
                       observation_features(params))


def _product_mdp(params: EnvParams, *, discount: float | None = None) -> TabularMDP:
    """The task as a `TabularMDP` over the observations `q * S + s`, by `ltl.product_mdp`.

    Accepting and dead product states are terminal; the start distribution is the
    environment's. Discounted by `discount`, else with the horizon `max_steps`.
    """
    num_cells = params.labels.shape[0]
    grid = TabularMDP(params.next_states, np.diff(np.asarray(params.next_cdf), prepend=0.0),
                      np.diff(np.asarray(params.start_cdf), prepend=0.0),
                      np.zeros(num_cells, bool), discount=discount,
                      horizon=int(params.max_steps) if discount is None else None)
    stop = np.asarray(params.accepting) | np.asarray(params.dead)
    return table_product_mdp(grid, np.asarray(params.labels), np.asarray(params.delta),
                             np.asarray(params.accepting), int(params.initial_q), stop)


def _product_successors(params: EnvParams, mdp: TabularMDP | None = None):
    """Successor observations `(Q*S, A, K)` of the product task (`mdp`, default
    `_product_mdp(params)`), their probabilities, the reward of entering each and whether
    entering it ends the episode."""
    mdp = _product_mdp(params) if mdp is None else mdp
    q_next = mdp.next_states // params.labels.shape[0]
    reward = jnp.where(params.accepting[q_next], params.success_reward,
                       jnp.where(params.dead[q_next], params.sink_penalty, params.step_reward))
    return mdp.next_states, mdp.next_probs, reward, mdp.terminal[mdp.next_states]


def _task(params: EnvParams, *, discount: float | None = None):
    """`(mdp, reward)`: the product task and its reward `(Q*S, A)`, the expected reward of the
    step taken (0 in terminal product states: the episode has ended there)."""
    mdp = _product_mdp(params, discount=discount)
    _, probs, reward, _ = _product_successors(params, mdp)
    return mdp, jnp.where(mdp.terminal[:, None], 0.0, jnp.sum(probs * reward, axis=-1))


def _check_policy(policy, mdp: TabularMDP, dtype) -> jax.Array:
    policy = jnp.asarray(policy, dtype)
    if policy.shape != (mdp.num_states, mdp.num_actions):
        raise InputError(f"policy must have shape (Q * S, A) = ({mdp.num_states}, "
                         f"{mdp.num_actions}), got {policy.shape}")
    return policy


def optimal_values(params: EnvParams, discount: float, *, tol: float = 1e-6) -> jax.Array:
    """Optimal discounted values `(Q, S)` of the product task without the time limit.

    `models.value_iteration` on the product MDP: `V(p) = max_a sum_k P_k (r_k + discount
    (1 - end_k) V(p'_k))`, where `r_k` is the reward of entering `p'_k`; values of accepting and
    dead product states are 0 (the episode has ended). Not for `jit` over `params` (the
    product is built in NumPy).

    Args:
        params: `EnvParams`.
        discount: in (0, 1).
        tol: relative tolerance of value iteration.
    """
    mdp, reward = _task(params, discount=discount)
    return value_iteration(mdp, reward, tol=tol).v.reshape(params.delta.shape[0], -1)


def policy_values(params: EnvParams, policy: jax.Array, discount: float, *,
                  tol: float = 1e-6) -> jax.Array:
    """Discounted values `(Q, S)` of `policy (Q * S, A)` without the time limit (as
    `optimal_values`, with the policy's average in place of the max: value iteration on the
    one-action MDP the policy induces).

    Raises:
        InputError: a `policy` of the wrong shape, or whose rows are not distributions over
            the actions (reported as the induced MDP's `next_probs`).
    """
    mdp, reward = _task(params, discount=discount)
    policy = _check_policy(policy, mdp, reward.dtype)
    flat = (mdp.num_states, 1, -1)
    induced = TabularMDP(mdp.next_states.reshape(flat),
                         (policy[:, :, None] * mdp.next_probs).reshape(flat), mdp.initial,
                         mdp.terminal, discount=discount)
    values = value_iteration(induced, jnp.sum(policy * reward, axis=-1)[:, None], tol=tol).v
    return values.reshape(params.delta.shape[0], -1)


def success_probability(params: EnvParams, policy: jax.Array) -> jax.Array:
    """Exact probability that `policy` satisfies the specification within `max_steps`.

    The expected return (`models.expected_return`) of the product task over the horizon
    `max_steps` with reward 1 on entering an accepting state and 0 otherwise.

    Args:
        params: `EnvParams`.
        policy: `(Q * S, A)` action probabilities per observation.

    Returns:
        `()` probability, averaged over the start distribution. Not for `jit` over `params`
        (`max_steps` sets the horizon).

    Raises:
        InputError: a `policy` of the wrong shape.
    """
    one, zero = jnp.ones_like(params.success_reward), jnp.zeros_like(params.success_reward)
    mdp, reward = _task(params._replace(success_reward=one, sink_penalty=zero, step_reward=zero))
    return expected_return(mdp, reward, _check_policy(policy, mdp, reward.dtype))
