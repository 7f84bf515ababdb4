"""Frozen dataclasses as JAX pytrees whose un-flattening skips validation."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax


def pytree(data_fields: Sequence[str], meta_fields: Sequence[str]):
    """Register a frozen dataclass as a pytree whose un-flattening bypasses `__post_init__`
    (inside `jit`, `vmap` and `grad` the leaves are tracers, and were validated already)."""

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


def set_field(obj, name: str, value: Any) -> None:
    """Set a field of a frozen dataclass (in `__post_init__`, after validation)."""
    object.__setattr__(obj, name, value)
