"""Checks shared by the data constructors and the public functions; each failure raises one
named `InputError`.

Every check runs in NumPy on concrete values, in the value's own dtype and before any cast:
a cast first would let a state index of 2^32 + 8 wrap to 8, or turn the string "1.5" into a
number, before the check could see it.
"""

from __future__ import annotations

import math
import numbers

import jax.numpy as jnp
import numpy as np
from jax.core import Tracer

from .errors import InputError

# Limits of the data contract (README "Errors").
INT32_MAX = int(np.iinfo(np.int32).max)
# The longest finite horizon: the scan runs T steps and the time-indexed policy holds T * S * A
# numbers, so far longer horizons are a unit mistake, not a task (use a discount instead).
MAX_HORIZON = 1_000_000
# The largest feature magnitude: float32 resolves about 7 digits, so beyond 1e6 a reward of
# order `feature . w` is only known to within ~0.1 nat and the soft-Bellman log-likelihood and
# its gradient lose their meaning (at 1e30 the fit sits at w = 0 and calls itself converged).
MAX_FEATURE_MAGNITUDE = 1e6

_KIND_NAMES = {"b": "booleans", "c": "complex numbers", "U": "strings, not numbers",
               "S": "bytes, not numbers", "O": "Python objects",
               "V": "raw structured data", "M": "dates", "m": "time deltas"}


def is_concrete(*arrays) -> bool:
    """True when none of `arrays` is a JAX tracer (validation only runs on concrete data)."""
    return not any(isinstance(a, Tracer) for a in arrays)


def first_index(mask: np.ndarray) -> tuple[int, ...]:
    """The first index (row-major) where `mask` is True."""
    return tuple(int(i) for i in np.argwhere(mask)[0])


def as_array(name: str, value) -> np.ndarray:
    """`np.asarray(value)`, with ragged or unconvertible input reported as `InputError`."""
    try:
        return np.asarray(value)
    except (ValueError, TypeError) as err:
        raise InputError(f"{name} is not a rectangular array of numbers ({err})") from None


def kind(array: np.ndarray) -> str:
    """The dtype kind, with the ml_dtypes floats (bfloat16, ...; kind 'V') counted as 'f'."""
    if array.dtype.kind == "V" and jnp.issubdtype(array.dtype, jnp.floating):
        return "f"
    return array.dtype.kind


def describe_dtype(array: np.ndarray) -> str:
    return f"{_KIND_NAMES.get(kind(array), 'values')} (dtype {array.dtype})"


def check_ndim(name: str, array: np.ndarray, ndim: int, layout: str) -> None:
    if array.ndim != ndim:
        raise InputError(f"{name} must have shape {layout}, got shape {array.shape}")


def check_finite(name: str, array: np.ndarray) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        idx = first_index(bad)
        raise InputError(f"{name} has a non-finite value ({array[idx]}) at index {idx}")


def real_array(name: str, value, *, allow_bool: bool = True) -> np.ndarray:
    """`value` as a finite float64 array; strings, complex numbers and objects are refused
    before any conversion (NumPy would parse "0.5" or drop an imaginary part)."""
    array = as_array(name, value)
    if kind(array) not in ("biuf" if allow_bool else "iuf"):
        raise InputError(f"{name} must hold real numbers, got {describe_dtype(array)}")
    array = array.astype(np.float64)
    check_finite(name, array)
    return array


def check_integer_kind(name: str, array: np.ndarray, label: str = "integers") -> None:
    """Refuse dtypes that cannot hold integers: booleans (where an integer is meant, a bool is
    a mistake), strings, complex numbers, objects. Floats are left to the value checks."""
    if kind(array) == "b":
        raise InputError(f"{name} must hold {label}, not booleans")
    if kind(array) not in "iuf":
        raise InputError(f"{name} must hold {label}, got {describe_dtype(array)}")


def show(x) -> int | float:
    """An array element for a message: an int for integer dtypes, else a float."""
    return int(x) if np.asarray(x).dtype.kind in "iu" else float(x)


def index_array(name: str, value, *, upper: int | None = None, what: str = "",
                where: np.ndarray | None = None) -> np.ndarray:
    """Validate integer indices in their own dtype, then return them as int32.

    Args:
        name: the array's name for messages.
        value: integers, or floats holding whole numbers; booleans, strings, complex numbers
            and objects are refused.
        upper: indices must lie in `[0, upper)`; by default `[0, 2^31 - 1]`, so the int32 cast
            is lossless (the caller checks the real bound, e.g. against the MDP).
        what: "state" / "action" for messages.
        where: optional mask of the entries that count (demonstration padding does not); the
            others become 0.

    Raises:
        InputError: naming the array and the first offending index.
    """
    array = as_array(name, value)
    k = kind(array)
    check_integer_kind(name, array, f"{what} indices" if what else "integers")
    counts = np.ones(array.shape, bool) if where is None else np.broadcast_to(where, array.shape)

    def refuse(bad, message):
        bad = counts & bad
        if bad.any():
            idx = first_index(bad)
            raise InputError(message.format(name=name, x=show(array[idx]), idx=idx))

    if k == "f":
        refuse(~np.isfinite(array), "{name} has a non-finite value ({x}) at index {idx}")
        refuse(array != np.floor(array), "{name} must hold integers; it has {x} at {idx}")
    refuse(array < 0, "{name} has negative index {x} at {idx}")
    bound = INT32_MAX + 1 if upper is None else int(upper)
    # Compare in the array's own dtype only where the bound is representable there (a uint8
    # array can hold no index >= 2^31, and NumPy would not compare it with one).
    if k == "f" or bound <= np.iinfo(array.dtype).max:
        if upper is None:
            refuse(array >= bound, "{name} has index {x} at {idx}, beyond the int32 range "
                   f"(largest {INT32_MAX})")
        else:
            refuse(array >= bound, "{name} has " + (f"{what} " if what else "")
                   + "index {x} at {idx}, outside [0, " + f"{bound})")
    if where is not None:
        array = np.where(counts, array, 0)
    return array.astype(np.int32)


