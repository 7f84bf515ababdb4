"""Checks of the public functions' arguments, each failure one named `InputError`.

Shapes are static, so they are checked always (free under `jit`); values are checked in NumPy
only when they are concrete. Inside `jit`, `vmap` or `grad` the arrays are tracers and pass
untouched, so compiled code costs nothing extra and no check compiles a program.
"""

from __future__ import annotations

import numpy as np

from . import _validation as v
from .demonstrations import Demonstrations
from .errors import InputError
from .mdp import Features, TabularMDP


def check_mdp(mdp) -> None:
    if not isinstance(mdp, TabularMDP):
        raise InputError(f"mdp must be a TabularMDP, got {type(mdp).__name__}")


def _dtype_is_real(name: str, x) -> None:
    """Refuse non-real dtypes (tracers included: their dtype is static)."""
    dtype = getattr(x, "dtype", None)
    if dtype is None:
        return
    try:
        empty = np.empty(0, dtype)
    except TypeError:  # JAX-only dtypes such as PRNG keys
        raise InputError(f"{name} must hold real numbers, got dtype {dtype}") from None
    if v.kind(empty) not in "biuf":
        raise InputError(f"{name} must hold real numbers, got {v.describe_dtype(empty)}")


def _values(name: str, x) -> np.ndarray | None:
    """The concrete values of `x` as a NumPy array, or None for a tracer."""
    if not v.is_concrete(x):
        return None
    array = v.as_array(name, x)
    if v.kind(array) not in "biuf":
        raise InputError(f"{name} must hold real numbers, got {v.describe_dtype(array)}")
    return array


def check_reward(mdp: TabularMDP, reward, name: str = "reward") -> None:
    """`reward` is `(S,)` or `(S, A)` real and (when concrete) finite."""
    check_mdp(mdp)
    _dtype_is_real(name, reward)
    values = _values(name, reward)
    shape = np.shape(reward) if values is None else values.shape
    s, a = mdp.num_states, mdp.num_actions
    if shape not in ((s,), (s, a)):
        raise InputError(f"{name} must have shape (S,) = ({s},) or (S, A) = ({s}, {a}) for this "
                         f"MDP, got {shape}")
    if values is not None:
        v.check_finite(name, values)


def check_temperature(temperature) -> None:
    if v.is_concrete(temperature):
        v.real_scalar("temperature", temperature, low=0.0,
                      expected="be a finite number > 0 (smaller is more rational)")


def check_lapse(lapse) -> float:
    """The epsilon-Boltzmann lapse: a Python number in [0, 1) (static: it picks the program)."""
    f = v.real_scalar("lapse", lapse, low=0.0, high=1.0, open_interval=False,
                      expected="be a probability in [0, 1) (the chance of a random action)")
    if f == 1.0:
        raise InputError("lapse must be a probability in [0, 1) (the chance of a random "
                         "action); at 1 the demonstrations say nothing about the reward")
    return f


def check_solver(tol, max_iterations) -> None:
    """The discounted fixed point's tolerance and iteration cap (static arguments)."""
    v.real_scalar("tol", tol, low=0.0, expected="be a finite number > 0")
    if max_iterations is not None:
        v.positive_int("max_iterations", max_iterations)


def check_demos(mdp: TabularMDP, demos) -> None:
    """Indices in range and lengths within the horizon. Moves the dynamics cannot produce are
    allowed: the likelihood leaves the dynamics out, and a fit refuses them
    (`check_problem`)."""
    if not isinstance(demos, Demonstrations):
        raise InputError(f"demos must be a Demonstrations, got {type(demos).__name__}")
    demos.check_mdp(mdp, allow_impossible=True)


def check_policy(mdp: TabularMDP, policy, *, log: bool = False) -> None:
    """A policy `(S, A)`, or `(T, S, A)` for a finite horizon: probabilities (rows summing to 1)
    or, with `log`, log-probabilities (no NaN or +inf, some action possible in every row)."""
    name = "log_policy" if log else "policy"
    check_mdp(mdp)
    _dtype_is_real(name, policy)
    values = _values(name, policy)
    shape = np.shape(policy) if values is None else values.shape
    s, a = mdp.num_states, mdp.num_actions
    if log:  # the sampler repeats the last step of a shorter (T, S, A) policy
        ok = shape == (s, a) or (len(shape) == 3 and shape[0] >= 1 and shape[1:] == (s, a))
        layouts = f"({s}, {a}) or (T, {s}, {a})"
    elif mdp.horizon is not None:  # the visitation sums over the whole horizon
        ok = shape in ((s, a), (mdp.horizon, s, a))
        layouts = f"({s}, {a}) or ({mdp.horizon}, {s}, {a}) (T = the horizon)"
    else:
        ok = shape == (s, a)
        layouts = f"({s}, {a}) (a discounted MDP has a stationary policy)"
    if not ok:
        raise InputError(f"{name} must have shape {layouts} for this MDP, got {shape}")
    if values is None:
        return
    values = values.astype(np.float64)
    if log:
        bad = np.isnan(values) | (values == np.inf)
        if bad.any():
            idx = v.first_index(bad)
            raise InputError(f"{name} has {values[idx]} at index {idx}; it must hold log "
                             "probabilities")
        impossible = ~np.isfinite(values).any(axis=-1)
        if impossible.any():
            idx = v.first_index(impossible)
            raise InputError(f"{name} gives every action probability 0 at index {idx}")
        return
    v.check_distribution(name, values, atol=1e-3)


def check_initial(mdp: TabularMDP, initial) -> None:
    """A start mass `(S,)`: finite and non-negative (its total scales the visitation)."""
    if initial is None:
        return
    _dtype_is_real("initial", initial)
    values = _values("initial", initial)
    shape = np.shape(initial) if values is None else values.shape
    if shape != (mdp.num_states,):
        raise InputError(f"initial must have shape ({mdp.num_states},), got {shape}")
    if values is not None:
        v.check_finite("initial", values)
        negative = values < 0
        if negative.any():
            idx = v.first_index(negative)
            raise InputError(f"initial has negative mass {values[idx]} at index {idx}")


def check_feature_values(mdp: TabularMDP, features):
    """Feature values `(S, A, D)` (a `Features` is unwrapped); returns the array."""
    if isinstance(features, Features):
        features = features.values
    _dtype_is_real("features", features)
    values = _values("features", features)
    shape = np.shape(features) if values is None else values.shape
    if len(shape) != 3 or shape[:2] != (mdp.num_states, mdp.num_actions):
        raise InputError(f"features must have shape (S, A, D) = ({mdp.num_states}, "
                         f"{mdp.num_actions}, D), got {shape}")
    if values is not None:
        v.check_finite("features", values)
    return features
