"""Checks shared by the data constructors; each failure raises one named `InputError`."""

from __future__ import annotations

import numpy as np
from jax.core import Tracer

from .errors import InputError


def is_concrete(*arrays) -> bool:
    """True when none of `arrays` is a JAX tracer (validation only runs on concrete data)."""
    return not any(isinstance(a, Tracer) for a in arrays)


def first_index(mask: np.ndarray) -> tuple[int, ...]:
    """The first index (row-major) where `mask` is True."""
    return tuple(int(i) for i in np.argwhere(mask)[0])


def check_ndim(name: str, array: np.ndarray, ndim: int, layout: str) -> None:
    if array.ndim != ndim:
        raise InputError(f"{name} must have shape {layout}, got shape {array.shape}")


def check_finite(name: str, array: np.ndarray) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        idx = first_index(bad)
        raise InputError(f"{name} has a non-finite value ({array[idx]}) at index {idx}")


def check_index_range(name: str, array: np.ndarray, upper: int, what: str) -> None:
    bad = (array < 0) | (array >= upper)
    if bad.any():
        idx = first_index(bad)
        raise InputError(
            f"{name} has {what} index {int(array[idx])} at {idx}, outside [0, {upper})"
        )


def check_integer(name: str, array: np.ndarray) -> None:
    if not np.issubdtype(array.dtype, np.integer):
        if np.issubdtype(array.dtype, np.floating) and np.all(np.isfinite(array)) and np.all(
            array == np.round(array)
        ):
            return
        raise InputError(f"{name} must hold integers, got dtype {array.dtype}")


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