def _plain_scalar(name: str, value):
    """A 0-d array or NumPy scalar as a Python scalar; other values unchanged."""
    if isinstance(value, Tracer):
        raise InputError(f"{name} must be a concrete Python number (it is static), not a traced "
                         "value")
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        array = np.asarray(value)
        if array.shape != ():
            raise InputError(f"{name} must be a scalar, got shape {array.shape}")
        return array.item()
    return value


def _refuse_non_number(name: str, value, expected: str) -> None:
    if isinstance(value, str | bytes):
        raise InputError(f"{name} must {expected}, got the string {value!r} (strings are not "
                         "numbers)")
    if isinstance(value, bool):
        raise InputError(f"{name} must {expected}, got the boolean {value}")
    if not isinstance(value, numbers.Real):
        raise InputError(f"{name} must {expected}, got {value!r} ({type(value).__name__})")


def positive_int(name: str, value, *, cap: int | None = None, hint: str = "") -> int:
    """`value` as an int >= 1 (and <= cap); whole floats such as 6.0 are accepted."""
    value = _plain_scalar(name, value)
    expected = "be a positive integer"
    _refuse_non_number(name, value, expected)
    given = value
    if not isinstance(value, numbers.Integral):
        f = float(value)
        if not math.isfinite(f) or f != math.floor(f):
            raise InputError(f"{name} must {expected}, got {value!r}")
        value = int(f)
    value = int(value)
    if value < 1:
        raise InputError(f"{name} must {expected}, got {given!r}")
    if cap is not None and value > cap:
        shown = f"{value:,}" if isinstance(given, numbers.Integral) else f"{given!r}"
        raise InputError(f"{name} must be at most {cap:,}, got {shown}{hint}")
    return value


def one_of(name: str, value, choices: tuple[str, ...]) -> str:
    """`value` if it is one of the strings `choices`, else `InputError` listing them."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name} must be one of {', '.join(map(repr, choices))}, "
                         f"got {value!r}")
    return value


def integer_in(name: str, value, low: int, high: int | None = None) -> int:
    """`value` as an int in `[low, high]` (`>= low` without `high`). Strict: an int or NumPy
    integer only (no bools, no whole floats: a count of 2.0 lanes is a mistake to report)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (
            high is not None and value > high):
        bounds = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise InputError(f"{name} must be an integer {bounds}, got {value!r}")
    return int(value)


def real_scalar(name: str, value, *, low: float | None = None, high: float | None = None,
                open_interval: bool = True, expected: str = "be a finite real number") -> float:
    """`value` as a finite float, optionally inside `(low, high)` (or `[low, high]`);
    `expected` completes the message "{name} must ..."."""
    value = _plain_scalar(name, value)
    _refuse_non_number(name, value, expected)
    f = float(value)
    inside = math.isfinite(f)
    if inside and low is not None:
        inside = f > low if open_interval else f >= low
    if inside and high is not None:
        inside = f < high if open_interval else f <= high
    if not inside:
        raise InputError(f"{name} must {expected}, got {value!r}")
    return f


def check_distribution(name: str, probs: np.ndarray, atol: float = 1e-5) -> None:
    """`probs` holds distributions along its last axis: non-negative, finite, summing to 1."""
    check_finite(name, probs)
    negative = probs < 0
    if negative.any():
        idx = first_index(negative)
        raise InputError(f"{name} has a negative probability {probs[idx]} at index {idx}")
    sums = probs.sum(axis=-1)
    off = np.abs(sums - 1.0) > atol
    if off.any():
        idx = first_index(off)
        raise InputError(
            f"{name} must sum to 1 over its last axis; it sums to {sums[idx]:.6g} at index {idx}"
        )


def label_names(value) -> tuple[str, ...]:
    """`(L,)` distinct label names (strings, a list, tuple or NumPy string array) as a tuple;
    `InputError` otherwise (shared by the demos.npz and trajectories.npz writers)."""
    if isinstance(value, str | bytes) or np.ndim(value) != 1 or not all(
            isinstance(n, str | np.str_) for n in value):
        raise InputError(f"label_names must be a sequence of strings, got {value!r:.60}")
    names = tuple(str(n) for n in value)
    if len(set(names)) != len(names) or not names:
        raise InputError(f"label_names must be distinct and not empty, got {names!r:.60}")
    return names
