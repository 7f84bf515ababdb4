"""Demonstrations: N state-action trajectories padded to length T, as a JAX pytree.

The constructor validates concrete inputs in their own dtype before the int32 cast (a state of
2^32 + 8 must be refused, not read as state 8); `check_mdp` checks them against an MDP: indices
in range, lengths within the horizon, and every counted step one the MDP can produce.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from . import _validation as v
from ._pytree import pytree, set_field
from .errors import InputError

if TYPE_CHECKING:
    from .mdp import TabularMDP

__all__ = ["Demonstrations"]


@pytree(["states", "actions", "lengths"], [])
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
        states, actions, lengths = (v.as_array(name, x) for name, x in (
            ("states", self.states), ("actions", self.actions), ("lengths", self.lengths)))
        v.check_ndim("states", states, 2, "(N, T)")
        if actions.shape != states.shape:
            raise InputError(
                f"actions {actions.shape} must have the shape of states {states.shape}")
        if lengths.shape != states.shape[:1]:
            raise InputError(f"lengths must have shape ({states.shape[0]},), got {lengths.shape}")
        if states.shape[0] == 0:
            raise InputError("the demonstration set is empty (N = 0); give at least one")
        t = states.shape[1]
        v.check_integer_kind("lengths", lengths)
        bad = ~((lengths >= 1) & (lengths <= t))  # NaN fails both comparisons
        if bad.any():
            i = v.first_index(bad)
            raise InputError(
                f"lengths[{i[0]}] = {v.show(lengths[i])} must lie in [1, T={t}] "
                "(every demonstration needs at least one step)"
            )
        lengths = v.index_array("lengths", lengths)
        valid = np.arange(t)[None, :] < lengths[:, None]
        # Padding is never validated and becomes 0, so gathers stay in range; it never counts.
        set_field(self, "states", jnp.asarray(
            v.index_array("states", states, what="state", where=valid)))
        set_field(self, "actions", jnp.asarray(
            v.index_array("actions", actions, what="action", where=valid)))
        set_field(self, "lengths", jnp.asarray(lengths))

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
        states = np.zeros((len(trajectories), t), np.int32)
        actions = np.zeros((len(trajectories), t), np.int32)
        for n, tr in enumerate(trajectories):
            arr = v.as_array(f"demonstration {n}", tr)
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise InputError(f"demonstration {n} must be a list of (state, action) pairs")
            # Validated before the copy into int32 arrays, which would truncate 1.5 to 1.
            arr = v.index_array(f"demonstration {n}", arr)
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

    def check_mdp(self, mdp: TabularMDP, *, allow_impossible: bool = False) -> None:
        """Raise `InputError` unless the demonstrations fit `mdp`.

        Checked: every counted step's state and action index exist in `mdp`, and the action is
        available there (`TabularMDP.action_mask`: its likelihood would be 0, whatever the reward);
        no demonstration is longer than a finite horizon; and, unless `allow_impossible`, every
        counted step is one the MDP can produce: the next state has non-zero probability under the
        demonstrated action, and no demonstration goes on after acting in a terminal state (the
        episode ends there). The likelihood leaves the dynamics out, so it would fit such
        demonstrations silently. Pass `allow_impossible=True` for data whose dynamics the MDP only
        approximates.

        Vectorised NumPy on concrete arrays (traced ones are skipped): it runs before every fit
        and must compile nothing.
        """
        if not v.is_concrete(self.states, self.actions, self.lengths):
            return
        states, actions = np.asarray(self.states), np.asarray(self.actions)
        lengths = np.asarray(self.lengths)
        mask = np.arange(self.max_length)[None, :] < lengths[:, None]
        for name, arr, upper, what in (
            ("states", states, mdp.num_states, "state"),
            ("actions", actions, mdp.num_actions, "action"),
        ):
            # Both bounds: arrays built without the constructor (pytree unflattening) may hold
            # anything.
            bad = mask & ((arr < 0) | (arr >= upper))
            if bad.any():
                idx = v.first_index(bad)
                raise InputError(
                    f"demonstration {name} has {what} index {int(arr[idx])} at {idx}, but the "
                    f"MDP has only {upper} {what}s (valid: 0 to {upper - 1})"
                )
        if mdp.horizon is not None:
            too_long = lengths > mdp.horizon
            if too_long.any():
                n = int(np.argmax(too_long))
                raise InputError(
                    f"demonstration {n} has {int(lengths[n])} steps, more than the MDP's "
                    f"horizon {mdp.horizon}"
                )
        if mdp.action_mask is not None and v.is_concrete(mdp.action_mask):
            _check_available(states, actions, mask, np.asarray(mdp.action_mask))
        if not allow_impossible and v.is_concrete(mdp.next_states, mdp.next_probs,
                                                  mdp.terminal):
            _check_possible(states, actions, mask, mdp)

    def take(self, index) -> Demonstrations:
        """A subset of the demonstrations: by integer index (or array of them, negative ones
        counting from the end), boolean mask `(N,)` or slice.

        Raises:
            InputError: an index out of range, a mask of the wrong length, or another type.
        """
        n = self.num_demos
        if not isinstance(index, slice):
            index = v.as_array("index", index)
            if index.dtype.kind == "b":
                if index.shape != (n,):
                    raise InputError(f"a boolean mask for take must have shape ({n},), got "
                                     f"{index.shape}")
            elif index.dtype.kind in "iu" or index.size == 0:
                index = np.atleast_1d(index).astype(np.int64)
                bad = (index < -n) | (index >= n)
                if bad.any():
                    raise InputError(f"take: index {int(index[bad][0])} is out of range for "
                                     f"{n} demonstrations")
            else:
                raise InputError("take needs integer indices, a boolean mask or a slice, got "
                                 f"{v.describe_dtype(index)}")
        return Demonstrations(
            np.asarray(self.states)[index],
            np.asarray(self.actions)[index],
            np.asarray(self.lengths)[index],
        )

    def save(self, path: str | os.PathLike, labels=None, label_names=None) -> None:
        """Write the `demos.npz` contract; `labels (N,)` and `label_names (L,)` are optional
        ground truth (the names need the labels)."""
        arrays = dict(states=np.asarray(self.states), actions=np.asarray(self.actions),
                      lengths=np.asarray(self.lengths))
        if labels is not None:
            labels = np.asarray(labels)
            if labels.shape != (self.num_demos,):
                raise InputError(f"labels must have shape ({self.num_demos},), got {labels.shape}")
            arrays["labels"] = labels
        if label_names is not None:
            if labels is None:
                raise InputError("label_names need labels to name")
            names = v.label_names(label_names)
            v.index_array("labels", labels, upper=len(names), what="label")
            arrays["label_names"] = np.asarray(names, dtype=str)
        np.savez(path, **arrays)


def _check_available(states: np.ndarray, actions: np.ndarray, mask: np.ndarray,
                     available: np.ndarray) -> None:
    """Refuse a counted step whose action the MDP's `action_mask` rules out."""
    ruled_out = mask & ~available[np.where(mask, states, 0), np.where(mask, actions, 0)]
    if ruled_out.any():
        n, t = v.first_index(ruled_out)
        raise InputError(f"demonstration {n} takes action {int(actions[n, t])} in state "
                         f"{int(states[n, t])} at step {t}, an action the MDP's action_mask "
                         "makes unavailable there")


