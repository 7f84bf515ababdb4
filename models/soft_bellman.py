"""The differentiable soft-Bellman likelihood of a Boltzmann-rational demonstrator.

The demonstrator acts by `pi(a|s) = exp((Q(s,a) - V(s)) / temperature)` with the soft
Bellman backup

    Q(s, a) = r(s, a) + c(s) * sum_k P_k(s, a) V(s'_k)
    V(s)    = temperature * logsumexp_a(Q(s, a) / temperature)

where `c(s)` is 1 (finite horizon) or the discount, and 0 after a terminal state. Everything is
computed in log space and costs O(S * A * K) per backup on the sparse successor lists.

- Finite horizon T: a backward `lax.scan` gives the time-indexed policy `pi_t`.
- Discounted: `V` is the fixed point of the backup, found by iteration inside a custom-VJP
  fixed point (`fixed_point.implicit_fixed_point`), so its gradient comes from the
  implicit-function theorem (another fixed-point solve) and memory does not grow with the
  number of iterations.

`log_likelihood` sums `log pi_t(a_t | s_t)` over the counted steps of each demonstration (the
causal-entropy likelihood; the dynamics terms do not depend on the reward and are left out).
It is differentiable in the reward and `vmap`s over rewards, so an `(N, K)` matrix for K
reward hypotheses is `jax.vmap(log_likelihood, in_axes=(None, 0, None), out_axes=1)`.

A *lapse* `epsilon` (default 0) makes the demonstrator epsilon-Boltzmann: at each step it acts
uniformly at random with probability `epsilon` and by `pi` otherwise, so the likelihood of a
step is `(1 - epsilon) pi(a|s) + epsilon / A(s)` (`lapsed_log_policy`; A(s) the actions
available in s). The planner itself is
unchanged (it does not plan for its own lapses: a "trembling hand", as the scripted drivers'
random actions are). One action no reward explains then costs at most `log(A / epsilon)` nats
instead of an unbounded amount, so a few odd steps weigh less in which cluster a
demonstration joins (on the highway-env drivers it did not stop EM splitting the evasive ones:
README, "Highway driving on highway-env"); the gradient is no longer empirical minus expected
feature counts (each step's term is weighted by the posterior probability that it was not a
lapse).

Available actions (`TabularMDP.action_mask`): the logsumexp over actions runs over the
available ones only (an unavailable action's Q is -inf), so its policy probability is exactly 0
and the gradient is empirical minus expected feature counts as before; the lapse's uniform
action is uniform over the available actions.

Internally the scans and fixed-point iterations work on a transposed layout: successors
`(K, A, S)` and rewards `(A, S)`, so the sums over successors and the logsumexp over actions
are element-wise operations on contiguous length-S vectors instead of reductions over a short
minor axis (measured 1.3-1.7x faster for value and gradient on CPU at 10^4-10^6 states; see
`benchmarks/bench_soft_bellman.py`). The public functions keep the `(S, A)` convention.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from . import _arguments as args
from .errors import InputError
from .fixed_point import implicit_fixed_point, solve_fixed_point
from .mdp import Demonstrations, TabularMDP

__all__ = [
    "SoftSolution",
    "as_state_action_reward",
    "expected_next_value",
    "optimistic_next_value",
    "soft_backup",
    "soft_value_iteration",
    "log_policy",
    "log_likelihood",
    "lapsed_log_policy",
    "lapsed_policy_table",
    "default_max_iterations",
    "solve_fixed_point",
]


class SoftSolution(NamedTuple):
    """Soft values and policy.

    Attributes:
        q: `(T, S, A)` (finite horizon) or `(S, A)` (discounted) soft Q-values; -inf for
            unavailable actions (`TabularMDP.action_mask`).
        v: `(T, S)` or `(S,)` soft state values.
        log_policy: same shape as `q`, `log pi(a|s)`; rows normalised over actions.
    """

    q: jax.Array
    v: jax.Array
    log_policy: jax.Array


def as_state_action_reward(mdp: TabularMDP, reward: jax.Array) -> jax.Array:
    """Broadcast a state reward `(S,)` to `(S, A)`; pass `(S, A)` through."""
    reward = jnp.asarray(reward)
    if reward.ndim == 1:
        return jnp.broadcast_to(reward[:, None], (mdp.num_states, mdp.num_actions))
    return reward


def _continuation(mdp: TabularMDP) -> jax.Array:
    """`(S,)` weight of the future: discount (or 1), and 0 after a terminal state."""
    factor = 1.0 if mdp.discount is None else mdp.discount
    return jnp.where(mdp.terminal, 0.0, factor)


def expected_next_value(mdp: TabularMDP, values: jax.Array) -> jax.Array:
    """`(S, A)` expectation of `values (S,)` over the successors of each state-action pair."""
    return jnp.sum(mdp.next_probs * values[mdp.next_states], axis=-1)


def optimistic_next_value(mdp: TabularMDP, values: jax.Array, temperature: float = 1.0):
    """`(S, A)` soft maximum `temperature * log E[exp(V(s') / temperature)]` over successors.

    The backup of trajectory-level MaxEnt (Ziebart et al. 2008), where the demonstrator is
    credited with the dynamics' luck; equal to `expected_next_value` for deterministic moves.
    """
    log_p = jnp.where(mdp.next_probs > 0, jnp.log(jnp.maximum(mdp.next_probs, 1e-38)), -jnp.inf)
    return temperature * logsumexp(values[mdp.next_states] / temperature + log_p, axis=-1)


def soft_backup(
    mdp: TabularMDP, reward: jax.Array, values: jax.Array, temperature: float = 1.0,
    *, causal: bool = True,
) -> tuple[jax.Array, jax.Array]:
    """One soft Bellman backup.

    Args:
        mdp: the MDP (`discount` is used if set).
        reward: `(S, A)`.
        values: `(S,)` values of the successors.
        temperature: rationality temperature (> 0); smaller is more rational.
        causal: maximum causal entropy backup (expected successor value, default) or the
            trajectory-level MaxEnt backup (`optimistic_next_value`).

    Returns:
        `(q (S, A), v (S,))`.
    """
    future = (expected_next_value(mdp, values) if causal
              else optimistic_next_value(mdp, values, temperature))
    q = _only_available(reward + _continuation(mdp)[:, None] * future, mdp.action_mask)
    return q, _soft_max(jnp.moveaxis(q, -1, 0), temperature)


def _only_available(q: jax.Array, available: jax.Array | None) -> jax.Array:
    """`q` with the unavailable actions at -inf (`available` None: all are available)."""
    return q if available is None else jnp.where(available, q, -jnp.inf)


class _Transposed(NamedTuple):
    """The MDP's successor lists in the internal layout (see the module docstring)."""

    next_states: jax.Array  # (K, A, S)
    next_probs: jax.Array  # (K, A, S)
    log_probs: jax.Array | None  # (K, A, S), -inf for impossible successors (non-causal only)
    continuation: jax.Array  # (S,)
    available: jax.Array | None  # (A, S) action mask, or None


