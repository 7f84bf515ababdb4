"""Strict JSON, the one reader and writer for every JSON file bcirl writes or reads back.

`json.dump` writes NaN and Infinity as bare tokens, which are not JSON (other tools reject
the file) and which `json.load` reads back silently. Here a non-finite number is never
written: `write_json` raises `NonFiniteError` naming the first offending field instead, and
`read_json` refuses the tokens, numbers that overflow to infinity, and malformed text, each
with an `InputError` naming the file.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["NonFiniteError", "find_non_finite", "dumps", "write_json", "loads", "read_json"]


class NonFiniteError(InputError):
    """A value bound for a JSON file is NaN or infinite (JSON cannot hold it)."""


def _plain(value: Any) -> Any:
    """NumPy scalars and arrays as Python numbers and lists (what `json` understands)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def find_non_finite(value: Any, path: str = "") -> str | None:
    """The path (`weights[0][1]`, `variants.prior.median`) of the first NaN or infinite
    number in a JSON-like value, or None when every number is finite."""
    value = _plain(value)
    if isinstance(value, float):
        return None if math.isfinite(value) else (path or "the value")
    if isinstance(value, dict):
        items = ((f"{path}.{key}" if path else str(key), v) for key, v in value.items())
    elif isinstance(value, list | tuple):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(value))
    else:
        return None
    for where, item in items:
        found = find_non_finite(item, where)
        if found is not None:
            return found
    return None


def dumps(value: Any, *, what: str = "JSON output") -> str:
    """`value` as strict JSON text (indented, NumPy values converted).

    Raises:
        NonFiniteError: `value` holds a NaN or infinite number; the message names it.
    """
    where = find_non_finite(value)
    if where is not None:
        raise NonFiniteError(f"{what}: {where} is not a finite number; JSON cannot hold it "
                             f"and nothing was written")
    # allow_nan=False as well: a NaN that slipped past the walk above still never gets out.
    return json.dumps(value, indent=1, allow_nan=False, default=_plain)


def write_json(path: str | os.PathLike, value: Any) -> str:
    """Write `value` to `path` as strict JSON, atomically (a temporary file in the same
    folder, then renamed over `path`), so a reader never sees half a file. Returns the path.

    Raises:
        NonFiniteError: `value` holds a NaN or infinite number (nothing is written).
        OSError: the folder cannot be written.
    """
    path = os.fspath(path)
    text = dumps(value, what=os.path.basename(path))
    handle, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".tmp",
                                   dir=os.path.dirname(path) or ".")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as f:
            f.write(text + "\n")
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _refuse_constant(token: str):
    raise InputError(f"holds the token {token}, which is not JSON (no NaN or infinity)")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise InputError(f"holds the number {text[:40]}, which overflows to infinity")
    return value


def loads(text: str, *, what: str = "JSON input") -> Any:
    """Parse strict JSON: no NaN / Infinity tokens, no numbers that overflow to infinity.

    Raises:
        InputError: malformed or non-strict JSON; the message names `what` and the place.
    """
    try:
        return json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
    except json.JSONDecodeError as err:
        raise InputError(f"{what} is not valid JSON: {err.msg} (line {err.lineno}, column "
                         f"{err.colno})") from None
    except InputError as err:
        raise InputError(f"{what} {err}") from None
    except RecursionError:
        raise InputError(f"{what} is nested too deeply to read") from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise InputError(f"{what} is not valid JSON: {err}") from None


def read_json(path: str | os.PathLike, *, what: str | None = None) -> Any:
    """Read a strict JSON file (UTF-8).

    Raises:
        InputError: missing, unreadable, not UTF-8, or not strict JSON; the message names it.
    """
    what = what or os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise InputError(f"{what} does not exist") from None
    except OSError as err:
        raise InputError(f"{what} cannot be read: {err.strerror or err}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{what} is not UTF-8 text (byte {err.start})") from None
    return loads(text, what=what)
