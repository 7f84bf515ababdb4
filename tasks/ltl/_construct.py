"""Building the minimal automaton of a formula: progression, then Moore minimisation (internal).

Two constructions share the progression (`_progression.Builder`):

- symbolic (the default): each state's successors are the cubes of its Shannon expansion,
  minimised on decision diagrams (`_guards`), so the cost grows with the atoms a state's
  guards mention, not with the `2 ** n` labels;
- explicit (kept for comparison, at most `MAX_EXPLICIT_ATOMS` atoms): one `(2 ** n,)` row
  of successors per state and Moore refinement on the table.

Both number the minimal automaton breadth-first from the initial state, successors in the
order of the smallest label leading to them, so they return the same automaton.
"""

from __future__ import annotations

import numpy as np

from bcirl.models import InputError

from . import _guards
from ._progression import Builder, show
from .parser import Formula

MAX_EXPLICIT_ATOMS = 16
MAX_STATES = 20_000


def _explore(formula: Formula, atoms: tuple[str, ...], simplify: bool, on_state):
    """Progress from `formula`; `on_state(cubes)` per state with `(mask, value, id)` cubes."""
    builder = Builder(simplify=simplify)
    index = {a: i for i, a in enumerate(atoms)}
    states = [builder.normal(builder.nnf(formula))]
    ids = {states[0].key: 0}
    done = 0
    while done < len(states):
        cubes = []
        for mask, value, target in builder.successors(states[done], index):
            if target.key not in ids:
                ids[target.key] = len(states)
                states.append(target)
                if len(states) > MAX_STATES:
                    raise InputError(f"the automaton exceeds {MAX_STATES} states before "
                                     "minimisation; simplify the specification")
            cubes.append((mask, value, ids[target.key]))
        on_state(cubes)
        done += 1
    return np.array([bool(s.eps) for s in states]), tuple(show(s) for s in states)


def explicit_automaton(formula: Formula, atoms: tuple[str, ...], *, simplify: bool = True):
    """The (unminimised) automaton of progression residuals, as an explicit table.

    Returns:
        `(delta (Q, 2 ** n) int32, accepting (Q,) bool, residual texts)`, state 0 initial.

    Raises:
        InputError: more than `MAX_EXPLICIT_ATOMS` atoms, or too many states.
    """
    if len(atoms) > MAX_EXPLICIT_ATOMS:
        raise InputError(f"the explicit construction tabulates 2 ** {len(atoms)} labels; it "
                         f"takes at most {MAX_EXPLICIT_ATOMS} atoms (the symbolic one more)")
    all_labels = np.arange(1 << len(atoms))
    rows = []

    def on_state(cubes):
        row = np.empty(len(all_labels), np.int32)
        for mask, value, target in cubes:
            row[(all_labels & mask) == value] = target
        rows.append(row)

    accepting, residuals = _explore(formula, atoms, simplify, on_state)
    return np.stack(rows), accepting, residuals


def symbolic_automaton(formula: Formula, atoms: tuple[str, ...], *, simplify: bool = True):
    """The (unminimised) automaton of progression residuals, with cube transitions.

    Returns:
        `(cubes, accepting (Q,) bool, residual texts)`: per state a list of disjoint,
        covering `(mask, value, target)` cubes; state 0 initial.
    """
    rows: list[list[tuple[int, int, int]]] = []
    accepting, residuals = _explore(formula, atoms, simplify, rows.append)
    return rows, accepting, residuals


def _representatives(block: np.ndarray, residuals) -> np.ndarray:
    """Per block, the state with the shortest residual text (the block's display)."""
    rep: dict[int, int] = {}
    for q in np.argsort([len(r) for r in residuals], kind="stable"):
        rep.setdefault(int(block[q]), int(q))
    return np.array([rep[b] for b in range(len(rep))])


def _breadth_first(successors, start: int, count: int) -> list[int]:
    """Blocks in breadth-first order; `successors(b)` lists targets in label order."""
    index = np.full(count, -1)
    order = [start]
    index[start] = 0
    for b in order:  # grows while iterating
        for t in successors(b):
            if index[t] < 0:
                index[t] = len(order)
                order.append(int(t))
    return order


