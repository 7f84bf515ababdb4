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

Atom names are lower-case identifiers (as in the specification); a cell may carry several.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Mapping, Sequence

from bcirl.models import InputError

__all__ = ["THESIS_SPEC", "GridLayout", "thesis_grid", "load_layout"]

THESIS_SPEC = "F(r1 & F(r2 & F r3)) & G !o"
_ATOM = re.compile(r"[a-z][a-z0-9_]*$")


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
        height, width = (int(x) for x in self.shape)
        if height < 1 or width < 1:
            raise InputError(f"grid shape must be positive, got {self.shape}")
        if not 0.0 <= float(self.slip) <= 1.0:
            raise InputError(f"slip must lie in [0, 1], got {self.slip}")
        if int(self.max_steps) < 1:
            raise InputError(f"max_steps must be >= 1, got {self.max_steps}")
        cells = {}
        for atom, where in self.regions.items():
            if not isinstance(atom, str) or not _ATOM.match(atom):
                raise InputError(f"region name {atom!r} must be a lower-case atom like 'r1'")
            cells[atom] = tuple(_cell(c, height, width, f"region {atom}") for c in where)
        object.__setattr__(self, "shape", (height, width))
        object.__setattr__(self, "regions", cells)
        object.__setattr__(self, "start", _cell(self.start, height, width, "start"))

    @property
    def num_cells(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def start_index(self) -> int:
        """The start cell as a state index `row * width + col`."""
        return self.start[0] * self.shape[1] + self.start[1]


def _cell(cell, height: int, width: int, what: str) -> tuple[int, int]:
    if not isinstance(cell, Sequence) or len(cell) != 2:
        raise InputError(f"{what}: a cell is [row, col], got {cell!r}")
    try:
        r, c = int(cell[0]), int(cell[1])
    except (TypeError, ValueError):
        raise InputError(f"{what}: a cell is [row, col] of integers, got {cell!r}") from None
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


def load_layout(path: str | os.PathLike) -> GridLayout:
    """Read a `--grid` JSON file (format in the module docstring).

    Raises:
        InputError: missing file, invalid JSON, or fields of the wrong form.
    """
    try:
        with open(path) as f:
            data = json.load(f)
    except FileNotFoundError:
        raise InputError(f"grid file {os.fspath(path)!r} does not exist") from None
    except (OSError, json.JSONDecodeError) as err:
        raise InputError(f"grid file {os.fspath(path)!r} is not readable JSON: {err}") from None
    if not isinstance(data, dict) or not {"shape", "regions", "start"} <= set(data):
        raise InputError(f"grid file {os.fspath(path)!r} needs the keys shape, regions, start")
    unknown = set(data) - {"shape", "regions", "start", "slip", "max_steps"}
    if unknown:
        raise InputError(f"grid file has unknown keys {sorted(unknown)}")
    shape, regions = data["shape"], data["regions"]
    if not isinstance(shape, list) or len(shape) != 2:
        raise InputError(f"grid shape must be [height, width], got {shape!r}")
    if not isinstance(regions, dict) or not all(isinstance(v, list) for v in regions.values()):
        raise InputError("grid regions must map each atom to a list of [row, col] cells")
    return GridLayout(tuple(shape), regions, data["start"], float(data.get("slip", 0.0)),
                      int(data.get("max_steps", 100)))
