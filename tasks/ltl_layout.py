"""Layouts for the temporal-logic gridworld: the thesis grid and the `--grid` JSON format.

The `--grid FILE` JSON format::

    {
      "shape": [10, 10],                       # height, width
      "start": [9, 0],                         # start cell (row, col)
      "regions": {"r1": [[4, 0], [5, 1]],      # atom -> cells [row, col] where it holds
                  "o":  [[2, 2], [2, 3]]},
      "slip": 0.0,                             # optional, probability of a random move
      "max_steps": 100                         # optional, episode length limit
    }

Atom names are lower-case identifiers (as in the specification, not `true` or `false`); a
cell may carry several atoms. Checked, with an `InputError` naming the field: integers are
JSON integers (not `true`, `4.7`, `"4"` or `null`), the grid has at most `MAX_CELLS` cells
(checked before anything is allocated), every cell lies on the grid, `slip` is a number in
[0, 1], `max_steps` an integer in [1, `MAX_STEPS`]; the file is UTF-8 JSON of at most
`MAX_FILE_BYTES` bytes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import re
from collections.abc import Mapping

from bcirl.models import InputError

__all__ = ["THESIS_SPEC", "GridLayout", "thesis_grid", "thesis_grid_10", "load_layout",
           "MAX_CELLS",
           "MAX_STEPS", "MAX_FILE_BYTES"]

THESIS_SPEC = "F(r1 & F(r2 & F r3)) & G !o"
_ATOM = re.compile(r"[a-z][a-z0-9_]*")
# A 500 x 500 grid builds its experiment in about a minute on one CPU core (the heuristic
# prior solves one value iteration per automaton state); far larger ones run out of memory.
MAX_CELLS = 250_000
MAX_STEPS = 1_000_000  # episode length limit (an int32 counter; longer episodes never end)
MAX_FILE_BYTES = 32 * 2**20  # room for every cell of a MAX_CELLS grid in several regions


@dataclasses.dataclass(frozen=True)
class GridLayout:
    """A labelled grid.

    Attributes:
        shape: `(height, width)`.
        regions: atom -> tuple of `(row, col)` cells where the atom holds.
        start: start cell `(row, col)`.
        slip: probability that a move is replaced by a uniformly random one.
        max_steps: episode length limit.
    """

    shape: tuple[int, int]
    regions: Mapping[str, tuple[tuple[int, int], ...]]
    start: tuple[int, int]
    slip: float = 0.0
    max_steps: int = 100

    def __post_init__(self):
        if isinstance(self.shape, (str, bytes)) or not _is_pair(self.shape):
            raise InputError(f"grid shape must be [height, width], got {self.shape!r}")
        height = _integer(self.shape[0], "grid shape: height", 1, MAX_CELLS)
        width = _integer(self.shape[1], "grid shape: width", 1, MAX_CELLS)
        if height * width > MAX_CELLS:
            raise InputError(f"grid shape {[height, width]} has {height * width:,} cells; at "
                             f"most {MAX_CELLS:,} are supported")
        if isinstance(self.slip, bool) or not isinstance(self.slip, numbers.Real) or not (
                math.isfinite(self.slip) and 0.0 <= self.slip <= 1.0):
            raise InputError(f"slip must be a number in [0, 1], got {self.slip!r}")
        max_steps = _integer(self.max_steps, "max_steps", 1, MAX_STEPS)
        if not isinstance(self.regions, Mapping):
            raise InputError("grid regions must map each atom to a list of [row, col] cells, "
                             f"got {type(self.regions).__name__}")
        cells = {}
        for atom, where in self.regions.items():
            if not isinstance(atom, str) or not _ATOM.fullmatch(atom) or atom in (
                    "true", "false"):
                raise InputError(f"region name {atom!r} must be a lower-case atom like 'r1' "
                                 "(not true or false)")
            if not isinstance(where, (list, tuple)):
                raise InputError(f"region {atom}: a region is a list of [row, col] cells, got "
                                 f"{where!r:.60}")
            cells[atom] = tuple(_cell(c, height, width, f"region {atom}, cell {i}")
                                for i, c in enumerate(where))
        object.__setattr__(self, "shape", (height, width))
        object.__setattr__(self, "regions", cells)
        object.__setattr__(self, "start", _cell(self.start, height, width, "start"))
        object.__setattr__(self, "slip", float(self.slip))
        object.__setattr__(self, "max_steps", max_steps)

    @property
    def num_cells(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def start_index(self) -> int:
        """The start cell as a state index `row * width + col`."""
        return self.start[0] * self.shape[1] + self.start[1]


def _is_pair(value) -> bool:
    return isinstance(value, (list, tuple)) and len(value) == 2


def _integer(value, what: str, low: float, high: float) -> int:
    """`value` as an int in [low, high]; bools, floats such as 4.7 or 4.0, strings and None
    are refused rather than coerced."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{what} must be an integer, got {value!r:.60}")
    if not low <= value <= high:
        raise InputError(f"{what} must lie in [{low:,}, {high:,}], got {value}")
    return int(value)


