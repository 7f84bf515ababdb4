"""Core data: sparse tabular MDPs, features and demonstrations, as JAX pytrees.

All three are frozen dataclasses registered as pytrees, so they pass through `jit`, `vmap` and
`grad`. Constructors validate concrete (non-traced) inputs and raise `InputError` naming the
array and the first offending index; un-flattening inside JAX transformations skips validation.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import _validation as v
from .errors import InputError

__all__ = ["TabularMDP", "Features", "Demonstrations"]


def _pytree(data_fields: Sequence[str], meta_fields: Sequence[str]):
    """Register a frozen dataclass as a pytree whose un-flattening bypasses `__post_init__`."""

    def wrap(cls):
        def flatten(obj):
            data = [getattr(obj, f) for f in data_fields]
            return data, tuple(getattr(obj, f) for f in meta_fields)

        def unflatten(meta, data):
            obj = object.__new__(cls)
            for f, x in zip(data_fields, data, strict=True):
                object.__setattr__(obj, f, x)
            for f, x in zip(meta_fields, meta, strict=True):
                object.__setattr__(obj, f, x)
            return obj

        jax.tree_util.register_pytree_node(cls, flatten, unflatten)
        return cls

    return wrap


def _set(obj, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


@_pytree(["next_states", "next_probs", "initial", "terminal"], ["horizon", "discount"])
@dataclasses.dataclass(frozen=True, eq=False)
class TabularMDP:
    """A finite MDP with sparse successor lists.

    Attributes:
        next_states: `(S, A, K)` int32, the K possible successors of each state-action pair.
        next_probs: `(S, A, K)` float, their probabilities (each `(s, a)` row sums to 1; padding
            successors have probability 0).
        initial: `(S,)` initial-state distribution.
        terminal: `(S,)` bool; the episode ends after acting in a terminal state (no future value).
        horizon: finite horizon T (static), or None.
        discount: discount factor in (0, 1) for the infinite-horizon problem (static), or None.
            Exactly one of `horizon` and `discount` is set.
    """

    next_states: jax.Array
    next_probs: jax.Array
    initial: jax.Array
    terminal: jax.Array
    horizon: int | None = None
    discount: float | None = None

    def __post_init__(self):
        ns, npr, init, term = self.next_states, self.next_probs, self.initial, self.terminal
        if not v.is_concrete(ns, npr, init, term):
            return
        ns, npr = np.asarray(ns), np.asarray(npr)
        v.check_ndim("next_states", ns, 3, "(S, A, K)")
        v.check_ndim("next_probs", npr, 3, "(S, A, K)")
        if ns.shape != npr.shape:
            raise InputError(
                f"next_states {ns.shape} and next_probs {npr.shape} must have the same shape"
            )
        num_states = ns.shape[0]
        if num_states == 0 or ns.shape[1] == 0:
            raise InputError(f"an MDP needs at least one state and one action, got {ns.shape}")
        v.check_integer("next_states", ns)
        v.check_index_range("next_states", ns, num_states, "state")
        v.check_distribution("next_probs", npr)
        init = np.asarray(init, dtype=float)
        if init.shape != (num_states,):
            raise InputError(f"initial must have shape ({num_states},), got {init.shape}")
        v.check_distribution("initial", init)
        term = np.asarray(term)
        if term.shape != (num_states,):
            raise InputError(f"terminal must have shape ({num_states},), got {term.shape}")
        if term.dtype != bool:
            not_flag = ~np.isin(term, (0, 1))
            if not_flag.any():
                i = v.first_index(not_flag)
                raise InputError(f"terminal must hold booleans (or 0/1), got {term[i]} at "
                                 f"index {i}")
        if (self.horizon is None) == (self.discount is None):
            raise InputError("set exactly one of horizon (finite) or discount (infinite)")
        if self.horizon is not None:
            if int(self.horizon) != self.horizon or self.horizon < 1:
                raise InputError(f"horizon must be a positive integer, got {self.horizon}")
            _set(self, "horizon", int(self.horizon))
        if self.discount is not None:
            if not (0.0 < float(self.discount) < 1.0):
                raise InputError(f"discount must lie in (0, 1), got {self.discount}")
            _set(self, "discount", float(self.discount))
        _set(self, "next_states", jnp.asarray(ns, dtype=jnp.int32))
        _set(self, "next_probs", jnp.asarray(npr, dtype=jnp.result_type(float)))
        _set(self, "initial", jnp.asarray(init, dtype=jnp.result_type(float)))
        _set(self, "terminal", jnp.asarray(term, dtype=bool))

    @property
    def num_states(self) -> int:
        return self.next_states.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_states.shape[1]

    @property
    def num_successors(self) -> int:
        return self.next_states.shape[2]

    @classmethod
    def from_dense(
        cls,
        transitions,
        initial=None,
        terminal=None,
        *,
        horizon: int | None = None,
        discount: float | None = None,
    ) -> TabularMDP:
        """Build from a dense `(S, A, S)` transition tensor, keeping only reachable successors.

        Args:
            transitions: `(S, A, S)` with `transitions[s, a, s'] = P(s' | s, a)`.
            initial: `(S,)` initial distribution; uniform if None.
            terminal: `(S,)` bool mask; none terminal if None.
            horizon, discount: exactly one of them.

        Raises:
            InputError: if the tensor is not `(S, A, S)` or its rows are not distributions.
        """
        dense = np.asarray(transitions, dtype=float)
        if dense.ndim != 3 or dense.shape[0] != dense.shape[2]:
            raise InputError(f"transitions must have shape (S, A, S), got {dense.shape}")
        v.check_distribution("transitions", dense)
        num_states = dense.shape[0]
        # K = the largest number of successors of any (s, a); stable sort puts them first.
        k = max(1, int((dense > 0).sum(axis=-1).max()))
        order = np.argsort(~(dense > 0), axis=-1, kind="stable")[..., :k]
        probs = np.take_along_axis(dense, order, axis=-1)
        if initial is None:
            initial = np.full(num_states, 1.0 / num_states)
        if terminal is None:
            terminal = np.zeros(num_states, dtype=bool)
        return cls(order.astype(np.int32), probs, initial, terminal, horizon, discount)

    def to_dense(self) -> jax.Array:
        """The `(S, A, S)` transition tensor (for small MDPs and tests)."""
        s, a, _ = self.next_states.shape
        dense = jnp.zeros((s, a, s), self.next_probs.dtype)
        si, ai = jnp.meshgrid(jnp.arange(s), jnp.arange(a), indexing="ij")
        return dense.at[si[..., None], ai[..., None], self.next_states].add(self.next_probs)

    def replace(self, **changes) -> TabularMDP:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


@_pytree(["values"], ["names"])
@dataclasses.dataclass(frozen=True, eq=False)
class Features:
    """Reward features.

    Attributes:
        values: `(S, A, D)`; state-only features `(S, D)` are broadcast over the actions when
            `num_actions` is given to the constructor.
        names: D feature names (static).
    """

    values: jax.Array
    names: tuple[str, ...] = ()

    def __post_init__(self):
        if not v.is_concrete(self.values):
            return
        values = np.asarray(self.values, dtype=float)
        if values.ndim != 3:
            raise InputError(
                f"features must have shape (S, A, D) (use Features.from_state for (S, D)), "
                f"got {values.shape}"
            )
        v.check_finite("features", values)
        names = tuple(str(n) for n in self.names) or tuple(
            f"f{i}" for i in range(values.shape[-1])
        )
        if len(names) != values.shape[-1]:
            raise InputError(f"{len(names)} feature names given for {values.shape[-1]} features")
        _set(self, "values", jnp.asarray(values, dtype=jnp.result_type(float)))
        _set(self, "names", names)

    @classmethod
    def from_state(cls, values, num_actions: int, names: Sequence[str] = ()) -> Features:
        """State features `(S, D)` broadcast to `(S, A, D)`."""
        values = np.asarray(values, dtype=float)
        if values.ndim != 2:
            raise InputError(f"state features must have shape (S, D), got {values.shape}")
        return cls(np.broadcast_to(values[:, None, :], (values.shape[0], num_actions,
                                                        values.shape[1])), tuple(names))

    @property
    def num_features(self) -> int:
        return self.values.shape[-1]

    def reward(self, weights: jax.Array) -> jax.Array:
        """Linear reward `(S, A)` = features `(S, A, D)` . weights `(D,)`."""
        return self.values @ weights

    def check_mdp(self, mdp: TabularMDP) -> None:
        """Raise `InputError` unless the features cover the MDP's states and actions."""
        if self.values.shape[:2] != (mdp.num_states, mdp.num_actions):
            raise InputError(
                f"features have shape {self.values.shape} but the MDP has "
                f"{mdp.num_states} states and {mdp.num_actions} actions"
            )