def _transposed(mdp: TabularMDP, causal: bool = True) -> _Transposed:
    probs = jnp.transpose(mdp.next_probs, (2, 1, 0))
    log_probs = None
    if not causal:
        log_probs = jnp.where(probs > 0, jnp.log(jnp.maximum(probs, 1e-38)), -jnp.inf)
    available = None if mdp.action_mask is None else mdp.action_mask.T
    return _Transposed(jnp.transpose(mdp.next_states, (2, 1, 0)), probs, log_probs,
                       _continuation(mdp), available)


def _over_temperature(x: jax.Array, shift: jax.Array, temperature) -> jax.Array:
    """`(x - shift) / temperature`, and -inf where `x` is -inf (an unavailable action, an
    impossible successor). Written so that no derivative multiplies 0 by inf: dividing a
    constant -inf by the temperature would make the temperature's gradient NaN."""
    finite = jnp.isfinite(x)
    return jnp.where(finite, (jnp.where(finite, x, shift) - shift) / temperature, -jnp.inf)


def _soft_max(x: jax.Array, temperature) -> jax.Array:
    """`temperature * logsumexp(x / temperature, axis=0)`, element-wise over the other axes."""
    m = jax.lax.stop_gradient(jnp.max(x, axis=0))
    m = jnp.where(jnp.isfinite(m), m, 0.0)
    return m + temperature * jnp.log(jnp.sum(jnp.exp(_over_temperature(x, m, temperature)),
                                             axis=0))