def quotient_explicit(delta: np.ndarray, accepting: np.ndarray, residuals):
    """Minimal automaton of an explicit table: `(delta, accepting, residuals)`."""
    block = accepting.astype(np.int64)
    count = len(set(block.tolist()))
    while True:
        signature = np.ascontiguousarray(np.concatenate([block[:, None], block[delta]], axis=1))
        ids: dict[bytes, int] = {}
        new = np.array([ids.setdefault(row.tobytes(), len(ids)) for row in signature])
        if len(ids) == count:
            break
        block, count = new, len(ids)
    reps = _representatives(new, residuals)
    block_delta = new[delta[reps]]  # (B, L)

    def successors(b):
        _, first = np.unique(block_delta[b], return_index=True)
        return block_delta[b][np.sort(first)]

    order = _breadth_first(successors, int(new[0]), len(reps))
    index = np.empty(len(reps), np.int64)
    index[order] = np.arange(len(order))
    return (index[block_delta[order]].astype(np.int32), accepting[reps[order]],
            tuple(residuals[reps[b]] for b in order))


def quotient_symbolic(cubes, accepting: np.ndarray, residuals):
    """Minimal automaton of cube transitions.

    Returns:
        `(cubes, accepting, residuals, roots)`: the minimal automaton's cubes per state, and
        its per-state diagram ids in a fresh table (equal ids: equal transition functions).
    """
    diagrams = _guards.Diagrams()
    roots = [diagrams.from_cubes(row) for row in cubes]
    block = _guards.moore(diagrams, roots, accepting)
    reps = _representatives(block, residuals)
    memo: dict[int, int] = {}
    block_roots = [diagrams.relabel(roots[r], block.tolist(), memo) for r in reps]

    def successors(b):
        first: dict[int, int] = {}
        for _, value, t in diagrams.cubes(block_roots[b]):
            first[t] = min(first.get(t, value), value)  # value: the cube's smallest label
        return sorted(first, key=first.get)

    order = _breadth_first(successors, int(block[0]), len(reps))
    index = np.empty(len(reps), np.int64)
    index[order] = np.arange(len(order))
    memo = {}
    new_roots = [diagrams.relabel(block_roots[b], index.tolist(), memo) for b in order]
    new_cubes = [sorted(diagrams.cubes(r)) for r in new_roots]
    return (new_cubes, accepting[reps[order]], tuple(residuals[reps[b]] for b in order),
            new_roots)


def _sink(cubes, accepting: np.ndarray) -> int | None:
    for q, row in enumerate(cubes):
        if not accepting[q] and all(t == q for _, _, t in row):
            return q
    return None


def minimal_symbolic(formula: Formula, atoms: tuple[str, ...], simplify: bool):
    """The minimal automaton by the symbolic construction.

    Returns:
        `(dict(cubes=..., sink=...), accepting (Q,), residuals)`: `DFA` keyword arguments.
    """
    cubes, accepting, residuals = symbolic_automaton(formula, atoms,
                                                                simplify=simplify)
    new_cubes, new_accepting, new_residuals, roots = quotient_symbolic(
        cubes, accepting, residuals)
    enters_initial = any(t == 0 for row in cubes for _, _, t in row)
    if not enters_initial and any(roots[q] == roots[0] and new_accepting[q] != new_accepting[0]
                                  for q in range(1, len(roots))):
        # No way back to the initial state, so its accepting bit only decides the empty
        # trace, which is no LTLf trace: flip it to merge the state with its twin.
        flipped = accepting.copy()
        flipped[0] = not flipped[0]
        new_cubes, new_accepting, new_residuals, _ = quotient_symbolic(
            cubes, flipped, residuals)
    return dict(cubes=new_cubes, sink=_sink(new_cubes, new_accepting)), new_accepting, \
        new_residuals


def minimal_explicit(formula: Formula, atoms: tuple[str, ...], simplify: bool):
    """The minimal automaton by the explicit construction (at most `MAX_EXPLICIT_ATOMS`).

    Returns:
        `(dict(delta=..., sink=...), accepting (Q,), residuals)`: `DFA` keyword arguments.
    """
    delta, accepting, residuals = explicit_automaton(formula, atoms,
                                                                simplify=simplify)
    new_delta, new_accepting, new_residuals = quotient_explicit(
        delta, accepting, residuals)
    if not (delta == 0).any() and ((new_delta[1:] == new_delta[0]).all(axis=1)
                                   & (new_accepting[1:] != new_accepting[0])).any():
        flipped = accepting.copy()  # as in minimal_symbolic
        flipped[0] = not flipped[0]
        new_delta, new_accepting, new_residuals = quotient_explicit(
            delta, flipped, residuals)
    loops = (new_delta == np.arange(len(new_delta))[:, None]).all(axis=1) & ~new_accepting
    sink = int(np.argmax(loops)) if loops.any() else None
    return dict(delta=new_delta, sink=sink), new_accepting, new_residuals