def _cell(cell, height: int, width: int, what: str) -> tuple[int, int]:
    if not _is_pair(cell):  # a string such as "03" is no cell
        raise InputError(f"{what}: a cell is [row, col], got {cell!r:.60}")
    r, c = (_integer(x, f"{what}: the {part}", -math.inf, math.inf)
            for x, part in zip(cell, ("row", "column"), strict=True))
    if not (0 <= r < height and 0 <= c < width):
        raise InputError(f"{what}: cell {[r, c]} lies outside the {height} x {width} grid")
    return r, c


def _rect(r0: int, c0: int, r1: int, c1: int) -> tuple[tuple[int, int], ...]:
    return tuple((r, c) for r in range(r0, r1) for c in range(c0, c1))


def thesis_grid() -> GridLayout:
    """The thesis experiment: an 8 x 8 grid, regions R1, R2, R3, obstacles `o`, start `S`.

    The specification `THESIS_SPEC` asks for R1, then R2, then R3, never touching an
    obstacle; the shortest satisfying path has 14 moves, a uniformly random walk satisfies it
    within 100 steps with probability about 0.5%. ::

        . . . . . . 3 3
        . . . . . . 3 3
        . . o o . . . .
        . . . . . . . .
        1 1 . . . o . .
        1 1 . . . o . .
        . . . . . . 2 2
        S . . . . . 2 2
    """
    return GridLayout(
        shape=(8, 8),
        regions={"r1": _rect(4, 0, 6, 2), "r2": _rect(6, 6, 8, 8), "r3": _rect(0, 6, 2, 8),
                 "o": _rect(2, 2, 3, 4) + _rect(4, 5, 6, 6)},
        start=(7, 0),
    )


def thesis_grid_10() -> GridLayout:
    """The thesis grid at its original size, 10 x 10: the same regions scaled (R1, R2, R3 of
    2 x 2 cells, two obstacle walls), start `S`, episodes of 100 steps. The shortest
    satisfying path has 20 moves. ::

        . . . . . . . . 3 3
        . . . . . . . . 3 3
        . . o o o . . . . .
        . . . . . . . . . .
        . . . . . . . . . .
        1 1 . . . . o . . .
        1 1 . . . . o . . .
        . . . . . . . . . .
        . . . . . . . . 2 2
        S . . . . . . . 2 2
    """
    return GridLayout(
        shape=(10, 10),
        regions={"r1": _rect(5, 0, 7, 2), "r2": _rect(8, 8, 10, 10), "r3": _rect(0, 8, 2, 10),
                 "o": _rect(2, 2, 3, 5) + _rect(5, 6, 7, 7)},
        start=(9, 0),
    )


def load_layout(path: str | os.PathLike) -> GridLayout:
    """Read a `--grid` JSON file (format and checks in the module docstring).

    Raises:
        InputError: a missing, unreadable, oversized, non-UTF-8 or invalid JSON file, or
            fields of the wrong form (the message names the field).
    """
    name = os.fspath(path)
    try:
        size = os.path.getsize(name)
    except FileNotFoundError:
        raise InputError(f"grid file {name!r} does not exist") from None
    except (OSError, ValueError) as err:  # ValueError: a NUL in the path
        raise InputError(f"grid file {name!r} cannot be read: {err}") from None
    if size > MAX_FILE_BYTES:  # checked before reading: the parsed JSON would be far larger
        raise InputError(f"grid file {name!r} has {size:,} bytes; at most "
                         f"{MAX_FILE_BYTES:,} are supported")
    try:
        with open(name, encoding="utf-8") as f:
            data = json.load(f, parse_constant=_no_constant)
    except UnicodeDecodeError as err:
        raise InputError(f"grid file {name!r} is not UTF-8 text: byte {err.start} "
                         f"({err.object[err.start:err.start + 1]!r})") from None
    except RecursionError:
        raise InputError(f"grid file {name!r} nests its JSON too deeply") from None
    except (OSError, ValueError) as err:  # ValueError: JSONDecodeError and _no_constant
        raise InputError(f"grid file {name!r} is not readable JSON: {err}") from None
    if not isinstance(data, dict) or not {"shape", "regions", "start"} <= set(data):
        raise InputError(f"grid file {name!r} needs the keys shape, regions, start")
    unknown = set(data) - {"shape", "regions", "start", "slip", "max_steps"}
    if unknown:
        raise InputError(f"grid file has unknown keys {sorted(unknown)}")
    if not isinstance(data["regions"], dict):
        raise InputError("grid regions must map each atom to a list of [row, col] cells")
    # GridLayout checks every field without coercing (JSON lists become tuples there)
    return GridLayout(data["shape"], data["regions"], data["start"], data.get("slip", 0.0),
                      data.get("max_steps", 100))


def _no_constant(token: str):
    """JSON has no NaN or Infinity (Python's reader accepts them by default)."""
    raise ValueError(f"{token} is not a JSON number")