def _backup_transposed(succ: _Transposed, reward_t: jax.Array, values: jax.Array,
                       temperature, causal: bool = True) -> tuple[jax.Array, jax.Array]:
    """`soft_backup` in the internal layout: `reward_t (A, S)` -> `(q (A, S), v (S,))`."""
    successor_values = values[succ.next_states]
    if causal:
        future = jnp.sum(succ.next_probs * successor_values, axis=0)
    else:
        possible = jnp.isfinite(succ.log_probs)  # -inf times the temperature: see above
        future = _soft_max(jnp.where(possible, successor_values + temperature
                                     * jnp.where(possible, succ.log_probs, 0.0), -jnp.inf),
                           temperature)
    q = _only_available(reward_t + succ.continuation * future, succ.available)
    return q, _soft_max(q, temperature)


def default_max_iterations(discount: float, tol: float) -> int:
    """Iterations for value iteration to contract an initial error by `tol` (twice, to spare)."""
    return int(2 * math.ceil(math.log(tol) / math.log(discount))) + 100


def _discounted_values(
    mdp: TabularMDP, reward: jax.Array, temperature: float, tol: float, max_iterations: int
) -> jax.Array:
    succ, reward_t = _transposed(mdp), reward.T

    def backup(v):
        return _backup_transposed(succ, reward_t, v, temperature)[1]

    v0 = jnp.zeros(mdp.num_states, reward.dtype)
    return implicit_fixed_point(backup, v0, tol=tol, max_iterations=max_iterations)


def _finite_values(mdp: TabularMDP, reward: jax.Array, temperature: float, causal: bool):
    succ, reward_t = _transposed(mdp, causal), reward.T

    def step(v_next, _):
        q, v = _backup_transposed(succ, reward_t, v_next, temperature, causal)
        return v, (q, v)

    v_end = jnp.zeros(mdp.num_states, reward.dtype)
    _, (q, v) = jax.lax.scan(step, v_end, None, length=mdp.horizon, reverse=True)
    return jnp.swapaxes(q, 1, 2), v  # (T, A, S) -> (T, S, A)


def soft_value_iteration(
    mdp: TabularMDP,
    reward: jax.Array,
    *,
    temperature: float = 1.0,
    tol: float = 1e-6,
    max_iterations: int | None = None,
    causal: bool = True,
) -> SoftSolution:
    """Soft value iteration.

    Args:
        mdp: finite-horizon or discounted MDP.
        reward: `(S,)` state reward or `(S, A)` state-action reward.
        temperature: rationality temperature (> 0).
        tol: relative tolerance of the discounted fixed point (ignored for finite horizons).
        max_iterations: cap on discounted iterations; by default enough to contract by `tol`.
        causal: maximum causal entropy (default) or trajectory-level MaxEnt (finite horizon
            only; see `optimistic_next_value`).

    Returns:
        `SoftSolution`; time-indexed `(T, S, A)` for a finite horizon (index t = step t of an
        episode), stationary `(S, A)` when discounted.

    Raises:
        InputError: a reward not `(S,)` or `(S, A)` or not finite, a temperature not > 0, a
            bad `tol` or `max_iterations` (values are checked only when concrete).
    """
    args.check_reward(mdp, reward)
    args.check_temperature(temperature)
    args.check_solver(tol, max_iterations)
    reward = as_state_action_reward(mdp, reward)
    _check_causal(mdp, causal)
    if mdp.discount is not None and max_iterations is None:
        max_iterations = default_max_iterations(mdp.discount, tol)
    return _soft_bellman(mdp, reward, temperature, tol=tol, max_iterations=max_iterations,
                         causal=causal)


