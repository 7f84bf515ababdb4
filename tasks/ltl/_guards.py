"""Symbolic transitions: guards as cubes and as ordered decision diagrams (internal).

A *cube* `(mask, value, target)` is a conjunction of literals over the atoms: a label `l`
(bit i set iff atom i holds) satisfies it iff `l & mask == value`. The transitions of one
automaton state are a list of pairwise disjoint cubes that together cover every label; their
number grows with the atoms a state's guards *mention*, not with the `2 ** n` labels.

To compare transition functions (minimisation) they are also built as reduced ordered
multi-terminal decision diagrams, hash-consed in one `Diagrams` table: a node tests one atom
bit (smaller bits nearer the root) and a leaf is a target. Two states have the same function
iff their diagrams are the same node, so a Moore refinement round is one dictionary pass.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bcirl.models import InputError

Cube = tuple[int, int, int]


def leaf(target: int) -> int:
    """The diagram id of the leaf `target` (leaves are negative, nodes are >= 0)."""
    return -1 - int(target)


class Diagrams:
    """A table of hash-consed decision-diagram nodes `(bit, low, high)`."""

    def __init__(self):
        self.nodes: list[tuple[int, int, int]] = []
        self._unique: dict[tuple[int, int, int], int] = {}

    def node(self, bit: int, low: int, high: int) -> int:
        """The reduced node testing `bit` (`low` where the atom is false, `high` where true)."""
        if low == high:
            return low
        key = (bit, low, high)
        found = self._unique.get(key)
        if found is None:
            found = self._unique[key] = len(self.nodes)
            self.nodes.append(key)
        return found

    def from_cubes(self, cubes: Sequence[Cube]) -> int:
        """The diagram of disjoint, covering cubes."""
        memo: dict[tuple[Cube, ...], int] = {}

        def build(part: tuple[Cube, ...]) -> int:
            if part in memo:
                return memo[part]
            targets = {t for _, _, t in part}
            if len(targets) == 1:
                out = leaf(targets.pop())
            else:
                union = 0
                for m, _, _ in part:
                    union |= m
                if union == 0:
                    raise InputError("internal error: overlapping guards")  # checked before
                bit = union & -union
                low = tuple((m & ~bit, v & ~bit, t) for m, v, t in part
                            if not m & bit or not v & bit)
                high = tuple((m & ~bit, v & ~bit, t) for m, v, t in part
                             if not m & bit or v & bit)
                out = self.node(bit.bit_length() - 1, build(low), build(high))
            memo[part] = out
            return out

        return build(tuple(cubes))

    def from_table(self, row: np.ndarray) -> int:
        """The diagram of an explicit row `(2 ** n,)` (label l is bit pattern l)."""

        def build(part: np.ndarray, bit: int) -> int:
            if (part == part[0]).all():
                return leaf(int(part[0]))
            low, high = part[0::2], part[1::2]
            if (low == high).all():  # the row does not depend on this bit: one branch only
                return build(low, bit + 1)
            return self.node(bit, build(low, bit + 1), build(high, bit + 1))

        return build(np.asarray(row), 0)

    def relabel(self, root: int, mapping: Sequence[int], memo: dict[int, int]) -> int:
        """The diagram with every leaf `t` replaced by `mapping[t]` (`memo` shared per map)."""
        if root < 0:
            return leaf(mapping[-1 - root])
        if root not in memo:
            bit, low, high = self.nodes[root]
            memo[root] = self.node(bit, self.relabel(low, mapping, memo),
                                   self.relabel(high, mapping, memo))
        return memo[root]

    def cubes(self, root: int) -> list[Cube]:
        """The diagram's paths as disjoint covering cubes, in depth-first order."""
        out, stack = [], [(root, 0, 0)]
        while stack:
            node, mask, value = stack.pop()
            if node < 0:
                out.append((mask, value, -1 - node))
                continue
            bit, low, high = self.nodes[node]
            stack.append((high, mask | 1 << bit, value | 1 << bit))
            stack.append((low, mask | 1 << bit, value))
        return out


def check_cubes(cubes: Sequence[Sequence[Cube]], num_atoms: int) -> tuple[tuple[Cube, ...], ...]:
    """Validate per-state cubes: in range, pairwise disjoint and covering every label.

    Raises:
        InputError: naming the state and the offending cube.
    """
    q_count, full = len(cubes), (1 << num_atoms) - 1
    if q_count == 0:
        raise InputError("an automaton needs at least one state")
    out = []
    for q, row in enumerate(cubes):
        row = tuple((int(m), int(v), int(t)) for m, v, t in row)
        covered = 0
        for i, (m, v, t) in enumerate(row):
            if m & ~full or v & ~m:
                raise InputError(f"state {q}: cube {i} (mask {m}, value {v}) names bits "
                                 f"outside the {num_atoms} atoms or outside its mask")
            if not 0 <= t < q_count:
                raise InputError(f"state {q}: cube {i} leads to state {t}, outside "
                                 f"[0, {q_count})")
            for j, (m2, v2, _) in enumerate(row[:i]):
                if not (v ^ v2) & m & m2:
                    raise InputError(f"state {q}: guards {j} and {i} overlap (a label "
                                     "satisfies both); guards must be disjoint")
            covered += 1 << (num_atoms - bin(m).count("1"))
        if covered != 1 << num_atoms:
            raise InputError(f"state {q}: its guards cover {covered} of the {1 << num_atoms} "
                             "labels; every label needs exactly one successor")
        out.append(row)
    return tuple(out)


def evaluate(cubes: Sequence[Sequence[Cube]], letters: np.ndarray) -> np.ndarray:
    """`(Q, L)` int32 successors of every state on every letter (`letters (L,)` int64)."""
    table = np.empty((len(cubes), len(letters)), np.int32)
    for q, row in enumerate(cubes):
        for m, v, t in row:
            table[q, (letters & m) == v] = t
    return table


def moore(diagrams: Diagrams, roots: Sequence[int], accepting: np.ndarray) -> np.ndarray:
    """Moore partition refinement over diagrams: `(Q,)` block index of each state."""
    block = accepting.astype(np.int64).tolist()
    count = len(set(block))
    while True:
        memo: dict[int, int] = {}
        ids: dict[tuple[int, int], int] = {}
        new = [ids.setdefault((block[q], diagrams.relabel(r, block, memo)), len(ids))
               for q, r in enumerate(roots)]
        if len(ids) == count:
            return np.asarray(new)
        block, count = new, len(ids)