@_pytree(["states", "actions", "lengths"], [])
@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrations:
    """A batch of N demonstrations padded to length T.

    Attributes:
        states: `(N, T)` int32 state indices.
        actions: `(N, T)` int32 action indices.
        lengths: `(N,)` int32; step t of demonstration n counts iff `t < lengths[n]`.
    """

    states: jax.Array
    actions: jax.Array
    lengths: jax.Array

    def __post_init__(self):
        if not v.is_concrete(self.states, self.actions, self.lengths):
            return
        states, actions, lengths = (np.asarray(x) for x in (self.states, self.actions,
                                                              self.lengths))
        v.check_ndim("states", states, 2, "(N, T)")
        if actions.shape != states.shape:
            raise InputError(
                f"actions {actions.shape} must have the shape of states {states.shape}")
        if lengths.shape != states.shape[:1]:
            raise InputError(f"lengths must have shape ({states.shape[0]},), got {lengths.shape}")
        if states.shape[0] == 0:
            raise InputError("the demonstration set is empty (N = 0); give at least one")
        for name, arr in (("states", states), ("actions", actions), ("lengths", lengths)):
            if np.issubdtype(arr.dtype, np.floating):
                v.check_finite(name, arr)
            v.check_integer(name, arr)
        t = states.shape[1]
        bad = (lengths < 1) | (lengths > t)
        if bad.any():
            i = v.first_index(bad)
            raise InputError(
                f"lengths[{i[0]}] = {int(lengths[i])} must lie in [1, T={t}] "
                "(every demonstration needs at least one step)"
            )
        valid = np.arange(t)[None, :] < lengths[:, None]
        for name, arr in (("states", states), ("actions", actions)):
            bad = valid & (arr < 0)
            if bad.any():
                raise InputError(f"{name} has negative index {int(arr[bad][0])} at "
                                 f"{v.first_index(bad)}")
        # Padding is clamped to 0 so gathers stay in range; it never counts.
        _set(self, "states", jnp.asarray(np.where(valid, states, 0), dtype=jnp.int32))
        _set(self, "actions", jnp.asarray(np.where(valid, actions, 0), dtype=jnp.int32))
        _set(self, "lengths", jnp.asarray(lengths, dtype=jnp.int32))

    @property
    def num_demos(self) -> int:
        return self.states.shape[0]

    @property
    def max_length(self) -> int:
        return self.states.shape[1]

    @property
    def mask(self) -> jax.Array:
        """`(N, T)` bool, True where a step counts."""
        return jnp.arange(self.max_length)[None, :] < self.lengths[:, None]

    @classmethod
    def from_lists(cls, trajectories: Sequence[Sequence[tuple[int, int]]]) -> Demonstrations:
        """From a list of trajectories, each a list of `(state, action)` pairs."""
        trajectories = list(trajectories)
        if not trajectories:
            raise InputError("the demonstration set is empty (N = 0); give at least one")
        lengths = np.array([len(tr) for tr in trajectories])
        if (lengths == 0).any():
            raise InputError(f"demonstration {int(np.argmin(lengths))} is empty")
        t = int(lengths.max())
        states = np.zeros((len(trajectories), t), np.int64)
        actions = np.zeros((len(trajectories), t), np.int64)
        for n, tr in enumerate(trajectories):
            arr = np.asarray(tr)
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise InputError(f"demonstration {n} must be a list of (state, action) pairs")
            states[n, : len(tr)], actions[n, : len(tr)] = arr[:, 0], arr[:, 1]
        return cls(states, actions, lengths)

    @classmethod
    def concatenate(cls, parts: Sequence[Demonstrations]) -> Demonstrations:
        """One batch from several, in order; shorter batches are padded to the longest T."""
        parts = list(parts)
        if not parts:
            raise InputError("concatenate needs at least one Demonstrations batch")
        for i, part in enumerate(parts):
            if not isinstance(part, Demonstrations):
                raise InputError(f"parts[{i}] must be a Demonstrations, got "
                                 f"{type(part).__name__}")
        t = max(part.max_length for part in parts)

        def padded(part, name):
            arr = np.asarray(getattr(part, name))
            return np.pad(arr, ((0, 0), (0, t - arr.shape[1])))

        return cls(np.concatenate([padded(p, "states") for p in parts]),
                   np.concatenate([padded(p, "actions") for p in parts]),
                   np.concatenate([np.asarray(p.lengths) for p in parts]))

    def check_mdp(self, mdp: TabularMDP) -> None:
        """Raise `InputError` unless every counted step indexes a state and action of `mdp`."""
        # NumPy throughout: validation must not compile a program per new data shape.
        mask = np.arange(self.max_length)[None, :] < np.asarray(self.lengths)[:, None]
        for name, arr, upper, what in (
            ("states", self.states, mdp.num_states, "state"),
            ("actions", self.actions, mdp.num_actions, "action"),
        ):
            arr = np.asarray(arr)
            bad = mask & (arr >= upper)
            if bad.any():
                idx = v.first_index(bad)
                raise InputError(
                    f"demonstration {name} has {what} index {int(arr[idx])} at {idx}, but the "
                    f"MDP has only {upper} {what}s"
                )
        if mdp.horizon is not None:
            too_long = np.asarray(self.lengths) > mdp.horizon
            if too_long.any():
                n = int(np.argmax(too_long))
                raise InputError(
                    f"demonstration {n} has {int(self.lengths[n])} steps, more than the MDP's "
                    f"horizon {mdp.horizon}"
                )

    def take(self, index) -> Demonstrations:
        """A subset of the demonstrations (by integer index array or slice)."""
        return Demonstrations(
            np.asarray(self.states)[index],
            np.asarray(self.actions)[index],
            np.asarray(self.lengths)[index],
        )

    def save(self, path: str | os.PathLike, labels=None) -> None:
        """Write the `demos.npz` contract; `labels (N,)` is optional ground truth."""
        arrays = dict(states=np.asarray(self.states), actions=np.asarray(self.actions),
                      lengths=np.asarray(self.lengths))
        if labels is not None:
            labels = np.asarray(labels)
            if labels.shape != (self.num_demos,):
                raise InputError(f"labels must have shape ({self.num_demos},), got {labels.shape}")
            arrays["labels"] = labels
        np.savez(path, **arrays)