# Jitted (the temperature traced), so that eager calls compile once per shape instead of
# retracing the scan or fixed point every time; inside other transformations it is inlined.
@partial(jax.jit, static_argnames=("tol", "max_iterations", "causal"))
def _soft_bellman(mdp, reward, temperature, *, tol, max_iterations, causal) -> SoftSolution:
    if mdp.horizon is not None:
        q, v = _finite_values(mdp, reward, temperature, causal)
        return SoftSolution(q, v, _over_temperature(q, v[..., None], temperature))
    v_next = _discounted_values(mdp, reward, temperature, tol, max_iterations)
    q, v = soft_backup(mdp, reward, v_next, temperature)
    return SoftSolution(q, v, _over_temperature(q, v[:, None], temperature))


def _check_causal(mdp: TabularMDP, causal: bool) -> None:
    if not causal and mdp.horizon is None:
        raise InputError("trajectory-level MaxEnt (causal=False) needs a finite horizon; "
                         "use causal=True for discounted MDPs")


def log_policy(mdp: TabularMDP, reward: jax.Array, **kwargs) -> jax.Array:
    """`log pi(a|s)`: `(T, S, A)` or `(S, A)`; keyword arguments as in `soft_value_iteration`."""
    return soft_value_iteration(mdp, reward, **kwargs).log_policy


def lapsed_log_policy(log_pi: jax.Array, lapse: float, num_actions) -> jax.Array:
    """`log((1 - lapse) * pi + lapse / num_actions)`, element-wise: the epsilon-Boltzmann
    demonstrator's log-probability of an action whose soft-optimal log-probability is `log_pi`
    (any shape; `lapse` a Python float in [0, 1), 0 returns `log_pi` itself; `num_actions` an
    int or an array of the available actions' counts that broadcasts against `log_pi`)."""
    lapse = args.check_lapse(lapse)
    if lapse == 0.0:
        return log_pi
    # log(lapse) - log(A), not log(lapse / A): a subnormal lapse divided by A rounds to 0
    log_count = (math.log(num_actions) if isinstance(num_actions, int)
                 else jnp.log(jnp.asarray(num_actions, log_pi.dtype)))
    return jnp.logaddexp(math.log1p(-lapse) + log_pi, math.log(lapse) - log_count)


def lapsed_policy_table(mdp: TabularMDP, log_pi: jax.Array, lapse: float) -> jax.Array:
    """`lapsed_log_policy` of a whole `(S, A)` or `(T, S, A)` table: the lapse's uniform action
    is uniform over each state's available actions, and unavailable ones stay at -inf."""
    lapse = args.check_lapse(lapse)
    if lapse == 0.0 or mdp.action_mask is None:
        return lapsed_log_policy(log_pi, lapse, mdp.num_actions)
    counts = mdp.num_available_actions[:, None]
    return jnp.where(mdp.action_mask, lapsed_log_policy(log_pi, lapse, counts), -jnp.inf)


def log_likelihood(
    mdp: TabularMDP,
    reward: jax.Array,
    demos: Demonstrations,
    *,
    temperature: float = 1.0,
    tol: float = 1e-6,
    max_iterations: int | None = None,
    causal: bool = True,
    lapse: float = 0.0,
) -> jax.Array:
    """Log-likelihood of each demonstration under the soft-optimal policy for `reward`.

    Finite horizons never materialise the `(T, S, A)` policy: the backward scan gathers
    `log pi_t(a_nt | s_nt)` for all demonstrations at each step, so memory is O(S * A + N * T)
    plus what reverse-mode differentiation stores.

    Args:
        mdp: the MDP; demonstrations must fit it (see `Demonstrations.check_mdp`).
        reward: `(S,)` or `(S, A)`.
        demos: N demonstrations padded to T_d; no counted step may lie beyond the horizon.
        temperature, tol, max_iterations: as in `soft_value_iteration`.
        causal: maximum causal entropy (default). With `causal=False` (finite horizon), the
            trajectory-level MaxEnt likelihood `log P(tau) = sum_t r_t / temperature
            - V_0(s_0) / temperature` (+ dynamics terms): the policy terms plus, for each
            observed transition, `(V_{t+1}(s_{t+1}) - log E exp V_{t+1}) / temperature`.
        lapse: probability in [0, 1) that a step is a uniformly random action (see the module
            docstring; a Python float: each value compiles its own program). Causal only.

    Returns:
        `(N,)` reward-dependent log-likelihood of each demonstration (the dynamics terms
        `log P(s'|s, a)` do not depend on the reward and are left out).

    Raises:
        InputError: as `soft_value_iteration`, and demonstrations that do not fit the MDP
            (an index out of range, longer than the horizon), a lapse outside [0, 1) or with
            `causal=False`. Moves of probability 0 are allowed here (the dynamics are left
            out); fits refuse them.
    """
    args.check_reward(mdp, reward)
    args.check_demos(mdp, demos)
    args.check_temperature(temperature)
    args.check_solver(tol, max_iterations)
    lapse = args.check_lapse(lapse)
    reward = as_state_action_reward(mdp, reward)
    _check_causal(mdp, causal)
    if lapse and not causal:
        raise InputError("a lapse is defined for the causal likelihood only (causal=True)")
    if mdp.discount is not None and max_iterations is None:
        max_iterations = default_max_iterations(mdp.discount, tol)
    return _log_likelihood(mdp, reward, demos, temperature, tol=tol,
                           max_iterations=max_iterations, causal=causal, lapse=lapse)


