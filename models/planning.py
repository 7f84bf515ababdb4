"""Hard (max) value iteration: optimal values and greedy policies, for evaluation (EVD) and
for reach-avoid sub-tasks."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import _arguments as args
from . import _validation as checks
from .mdp import TabularMDP
from .soft_bellman import (
    _continuation,
    _only_available,
    as_state_action_reward,
    default_max_iterations,
    expected_next_value,
    solve_fixed_point,
)

__all__ = ["OptimalSolution", "value_iteration", "greedy_policy"]


class OptimalSolution(NamedTuple):
    """Optimal values and a greedy deterministic policy.

    Attributes:
        q: `(T, S, A)` or `(S, A)`; -inf for unavailable actions (`TabularMDP.action_mask`).
        v: `(T, S)` or `(S,)`.
        policy: one-hot action probabilities, shape of `q` (ties go to the lowest action).
    """

    q: jax.Array
    v: jax.Array
    policy: jax.Array


def greedy_policy(q: jax.Array) -> jax.Array:
    """One-hot `argmax` over the last axis of `q`."""
    return jax.nn.one_hot(jnp.argmax(q, axis=-1), q.shape[-1], dtype=q.dtype)


def _backup(mdp: TabularMDP, reward: jax.Array, values: jax.Array):
    q = reward + _continuation(mdp)[:, None] * expected_next_value(mdp, values)
    q = _only_available(q, mdp.action_mask)  # an unavailable action is never greedy
    return q, q.max(axis=-1)


# Jitted at module level: an eager `lax.scan` over a closure traces and compiles a new program
# at every call (evaluating a fit's EVD compiled one per cluster).
@jax.jit
def _finite_horizon(mdp: TabularMDP, reward: jax.Array) -> tuple[jax.Array, jax.Array]:
    def step(v_next, _):
        q, v = _backup(mdp, reward, v_next)
        return v, (q, v)

    _, (q, v) = jax.lax.scan(step, jnp.zeros(mdp.num_states, reward.dtype), None,
                             length=mdp.horizon, reverse=True)
    return q, v


def value_iteration(mdp: TabularMDP, reward: jax.Array, *, tol: float = 1e-6) -> OptimalSolution:
    """Bellman-optimal values for `reward (S,)` or `(S, A)` (finite horizon or discounted).

    Raises `InputError` for a reward not `(S,)` or `(S, A)` or not finite, or a bad `tol`.
    """
    args.check_reward(mdp, reward)
    checks.real_scalar("tol", tol, low=0.0, expected="be a finite number > 0")
    reward = as_state_action_reward(mdp, reward)
    if mdp.horizon is not None:
        q, v = _finite_horizon(mdp, reward)
    else:
        v_next = solve_fixed_point(lambda x: _backup(mdp, reward, x)[1],
                                   jnp.zeros(mdp.num_states, reward.dtype), tol=tol,
                                   max_iterations=default_max_iterations(mdp.discount, tol))
        q, v = _backup(mdp, reward, v_next)
    return OptimalSolution(q, v, greedy_policy(q))
