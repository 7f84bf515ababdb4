"""Sampling demonstrations from a (time-indexed or stationary) policy, batched with `vmap`."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import _arguments as args
from . import _validation as v
from .buckets import bucket_size
from .errors import InputError
from .mdp import Demonstrations, TabularMDP

__all__ = ["sample_demonstrations"]


def _rollout(key: jax.Array, mdp: TabularMDP, log_policy: jax.Array, length: int):
    """One trajectory of `length` steps; returns states, actions `(T,)` and the counted length."""
    time_indexed = log_policy.ndim == 3
    key_init, key_steps = jax.random.split(key)
    s0 = jax.random.categorical(key_init, jnp.log(mdp.initial)).astype(jnp.int32)

    def step(carry, xs):
        s, done = carry
        t, k = xs
        k_act, k_next = jax.random.split(k)
        logits = log_policy[jnp.minimum(t, log_policy.shape[0] - 1), s] if time_indexed \
            else log_policy[s]
        a = jax.random.categorical(k_act, logits).astype(jnp.int32)
        succ = jax.random.categorical(k_next, jnp.log(mdp.next_probs[s, a]))
        s_next = mdp.next_states[s, a, succ]
        counted = ~done
        return (s_next, done | mdp.terminal[s]), (s, a, counted)

    keys = jax.random.split(key_steps, length)
    _, (states, actions, counted) = jax.lax.scan(
        step, (s0, jnp.array(False)), (jnp.arange(length), keys))
    return states, actions, counted.sum()


def sample_demonstrations(
    key: jax.Array, mdp: TabularMDP, log_policy: jax.Array, num_demos: int,
    length: int | None = None,
) -> Demonstrations:
    """Sample `num_demos` trajectories from `mdp.initial` following `log_policy`.

    Up to a third more trajectories are drawn and dropped (N rounded up to `bucket_size(N)`,
    so that similar N share one compiled sampler); the result is that of drawing N.

    Args:
        key: PRNG key; the result is a deterministic function of it.
        mdp: the MDP.
        log_policy: `(T, S, A)` time-indexed or `(S, A)` stationary log action probabilities.
        num_demos: N.
        length: steps per trajectory (default: the MDP's horizon). A trajectory stops counting
            after it acts in a terminal state.

    Returns:
        `Demonstrations` with `(N, length)` arrays.

    Raises:
        InputError: `length` missing for a discounted MDP, `num_demos` or `length` not a
            positive integer (`length` at most `MAX_HORIZON`), a log-policy not `(S, A)` or
            `(T, S, A)`, holding NaN or +inf, or with a row of only impossible actions.
    """
    args.check_policy(mdp, log_policy, log=True)
    if length is None:
        if mdp.horizon is None:
            raise InputError(
                "length is required for a discounted MDP (it has no horizon); pass length=T")
        length = mdp.horizon
    num_demos = v.positive_int("num_demos", num_demos)
    length = v.positive_int("length", length, cap=v.MAX_HORIZON)
    # Drawn for a bucketed N and cut to N: one compiled sampler serves similar N, and the
    # draws are those of N (`jax.random.split(key, m)[:n] == split(key, n)` with JAX's
    # partitionable threefry, the default; tests/test_sampling.py checks it). Without it the
    # prefix differs, so N is drawn exactly.
    bucket = bucket_size(num_demos) if jax.config.jax_threefry_partitionable else num_demos
    arrays = _sample_arrays(key, mdp, log_policy, bucket, length)
    if bucket > num_demos:  # eagerly, cut on the host (slicing a new shape would compile)
        arrays = [np.asarray(x)[:num_demos] if v.is_concrete(x) else x[:num_demos]
                  for x in arrays]
    return Demonstrations(*arrays)


@partial(jax.jit, static_argnames=("num_demos", "length"))
def _sample_arrays(key, mdp, log_policy, num_demos: int, length: int):
    """Jitted once per shape, so repeated eager calls do not retrace and recompile the scan."""
    keys = jax.random.split(key, num_demos)
    return jax.vmap(_rollout, in_axes=(0, None, None, None))(keys, mdp, log_policy, length)
