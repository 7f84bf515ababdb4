"""LTLf to a complete, minimal DFA: symbolic formula progression, then Moore minimisation.

The alphabet is the set of atom valuations, encoded as integer labels: bit i of a label is
set iff `dfa.atoms[i]` is true at that step, so there are `2 ** len(atoms)` labels (9 atoms
give 512). The automaton reads the trace's labels from the first step; `initial` is the
state of the empty prefix, and a (non-empty) trace is accepted iff the state after its last
label is accepting. Unreachable states are never built; the rejecting sink, when the
language has one, is explicit (`dfa.sink`) and every other state can still reach acceptance.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Iterable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import InputError

from ._progression import Builder, show
from .parser import ATOM_PATTERN, Formula, check_depth, parse

__all__ = ["DFA", "DFAArrays", "to_dfa", "check_satisfiable", "MAX_ATOMS"]

MAX_ATOMS = 16
_MAX_STATES = 20_000


class DFAArrays(NamedTuple):
    """The automaton as JAX arrays, for `delta[q, label]` inside `jit`.

    Attributes:
        delta: `(Q, 2 ** len(atoms))` int32 transition table.
        accepting: `(Q,)` bool.
        rejecting: `(Q,)` bool, True at the rejecting sink.
        initial: `()` int32, the empty-prefix state.
    """

    delta: jax.Array
    accepting: jax.Array
    rejecting: jax.Array
    initial: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class DFA:
    """A complete deterministic automaton over atom-valuation labels.

    Attributes:
        atoms: sorted atom names; bit i of a label is `atoms[i]`.
        delta: `(Q, 2 ** len(atoms))` int32, `delta[q, label]` the successor (read-only).
        accepting: `(Q,)` bool (read-only).
        initial: the state of the empty prefix (0 for automata built by `to_dfa`).
        sink: the rejecting sink (non-accepting, every label loops), or None if none exists.
        formula: the specification's text (empty if the DFA was built by hand).
        residuals: per state, the formula the rest of the trace must satisfy (for display).
    """

    atoms: tuple[str, ...]
    delta: np.ndarray
    accepting: np.ndarray
    initial: int = 0
    sink: int | None = None
    formula: str = ""
    residuals: tuple[str, ...] = ()

    def __post_init__(self):
        atoms = tuple(self.atoms)
        delta = np.array(self.delta, dtype=np.int32)
        accepting = np.array(self.accepting, dtype=bool)
        num_labels = 1 << len(atoms)
        if delta.ndim != 2 or delta.shape[1] != num_labels or delta.shape[0] == 0:
            raise InputError(f"delta must have shape (Q, 2 ** {len(atoms)} = {num_labels}) "
                             f"with Q >= 1, got {delta.shape}")
        q = delta.shape[0]
        bad = (delta < 0) | (delta >= q)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise InputError(f"delta has state {int(delta[idx])} at {idx}, outside [0, {q})")
        if accepting.shape != (q,):
            raise InputError(f"accepting must have shape ({q},), got {accepting.shape}")
        if not 0 <= int(self.initial) < q:
            raise InputError(f"initial state {self.initial} lies outside [0, {q})")
        if self.sink is not None and (accepting[self.sink] or (delta[self.sink] != self.sink)
                                      .any()):
            raise InputError(f"state {self.sink} is not a rejecting sink")
        delta.setflags(write=False)
        accepting.setflags(write=False)
        residuals = tuple(self.residuals) or tuple(f"q{i}" for i in range(q))
        for name, value in (("atoms", atoms), ("delta", delta), ("accepting", accepting),
                            ("initial", int(self.initial)), ("residuals", residuals)):
            object.__setattr__(self, name, value)

    @property
    def num_states(self) -> int:
        return self.delta.shape[0]

    @property
    def num_labels(self) -> int:
        """The alphabet size, `2 ** len(atoms)`."""
        return self.delta.shape[1]

    @property
    def satisfiable(self) -> bool:
        """Whether some non-empty trace is accepted."""
        seen, frontier = set(), {int(t) for t in self.delta[self.initial]}
        while frontier:
            seen |= frontier
            frontier = {int(t) for q in frontier for t in self.delta[q]} - seen
        return bool(self.accepting[sorted(seen)].any())

    def label(self, atom_set: Collection[str]) -> int:
        """The label of a step where exactly the atoms in `atom_set` are true.

        Raises:
            InputError: if `atom_set` names an atom outside `self.atoms`.
        """
        if isinstance(atom_set, str):
            raise InputError(f"a step is a set of atom names, got the string {atom_set!r} "
                             f"(write {{{atom_set!r}}})")
        out = 0
        for name in atom_set:
            if name not in self.atoms:
                raise InputError(f"unknown atom {name!r}; this automaton's atoms are "
                                 f"{list(self.atoms)}")
            out |= 1 << self.atoms.index(name)
        return out

    def labels(self, trace: Iterable[Collection[str]]) -> np.ndarray:
        """`(T,)` int32 labels of a trace (a sequence of sets of atom names)."""
        out = []
        for t, step in enumerate(trace):
            try:
                out.append(self.label(step))
            except InputError as err:
                raise InputError(f"step {t} of the trace: {err}") from None
        return np.asarray(out, dtype=np.int32)

    def step(self, q: int, label: int) -> int:
        """The successor of state `q` on `label`."""
        if not (0 <= q < self.num_states and 0 <= label < self.num_labels):
            raise InputError(f"state {q} or label {label} out of range "
                             f"([0, {self.num_states}) and [0, {self.num_labels}))")
        return int(self.delta[q, label])

    def run(self, trace: Sequence[Collection[str]]) -> list[int]:
        """The states visited on a trace: `[initial, after step 0, ..., after the last]`."""
        states = [self.initial]
        for label in self.labels(trace):
            states.append(int(self.delta[states[-1], label]))
        return states

    def accepts(self, trace: Sequence[Collection[str]]) -> bool:
        """Whether the trace (a non-empty list of sets of atom names) satisfies the spec.

        Raises:
            InputError: on an empty trace or an unknown atom.
        """
        if len(trace) == 0:
            raise InputError("LTLf traces are non-empty; give at least one step")
        return bool(self.accepting[self.run(trace)[-1]])

    def as_jax(self) -> DFAArrays:
        """The transition table and masks as JAX arrays."""
        rejecting = np.zeros(self.num_states, bool)
        if self.sink is not None:
            rejecting[self.sink] = True
        return DFAArrays(jnp.asarray(self.delta), jnp.asarray(self.accepting),
                         jnp.asarray(rejecting), jnp.asarray(self.initial, jnp.int32))

    def guards(self, q: int) -> dict[int, str]:
        """Successor state -> Boolean guard text (a sum of cubes over the atoms) from `q`."""
        row = self.delta[q]
        return {int(t): " | ".join(_cover(row, self.atoms, int(t))) for t in np.unique(row)}

    def to_dot(self) -> str:
        """The automaton in Graphviz DOT text (no Graphviz needed to produce it)."""
        lines = ["digraph dfa {", "  rankdir=LR;", '  start [shape=point, label=""];']
        if self.formula:
            lines.append(f'  label="{_escape(self.formula)}";')
        for q in range(self.num_states):
            shape = "doublecircle" if self.accepting[q] else "circle"
            style = ", style=filled, fillcolor=lightgrey" if q == self.sink else ""
            tip = _escape(self.residuals[q])
            lines.append(f'  q{q} [shape={shape}{style}, tooltip="{tip}"];')
        lines.append(f"  start -> q{self.initial};")
        for q in range(self.num_states):
            for t, guard in self.guards(q).items():
                lines.append(f'  q{q} -> q{t} [label="{_escape(guard)}"];')
        lines.append("}")
        return "\n".join(lines)

    def draw(self, ax=None, **kwargs):
        """Draw the automaton with matplotlib (see `tasks.ltl._draw.draw_dfa`)."""
        from ._draw import draw_dfa

        return draw_dfa(self, ax, **kwargs)


def _escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"')


def _cover(row: np.ndarray, atoms: tuple[str, ...], target: int) -> list[str]:
    """Cubes (conjunctions of literals) covering the labels of `row` equal to `target`."""
    n = len(atoms)
    # Axis k of the reshaped table is atom n-1-k (label bit i is atoms[i]).
    table = (row == target).reshape((2,) * n) if n else (row == target).reshape(())
    cubes = _cubes(table, list(range(n - 1, -1, -1)))
    return [" & ".join(("" if v else "!") + atoms[i] for i, v in sorted(c)) or "true"
            for c in cubes]


def _cubes(table: np.ndarray, names: list[int]) -> list[list[tuple[int, bool]]]:
    if table.all():
        return [[]]
    if not table.any():
        return []
    for axis in range(table.ndim):  # drop the atoms the function does not depend on
        low, high = np.take(table, 0, axis), np.take(table, 1, axis)
        if (low == high).all():
            return _cubes(low, names[:axis] + names[axis + 1:])
    low, high = np.take(table, 0, 0), np.take(table, 1, 0)
    rest = names[1:]
    return ([[(names[0], False), *c] for c in _cubes(low, rest)]
            + [[(names[0], True), *c] for c in _cubes(high, rest)])


def _check_atoms(atoms: Iterable[str]) -> tuple[str, ...]:
    if isinstance(atoms, str):
        raise InputError(f"atoms must be a collection of names, got the string {atoms!r}")
    names = sorted(set(atoms))
    for name in names:
        if not isinstance(name, str) or not ATOM_PATTERN.fullmatch(name) or name in (
                "true", "false"):
            raise InputError(f"atom {name!r} is not a lower-case name [a-z][a-z0-9_]*")
    if len(names) > MAX_ATOMS:
        raise InputError(f"{len(names)} atoms give 2 ** {len(names)} labels; at most "
                         f"{MAX_ATOMS} atoms are supported")
    return tuple(names)


def _minimise(delta: np.ndarray, accepting: np.ndarray) -> np.ndarray:
    """Moore partition refinement: `(Q,)` block index of each state (blocks = classes)."""
    block = accepting.astype(np.int64)
    count = len(set(block.tolist()))
    while True:
        signature = np.ascontiguousarray(np.concatenate([block[:, None], block[delta]], axis=1))
        ids: dict[bytes, int] = {}
        new = np.array([ids.setdefault(row.tobytes(), len(ids)) for row in signature])
        if len(ids) == count:
            return new
        block, count = new, len(ids)


def _quotient(delta, accepting, residuals, initial):
    """Minimal automaton renumbered in breadth-first order from the initial state."""
    block = _minimise(delta, accepting)
    rep = {}
    for q in np.argsort([len(r) for r in residuals], kind="stable"):
        rep.setdefault(int(block[q]), int(q))  # shortest residual text represents a block
    reps = np.array([rep[b] for b in range(len(rep))])
    block_delta = block[delta[reps]]  # (B, L)
    index = np.full(len(reps), -1)
    order = [int(block[initial])]
    index[order[0]] = 0
    for b in order:  # grows while iterating: breadth-first, labels in increasing order
        row = block_delta[b]
        _, first = np.unique(row, return_index=True)
        for t in row[np.sort(first)]:
            if index[t] < 0:
                index[t] = len(order)
                order.append(int(t))
    new_delta = index[block_delta[order]].astype(np.int32)
    return new_delta, accepting[reps[order]], tuple(residuals[reps[b]] for b in order)


def _sink(delta: np.ndarray, accepting: np.ndarray) -> int | None:
    loops = (delta == np.arange(len(delta))[:, None]).all(axis=1) & ~accepting
    return int(np.argmax(loops)) if loops.any() else None


def progression_automaton(formula: Formula, atoms: tuple[str, ...], *, simplify: bool = True):
    """The (unminimised) automaton of progression residuals reachable from `formula`.

    Returns:
        `(delta (Q, 2 ** n) int32, accepting (Q,) bool, residual texts)`, state 0 initial.
    """
    builder = Builder(simplify=simplify)
    index = {a: i for i, a in enumerate(atoms)}
    all_labels = np.arange(1 << len(atoms))
    states = [builder.normal(builder.nnf(formula))]
    ids = {states[0].key: 0}
    rows = []
    while len(rows) < len(states):
        row = np.empty(len(all_labels), np.int32)
        for mask, value, target in builder.successors(states[len(rows)], index):
            if target.key not in ids:
                ids[target.key] = len(states)
                states.append(target)
                if len(states) > _MAX_STATES:
                    raise InputError(f"the automaton exceeds {_MAX_STATES} states before "
                                     "minimisation; simplify the specification")
            row[(all_labels & mask) == value] = ids[target.key]
        rows.append(row)
    accepting = np.array([bool(s.eps) for s in states])
    return np.stack(rows), accepting, tuple(show(s) for s in states)


def to_dfa(formula: Formula | str, atoms: Iterable[str] | None = None, *,
           simplify: bool = True) -> DFA:
    """Translate an LTLf formula to its complete minimal DFA.

    Args:
        formula: a `Formula` or formula text.
        atoms: the alphabet's atoms. None: those the formula mentions. Given: must include
            every atom of the formula; extra ones (e.g. `'o'` for obstacles the formula
            ignores) widen the alphabet.
        simplify: prune progression states by syntactic implication (keep True; the
            benchmark switches it off to measure its effect).

    Returns:
        The `DFA`, minimal among complete DFAs that agree on every non-empty trace (the
        empty trace is no LTLf trace, so the initial state's accepting bit is whichever makes
        the automaton smaller). Unsatisfiable formulas give the one-state rejecting DFA; see
        `check_satisfiable`.

    Raises:
        InputError: on a malformed formula, one nesting deeper than `MAX_DEPTH`, bad atom
            names, more than `MAX_ATOMS` atoms, a formula atom missing from `atoms`, or an
            automaton too large to build (see `progression_automaton`).
    """
    if isinstance(formula, str):
        formula = parse(formula)
    if not isinstance(formula, Formula):
        raise InputError(f"expected a formula or its text, got {type(formula).__name__}")
    check_depth(formula)  # the translation recurses over the formula; parse checked text
    mentioned = formula.atoms()
    if atoms is None:
        atoms = _check_atoms(mentioned)
    else:
        atoms = _check_atoms(atoms)
        missing = sorted(mentioned - set(atoms))
        if missing:
            raise InputError(f"the formula {str(formula)!r} mentions unknown atom "
                             f"{missing[0]!r}; the known atoms are {list(atoms)}")
    delta, accepting, residuals = progression_automaton(formula, atoms, simplify=simplify)
    new_delta, new_accepting, new_residuals = _quotient(delta, accepting, residuals, 0)
    if not (delta == 0).any() and ((new_delta[1:] == new_delta[0]).all(axis=1)
                                   & (new_accepting[1:] != new_accepting[0])).any():
        # No way back to the initial state, so its accepting bit only decides the empty
        # trace, which is no LTLf trace: flip it to merge the state with its twin.
        flipped = accepting.copy()
        flipped[0] = not flipped[0]
        new_delta, new_accepting, new_residuals = _quotient(delta, flipped, residuals, 0)
    return DFA(atoms, new_delta, new_accepting, 0, _sink(new_delta, new_accepting),
               str(formula), new_residuals)


def check_satisfiable(dfa: DFA) -> DFA:
    """Return `dfa` if some trace satisfies its specification.

    Raises:
        InputError: "unsatisfiable" when no accepting state is reachable by a non-empty trace.
    """
    if not dfa.satisfiable:
        spec = f" {dfa.formula!r}" if dfa.formula else ""
        raise InputError(f"the specification{spec} is unsatisfiable: no finite trace satisfies "
                         "it (its automaton reaches no accepting state); look for contradictory "
                         "requirements such as 'F a & G !a'")
    return dfa