@partial(jax.jit, static_argnames=("tol", "max_iterations", "causal", "lapse"))
def _log_likelihood(mdp, reward, demos, temperature, *, tol, max_iterations, causal,
                    lapse=0.0):
    states, actions, mask = demos.states, demos.actions, demos.mask
    if mdp.horizon is None:
        sol = soft_value_iteration(mdp, reward, temperature=temperature, tol=tol,
                           max_iterations=max_iterations)
        logp = lapsed_log_policy(sol.log_policy[states, actions], lapse,
                                 _available_counts(mdp, states))
        return jnp.sum(jnp.where(mask, logp, 0.0), axis=1)

    horizon = mdp.horizon
    steps = min(horizon, demos.max_length)
    # Align demo steps with scan steps 0..horizon-1; steps beyond the demos never count.
    pad = horizon - steps
    states_t = jnp.pad(states[:, :steps].T, ((0, pad), (0, 0)))
    actions_t = jnp.pad(actions[:, :steps].T, ((0, pad), (0, 0)))
    mask_t = jnp.pad(mask[:, :steps].T, ((0, pad), (0, 0)))
    # The observed successor of step t (for the trajectory-level correction).
    next_states_t = jnp.concatenate([states_t[1:], jnp.zeros_like(states_t[:1])])
    next_mask_t = jnp.concatenate([mask_t[1:], jnp.zeros_like(mask_t[:1])])

    succ, reward_t = _transposed(mdp, causal), reward.T

    def step(v_next, xs):
        s_t, a_t, m_t = xs[:3]
        q, v = _backup_transposed(succ, reward_t, v_next, temperature, causal)
        logp = _over_temperature(q[a_t, s_t], v[s_t], temperature)  # padding may be -inf
        if not causal:
            # tilted dynamics: log P~(s'|s,a) - log P(s'|s,a) = (V(s') - log E exp V) / temp
            s_next, m_next = xs[3:]
            optimistic = q[a_t, s_t] - reward_t[a_t, s_t]
            counted = m_next & jnp.isfinite(optimistic)  # a padded step's may be -inf
            logp = logp + jnp.where(counted, (v_next[s_next] - jnp.where(
                counted, optimistic, 0.0)) / temperature, 0.0)
        return v, jnp.where(m_t, lapsed_log_policy(logp, lapse, _available_counts(mdp, s_t)),
                            0.0)

    v_end = jnp.zeros(mdp.num_states, reward.dtype)
    xs = (states_t, actions_t, mask_t)
    if not causal:
        xs = (*xs, next_states_t, next_mask_t)
    _, logps = jax.lax.scan(step, v_end, xs, reverse=True)
    return jnp.sum(logps, axis=0)


def _available_counts(mdp: TabularMDP, states: jax.Array):
    """The number of actions available in each of `states` (an int when all are)."""
    return mdp.num_actions if mdp.action_mask is None else mdp.num_available_actions[states]
