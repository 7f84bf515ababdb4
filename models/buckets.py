"""Bucketed sizes: a leading dimension rounded up so that data of similar sizes share compiled
programs (a jitted function compiles once per input shape)."""

from __future__ import annotations

import math

__all__ = ["bucket_size"]


def bucket_size(n: int) -> int:
    """The smallest of 1, 2, 3, 4, 6, 8, 12, 16, 24, ... (2^k and 3 * 2^(k-1)) that is >= n;
    padding wastes at most a third."""
    if n <= 4:
        return max(int(n), 1)
    k = math.ceil(math.log2(n))
    return 3 * 2 ** (k - 2) if 3 * 2 ** (k - 2) >= n else 2**k
