"""The forward pass: expected state-action visitation and expected returns of a policy."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import _arguments as args
from . import _validation as v
from .fixed_point import implicit_fixed_point
from .mdp import TabularMDP
from .soft_bellman import as_state_action_reward, default_max_iterations

__all__ = ["state_action_visitation", "expected_return", "feature_expectations"]


def _push_forward(mdp: TabularMDP, occupancy: jax.Array) -> jax.Array:
    """`(S,)` state distribution after one step from state-action mass `occupancy (S, A)`.

    Mass acting in a terminal state leaves the process.
    """
    flow = jnp.where(mdp.terminal[:, None], 0.0, occupancy)
    return jnp.zeros(mdp.num_states, occupancy.dtype).at[mdp.next_states].add(
        flow[..., None] * mdp.next_probs
    )


# Jitted at module level: an eager `lax.scan` over a closure traces and compiles a new program
# at every call (an expected return per evaluated policy).
@jax.jit
def _finite_horizon_visits(mdp: TabularMDP, policy: jax.Array, d0: jax.Array) -> jax.Array:
    if policy.ndim == 2:
        policy = jnp.broadcast_to(policy, (mdp.horizon, *policy.shape))

    def step(d, pi_t):
        occupancy = d[:, None] * pi_t
        return _push_forward(mdp, occupancy), occupancy

    _, occupancies = jax.lax.scan(step, d0, policy)
    return occupancies.sum(axis=0)


def state_action_visitation(
    mdp: TabularMDP,
    policy: jax.Array,
    initial: jax.Array | None = None,
    *,
    tol: float = 1e-6,
) -> jax.Array:
    """Expected (discounted) number of visits to each state-action pair.

    Args:
        mdp: the MDP.
        policy: action probabilities, `(T, S, A)` time-indexed or `(S, A)` stationary
            (a stationary policy is repeated over a finite horizon).
        initial: `(S,)` start distribution (defaults to `mdp.initial`); its total mass scales
            the result, so pass N times the empirical start distribution to compare with
            N demonstrations' counts.
        tol: relative tolerance of the discounted fixed point.

    Returns:
        `(S, A)`: `sum_t d_t(s) pi_t(a|s)` over the horizon, or `sum_t discount^t d_t(s) pi(a|s)`.

    Raises:
        InputError: a policy not `(S, A)` (or `(horizon, S, A)`) or whose rows are not
            distributions, an `initial` not `(S,)` finite and non-negative, a bad `tol`.
    """
    args.check_policy(mdp, policy)
    args.check_initial(mdp, initial)
    v.real_scalar("tol", tol, low=0.0, expected="be a finite number > 0")
    d0 = mdp.initial if initial is None else jnp.asarray(initial)
    if mdp.horizon is not None:
        return _finite_horizon_visits(mdp, policy, d0)

    def operator(d):
        return d0 + mdp.discount * _push_forward(mdp, d[:, None] * policy)

    # Implicit differentiation, so returns and feature expectations are differentiable in the
    # policy (and the start distribution) without storing the iterations.
    d = implicit_fixed_point(operator, d0, tol=tol,
                             max_iterations=default_max_iterations(mdp.discount, tol))
    return d[:, None] * policy


def expected_return(mdp: TabularMDP, reward: jax.Array, policy: jax.Array,
                    initial: jax.Array | None = None, *, tol: float = 1e-6) -> jax.Array:
    """Expected (discounted) return of `policy` under `reward (S,)` or `(S, A)`; a scalar.

    `tol` is the relative tolerance of the discounted fixed point. Raises `InputError` as
    `state_action_visitation`, or for a reward not `(S,)` or `(S, A)` or not finite.
    """
    args.check_reward(mdp, reward)
    visits = state_action_visitation(mdp, policy, initial, tol=tol)
    return jnp.sum(visits * as_state_action_reward(mdp, reward))


def feature_expectations(mdp: TabularMDP, features: jax.Array, policy: jax.Array,
                         initial: jax.Array | None = None, *, tol: float = 1e-6) -> jax.Array:
    """`(D,)` expected (discounted) feature counts of `policy`; `features (S, A, D)`.

    `tol` is the relative tolerance of the discounted fixed point. Raises `InputError` as
    `state_action_visitation`, or for features not `(S, A, D)` or not finite (a `Features` is
    accepted too).
    """
    features = args.check_feature_values(mdp, features)
    visits = state_action_visitation(mdp, policy, initial, tol=tol)
    return jnp.einsum("sa,sad->d", visits, features)
