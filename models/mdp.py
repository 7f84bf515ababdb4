"""Core data: sparse tabular MDPs, features and demonstrations, as JAX pytrees.

All three are frozen dataclasses registered as pytrees, so they pass through `jit`, `vmap` and
`grad`. Constructors validate concrete (non-traced) inputs and raise `InputError` naming the
array and the first offending index; un-flattening inside JAX transformations skips validation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import _validation as v
from ._pytree import pytree, set_field
from .demonstrations import Demonstrations
from .errors import InputError

__all__ = ["TabularMDP", "Features", "Demonstrations"]


@pytree(["next_states", "next_probs", "initial", "terminal", "action_mask"],
        ["horizon", "discount"])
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
        action_mask: `(S, A)` bool, the actions available in each state (every state keeps
            at least one), or None: all of them. An unavailable action has policy
            probability 0 (the soft and hard backups maximise over the available ones only),
            a demonstration may not take it, and its successors are never used. Use it for
            actions that do not exist in a state, or that duplicate another one there: a
            duplicate counted as a separate action gives the state an entropy bonus of
            `log(copies)` that no reward asked for.
    """

    next_states: jax.Array
    next_probs: jax.Array
    initial: jax.Array
    terminal: jax.Array
    horizon: int | None = None
    discount: float | None = None
    action_mask: jax.Array | None = None

    def __post_init__(self):
        ns, npr, init, term = self.next_states, self.next_probs, self.initial, self.terminal
        if not v.is_concrete(ns, npr, init, term):
            return
        ns, npr = v.as_array("next_states", ns), v.as_array("next_probs", npr)
        v.check_ndim("next_states", ns, 3, "(S, A, K)")
        v.check_ndim("next_probs", npr, 3, "(S, A, K)")
        if ns.shape != npr.shape:
            raise InputError(
                f"next_states {ns.shape} and next_probs {npr.shape} must have the same shape"
            )
        num_states = ns.shape[0]
        if min(ns.shape) == 0:
            raise InputError("an MDP needs at least one state and one action, and one successor "
                             f"per pair (S, A, K >= 1), got (S, A, K) = {ns.shape}")
        # Range-checked in their own dtype before the int32 cast (2^32 + 8 must not become 8).
        ns = v.index_array("next_states", ns, upper=num_states, what="state")
        npr = v.real_array("next_probs", npr)
        v.check_distribution("next_probs", npr)
        init = v.real_array("initial", init)
        if init.shape != (num_states,):
            raise InputError(f"initial must have shape ({num_states},), got {init.shape}")
        v.check_distribution("initial", init)
        term = _terminal_flags(v.as_array("terminal", term), num_states)
        horizon, discount = _horizon_or_discount(self.horizon, self.discount)
        set_field(self, "horizon", horizon)
        set_field(self, "discount", discount)
        set_field(self, "next_states", jnp.asarray(ns, dtype=jnp.int32))
        set_field(self, "next_probs", jnp.asarray(npr, dtype=jnp.result_type(float)))
        set_field(self, "initial", jnp.asarray(init, dtype=jnp.result_type(float)))
        set_field(self, "terminal", jnp.asarray(term, dtype=bool))
        allowed = self.action_mask
        if allowed is not None and v.is_concrete(allowed):
            set_field(self, "action_mask",
                      jnp.asarray(_action_mask(v.as_array("action_mask", allowed), ns.shape[:2])))

    @property
    def num_states(self) -> int:
        return self.next_states.shape[0]

    @property
    def num_actions(self) -> int:
        return self.next_states.shape[1]

    @property
    def num_successors(self) -> int:
        return self.next_states.shape[2]

    @property
    def num_available_actions(self) -> jax.Array | int:
        """`(S,)` int32 count of each state's available actions, or A when all are."""
        if self.action_mask is None:
            return self.num_actions
        return jnp.sum(self.action_mask, axis=1, dtype=jnp.int32)

    @classmethod
    def from_dense(
        cls,
        transitions,
        initial=None,
        terminal=None,
        *,
        horizon: int | None = None,
        discount: float | None = None,
        action_mask=None,
    ) -> TabularMDP:
        """Build from a dense `(S, A, S)` transition tensor, keeping only reachable successors.

        Args:
            transitions: `(S, A, S)` with `transitions[s, a, s'] = P(s' | s, a)`.
            initial: `(S,)` initial distribution; uniform if None.
            terminal: `(S,)` bool mask; none terminal if None.
            horizon, discount: exactly one of them.
            action_mask: `(S, A)` available actions, or None (all).

        Raises:
            InputError: if the tensor is not `(S, A, S)` with S, A >= 1, holds anything but real
                numbers, or its rows are not distributions.
        """
        dense = v.as_array("transitions", transitions)
        if dense.ndim != 3 or dense.shape[0] != dense.shape[2]:
            raise InputError(f"transitions must have shape (S, A, S), got {dense.shape}")
        if min(dense.shape) == 0:
            raise InputError("an MDP needs at least one state and one action (S, A >= 1), got "
                             f"transitions of shape {dense.shape}")
        dense = v.real_array("transitions", dense)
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
        return cls(order.astype(np.int32), probs, initial, terminal, horizon, discount,
                   action_mask)

    def to_dense(self) -> jax.Array:
        """The `(S, A, S)` transition tensor (for small MDPs and tests)."""
        s, a, _ = self.next_states.shape
        dense = jnp.zeros((s, a, s), self.next_probs.dtype)
        si, ai = jnp.meshgrid(jnp.arange(s), jnp.arange(a), indexing="ij")
        return dense.at[si[..., None], ai[..., None], self.next_states].add(self.next_probs)

    def replace(self, **changes) -> TabularMDP:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _terminal_flags(term: np.ndarray, num_states: int) -> np.ndarray:
    """`terminal (S,)` as booleans; 0/1 numbers are accepted, nothing else."""
    if term.shape != (num_states,):
        raise InputError(f"terminal must have shape ({num_states},), got {term.shape}")
    return _flags("terminal", term)


