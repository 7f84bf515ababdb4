"""argparse `type=` functions shared by every `bcirl` command: checked numbers and seeds, so
NaN, infinity and out-of-range values are usage errors (exit 2, one line) at parse time."""

from __future__ import annotations

import argparse
import math

__all__ = ["number", "seed", "SEED_MAX"]


def number(integer: bool, low: float, high: float, *, open_low: bool = False,
           open_high: bool = False):
    """An argparse `type=`: a finite int or float in `[low, high]` (`(low, ...` with
    `open_low`, `..., high)` with `open_high`), so NaN, infinity and out-of-range values are
    refused at parse time."""
    kind = "an integer" if integer else "a finite number"
    interval = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            value = None
        # ints are compared exactly (math.isfinite(10**400) would overflow)
        if value is None or (not integer and not math.isfinite(value)) or not (
                (low < value if open_low else low <= value)
                and (value < high if open_high else value <= high)):
            raise argparse.ArgumentTypeError(f"must be {kind} in {interval}, got {text!r:.40}")
        return value + 0  # -0.0 -> 0.0

    parse.__name__ = "integer" if integer else "number"  # argparse names it in messages
    return parse


SEED_MAX = 2**32 - 1

def seed(text: str) -> int:
    """argparse `type=` of every `--seed`: an integer in [0, 2^32 - 1]. `jax.random.key`
    folds other seeds onto these (2^32 gives the key of 0, -1 that of 2^32 - 1), which would
    repeat a run silently, and overflows beyond 64 bits."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {SEED_MAX}], "
                                         f"got {text!r:.40}")
    return value
