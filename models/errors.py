"""The one exception users see for bad input."""


class InputError(ValueError):
    """Bad user input: wrong shape, out-of-range index, NaN, malformed formula, missing file.

    The message names the offending array (or argument) and, where there is one, the first
    offending index, and says how to fix it.
    """
