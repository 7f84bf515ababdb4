"""Tests of `bcirl.models.sampling`: determinism per key, validity, and statistics over fixed
seeds (actions follow the policy, successors follow the dynamics, counts follow visitation)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models import InputError, TabularMDP, state_action_visitation
from bcirl.models.sampling import sample_demonstrations

sample = jax.jit(sample_demonstrations, static_argnames=("num_demos", "length"))
Z_MAX = 4.5  # per-cell bound on |z|; a handful of cells per test, so false alarms are rare
# One shape for every jitted call (N demonstrations, horizon T, S states, A actions), so the
# sampler compiles once for time-indexed and once for stationary policies.
N, T, S, A = 3000, 5, 4, 3


def problem(seed=0, terminal=None, **kwargs):
    """Random dynamics with some impossible successors, as K = S lists (a fixed shape)."""
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.6)
    P[..., 1] += 0.2
    P /= P.sum(-1, keepdims=True)
    initial = np.array([0.5, 0.0, 0.3, 0.2])
    if terminal is None:
        terminal = np.zeros(S, bool)
    order = np.argsort(rng.random(P.shape), axis=-1)
    mdp = TabularMDP(order, np.take_along_axis(P, order, -1), initial, terminal,
                     **(kwargs or dict(horizon=T)))
    pi = rng.dirichlet(np.ones(A) * 2, size=(T, S))
    return mdp, P, pi


def z_scores(counts: np.ndarray, probs: np.ndarray) -> np.ndarray:
    """Binomial z-scores of `counts (..., K)` against `probs (..., K)` given the row totals."""
    n = counts.sum(-1, keepdims=True)
    var = np.maximum(n * probs * (1 - probs), 1e-12)
    return np.where(n > 0, (counts - n * probs) / np.sqrt(var), 0.0)


def test_deterministic_per_key():
    mdp, _, pi = problem()
    logpi = jnp.log(jnp.asarray(pi, jnp.float32))
    a = sample(jax.random.key(7), mdp, logpi, num_demos=N)
    b = sample(jax.random.key(7), mdp, logpi, num_demos=N)
    c = sample(jax.random.key(8), mdp, logpi, num_demos=N)
    for name in ("states", "actions", "lengths"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.states, c.states) and not np.array_equal(a.actions, c.actions)


def test_fewer_demonstrations_are_the_first_of_more_and_share_one_sampler():
    # The sampler draws a bucketed N and keeps the first N, so N demonstrations are the first
    # N of any larger draw with the same key (5 and 6 share the bucket of 6; 8 is its own),
    # and 5 and 6 demonstrations compile one sampler between them.
    from bcirl.models.sampling import _sample_arrays

    mdp, _, pi = problem()
    logpi = jnp.log(jnp.asarray(pi, jnp.float32))
    eight = sample_demonstrations(jax.random.key(7), mdp, logpi, 8)
    five = sample_demonstrations(jax.random.key(7), mdp, logpi, 5)
    after_five = _sample_arrays._cache_size()
    six = sample_demonstrations(jax.random.key(7), mdp, logpi, 6)
    assert _sample_arrays._cache_size() == after_five  # 6 ran 5's program
    # Under jit (the module's `sample`) the cut is traced: the same draws.
    traced = sample(jax.random.key(7), mdp, logpi, num_demos=5)
    assert five.states.shape[0] == 5 and six.states.shape[0] == 6
    for name in ("states", "actions", "lengths"):
        np.testing.assert_array_equal(getattr(five, name), getattr(eight, name)[:5])
        np.testing.assert_array_equal(getattr(six, name), getattr(eight, name)[:6])
        np.testing.assert_array_equal(getattr(traced, name), getattr(five, name))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_demonstrations_are_valid_trajectories(seed):
    terminal = np.array([False, False, True, False])
    mdp, P, pi = problem(seed, terminal=terminal)
    demos = sample(jax.random.key(seed), mdp, jnp.log(jnp.asarray(pi, jnp.float32)),
                   num_demos=N)
    demos.check_mdp(mdp)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    lengths = np.asarray(demos.lengths)
    assert states.shape == (N, T)
    assert np.all(np.asarray(mdp.initial)[states[:, 0]] > 0)
    # A demonstration stops counting right after it acts in a terminal state.
    hit = terminal[states]
    first_hit = np.where(hit.any(1), np.argmax(hit, 1) + 1, T)
    np.testing.assert_array_equal(lengths, first_hit)
    # Every step, counted or not, follows the dynamics (padding successors are never drawn).
    assert np.all(P[states[:, :-1], actions[:, :-1], states[:, 1:]] > 0)
    assert lengths.min() < T == lengths.max()  # some hit the terminal, some did not


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_action_frequencies_match_the_policy(seed):
    """Stationary policy (discounted MDP): pooled (s, a) counts are binomial in pi(a|s)."""
    mdp, _, pi = problem(seed, discount=0.9)
    policy = pi[0]
    demos = sample(jax.random.key(100 + seed), mdp, jnp.log(jnp.asarray(policy, jnp.float32)),
                   num_demos=N, length=T)
    counts = np.zeros((S, A))
    np.add.at(counts, (np.asarray(demos.states), np.asarray(demos.actions)), 1)
    assert counts.sum() == N * T
    z = z_scores(counts, policy)
    assert np.abs(z).max() < Z_MAX, z
    # The test can tell policies apart: the same counts against another policy fail.
    assert np.abs(z_scores(counts, pi[1])).max() > Z_MAX


@pytest.mark.parametrize("seed", [0, 1])
def test_time_indexed_policy_is_followed_per_step(seed):
    mdp, _, pi = problem(seed)
    demos = sample(jax.random.key(200 + seed), mdp, jnp.log(jnp.asarray(pi, jnp.float32)),
                   num_demos=N)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    for t in range(T):
        counts = np.zeros((S, A))
        np.add.at(counts, (states[:, t], actions[:, t]), 1)
        assert np.abs(z_scores(counts, pi[t])).max() < Z_MAX, t


@pytest.mark.parametrize("seed", [0, 1])
def test_successor_frequencies_match_the_dynamics(seed):
    mdp, P, pi = problem(seed)
    demos = sample(jax.random.key(300 + seed), mdp, jnp.log(jnp.asarray(pi, jnp.float32)),
                   num_demos=N)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    counts = np.zeros((S, A, S))
    np.add.at(counts, (states[:, :-1], actions[:, :-1], states[:, 1:]), 1)
    assert np.abs(z_scores(counts, P)).max() < Z_MAX
    starts = np.bincount(states[:, 0], minlength=S)
    assert np.abs(z_scores(starts, np.asarray(mdp.initial))).max() < Z_MAX


@pytest.mark.parametrize("seed", [0, 1])
def test_mean_counts_match_expected_visitation(seed):
    """Monte Carlo check of `state_action_visitation` (with a terminal state)."""
    terminal = np.array([False, True, False, False])
    mdp, _, pi = problem(seed, terminal=terminal)
    policy = jnp.asarray(pi, jnp.float32)
    num_demos = N
    demos = sample(jax.random.key(400 + seed), mdp, jnp.log(policy), num_demos=num_demos)
    per_demo = np.zeros((num_demos, S, A))
    mask = np.asarray(demos.mask)
    n_idx = np.broadcast_to(np.arange(num_demos)[:, None], mask.shape)
    np.add.at(per_demo, (n_idx[mask], np.asarray(demos.states)[mask],
                         np.asarray(demos.actions)[mask]), 1)
    visits = np.asarray(state_action_visitation(mdp, policy))
    stderr = per_demo.std(0) / np.sqrt(num_demos)
    z = (per_demo.mean(0) - visits) / np.maximum(stderr, 1e-6)
    assert np.abs(z).max() < Z_MAX, z


def test_discounted_mdp_needs_a_length():
    discounted, _, pi = problem(discount=0.9)
    logpi = jnp.log(jnp.asarray(pi[0], jnp.float32))
    with pytest.raises(InputError, match="length is required for a discounted MDP"):
        sample_demonstrations(jax.random.key(0), discounted, logpi, 3)
    demos = sample(jax.random.key(0), discounted, logpi, num_demos=N, length=T)
    assert demos.states.shape == (N, T)


def test_sampling_and_planning_check_their_concrete_arguments():
    """Issue 9, item 3: a wrong-sized log-policy would gather out of range silently."""
    from bcirl.models import value_iteration

    mdp = TabularMDP.from_dense(np.full((4, 2, 4), 0.25), horizon=3)
    logp = jnp.log(jnp.full((4, 2), 0.5))
    key = jax.random.key(0)
    with pytest.raises(InputError, match=r"log_policy must have shape \(4, 2\) or \(T, 4, 2\)"):
        sample_demonstrations(key, mdp, logp[:3], 5)
    with pytest.raises(InputError, match="log_policy has nan at index"):
        sample_demonstrations(key, mdp, logp.at[1, 1].set(jnp.nan), 5)
    with pytest.raises(InputError, match=r"gives every action probability 0 at index \(2,\)"):
        sample_demonstrations(key, mdp, logp.at[2].set(-jnp.inf), 5)
    with pytest.raises(InputError, match="num_demos must be a positive integer, got 0"):
        sample_demonstrations(key, mdp, logp, 0)
    with pytest.raises(InputError, match="length must be at most 1,000,000"):
        sample_demonstrations(key, mdp, logp, 2, length=2**40)
    with pytest.raises(InputError, match=r"reward must have shape .* got \(4, 3\)"):
        value_iteration(mdp, jnp.zeros((4, 3)))
    with pytest.raises(InputError, match="reward has a non-finite value"):
        value_iteration(mdp, np.full(4, np.inf))
