"""The environment protocol that reinforcement learners take (gymnax-style, discrete).

An `Environment` bundles pure functions and sizes; the state and parameters are pytrees the
task defines, so rollouts `vmap` over environments and parameters. Tasks build environments
(`bcirl.tasks`), learners consume them (`bcirl.inference.actor_critic`), and neither imports
the other.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

__all__ = ["Environment"]


class Environment(NamedTuple):
    """A gymnax-style environment with discrete observations.

    Attributes:
        reset: `(key, params) -> (obs, state)`, `obs ()` int.
        step: auto-resetting `(key, state, action, params) -> (obs, state, reward, done, info)`;
            `info.success ()` bool.
        num_observations: P.
        num_actions: A.
        features: `(P, D)` observation features for neural learners (unused by tables).
    """

    reset: Callable[..., Any]
    step: Callable[..., Any]
    num_observations: int
    num_actions: int
    features: jax.Array | None = None