def _flags(name: str, flags: np.ndarray) -> np.ndarray:
    """`flags` as booleans; 0/1 numbers are accepted, nothing else."""
    if v.kind(flags) == "b":
        return flags
    if v.kind(flags) not in "iuf":
        raise InputError(f"{name} must hold booleans (or 0/1), got {v.describe_dtype(flags)}")
    not_flag = ~np.isin(flags, (0, 1))
    if not_flag.any():
        i = v.first_index(not_flag)
        raise InputError(f"{name} must hold booleans (or 0/1), got {flags[i]} at index {i}")
    return flags.astype(bool)


def _action_mask(allowed: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """`action_mask (S, A)` as booleans with at least one available action per state."""
    if allowed.shape != shape:
        raise InputError(f"action_mask must have shape {shape} (S, A), got {allowed.shape}")
    allowed = _flags("action_mask", allowed)
    stuck = ~allowed.any(axis=1)
    if stuck.any():
        s = int(np.argmax(stuck))
        raise InputError(f"action_mask leaves state {s} without an available action; every "
                         "state needs at least one (make a dead end terminal instead)")
    return allowed


def _horizon_or_discount(horizon, discount) -> tuple[int | None, float | None]:
    """Validate the static horizon (a positive integer up to `MAX_HORIZON`) or discount."""
    if (horizon is None) == (discount is None):
        raise InputError("set exactly one of horizon (finite) or discount (infinite)")
    if horizon is not None:
        return v.positive_int("horizon", horizon, cap=v.MAX_HORIZON,
                              hint=" (for long tasks use a discount instead)"), None
    return None, v.real_scalar("discount", discount, low=0.0, high=1.0,
                               expected="lie in (0, 1)")


def feature_names(names, num_features: int) -> tuple[str, ...]:
    """D feature names as a tuple of strings (default `f0, f1, ...`).

    A single string is refused rather than split into its letters.
    """
    if isinstance(names, str | bytes):
        raise InputError(f"feature names must be a sequence of strings, got the single string "
                         f"{names!r}; pass ({names!r},) for one feature")
    try:
        names = tuple(names)
    except TypeError:
        raise InputError(f"feature names must be a sequence of strings, got "
                         f"{type(names).__name__}") from None
    for i, name in enumerate(names):
        if not isinstance(name, str):
            raise InputError(f"feature names must be strings; name {i} is {name!r} "
                             f"({type(name).__name__})")
    if not names:
        return tuple(f"f{i}" for i in range(num_features))
    if len(names) != num_features:
        raise InputError(f"{len(names)} feature names given for {num_features} features")
    return names


@pytree(["values"], ["names"])
@dataclasses.dataclass(frozen=True, eq=False)
class Features:
    """Reward features.

    Attributes:
        values: `(S, A, D)` real numbers with `|values| <= 1e6` (`MAX_FEATURE_MAGNITUDE`:
            beyond it the float32 likelihood is meaningless; rescale); state-only features
            `(S, D)` are broadcast over the actions by `Features.from_state`.
        names: D feature names (static), a sequence of strings.
    """

    values: jax.Array
    names: tuple[str, ...] = ()

    def __post_init__(self):
        if not v.is_concrete(self.values):
            return
        values = v.as_array("features", self.values)
        if values.ndim != 3:
            raise InputError(
                f"features must have shape (S, A, D) (use Features.from_state for (S, D)), "
                f"got {values.shape}"
            )
        if values.shape[-1] == 0:
            raise InputError(f"features need at least one feature (D >= 1), got shape "
                             f"{values.shape}")
        values = v.real_array("features", values)
        _check_feature_scale(values)
        set_field(self, "values", jnp.asarray(values, dtype=jnp.result_type(float)))
        set_field(self, "names", feature_names(self.names, values.shape[-1]))

    @classmethod
    def from_state(cls, values, num_actions: int, names: Sequence[str] = ()) -> Features:
        """State features `(S, D)` broadcast to `(S, A, D)` (validated as in the constructor)."""
        values = v.as_array("state features", values)
        if values.ndim != 2:
            raise InputError(f"state features must have shape (S, D), got {values.shape}")
        num_actions = v.positive_int("num_actions", num_actions)
        feature_names(names, values.shape[1])  # before the tuple() below could split a string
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


def _check_feature_scale(values: np.ndarray) -> None:
    big = np.abs(values) > v.MAX_FEATURE_MAGNITUDE
    if big.any():
        idx = v.first_index(big)
        raise InputError(
            f"features has a value {values[idx]:.3g} at index {idx}, beyond the bound "
            f"{v.MAX_FEATURE_MAGNITUDE:.0e} on |features|: in float32 the likelihood of rewards "
            "that large is meaningless; rescale the features (e.g. standardise them)")