def _check_possible(states: np.ndarray, actions: np.ndarray, mask: np.ndarray,
                    mdp: TabularMDP) -> None:
    """Refuse a counted step the MDP cannot produce (see `Demonstrations.check_mdp`)."""
    moves = mask[:, 1:]  # step t + 1 counts, so the move t -> t + 1 happened
    if not moves.any():
        return
    s, a, s_next = states[:, :-1][moves], actions[:, :-1][moves], states[:, 1:][moves]

    def refuse(i: int, what: str):
        n, t = (int(x[i]) for x in np.nonzero(moves))
        raise InputError(f"demonstration {n} {what.format(t=t)}; fix the data or the MDP, or "
                         "pass allow_impossible=True (CLI: --allow-impossible) to accept it")

    ends = np.asarray(mdp.terminal)[s]
    if ends.any():
        i = int(np.argmax(ends))
        refuse(i, f"goes on after step {{t}} in terminal state {int(s[i])}, where the MDP ends "
               "the episode")
    # Successors of non-zero probability (-1 elsewhere), one contiguous row per slot k: K
    # one-dimensional gathers are several times faster than one (M, K) gather and any().
    reachable = np.where(np.asarray(mdp.next_probs) > 0, np.asarray(mdp.next_states), -1)
    reachable = np.ascontiguousarray(reachable.reshape(-1, mdp.num_successors).T)
    pair = s * mdp.num_actions + a
    possible = reachable[0][pair] == s_next
    for row in reachable[1:]:  # over the K successor slots, not over data
        possible |= row[pair] == s_next
    if not possible.all():
        i = int(np.argmin(possible))
        refuse(i, f"steps from state {int(s[i])} to state {int(s_next[i])} with action "
               f"{int(a[i])} at step {{t}}, a move of probability 0 in the MDP")
