"""LTLf to a complete, minimal DFA over a symbolic alphabet: formula progression, then Moore
minimisation on decision diagrams.

A label is an atom valuation encoded as an integer: bit i is set iff `dfa.atoms[i]` is true
at that step (`2 ** len(atoms)` labels in all). Transitions are *guards*, not a table: each
state holds disjoint cubes `(mask, value, target)` covering every label (a label `l` takes
the cube with `l & mask == value`), so automata over 30 or 60 atoms stay small. The table an
environment needs is `dfa.table(letters)`: `(Q, L)` over the `L` labels it can actually
produce (`ltl.alphabet(labels)` finds them); `dfa.delta`, the full `(Q, 2 ** n)` table, exists
for at most `MAX_EXPLICIT_ATOMS` atoms. The automaton reads the trace's labels from the first
step; `initial` is the state of the empty prefix, and a (non-empty) trace is accepted iff the
state after its last label is accepting. Unreachable states are never built; the rejecting
sink, when the language has one, is explicit (`dfa.sink`) and every other state can still
reach acceptance.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import InputError
from bcirl.models import _validation as v

from . import _construct, _guards
from ._construct import MAX_EXPLICIT_ATOMS
from .parser import ATOM_PATTERN, Formula, check_depth, parse

__all__ = ["DFA", "DFAArrays", "to_dfa", "check_satisfiable", "MAX_ATOMS",
           "MAX_EXPLICIT_ATOMS", "progression_automaton"]

MAX_ATOMS = 62  # labels are int64 bit patterns
progression_automaton = _construct.explicit_automaton  # the explicit table, for comparison


class DFAArrays(NamedTuple):
    """The automaton as JAX arrays, for `delta[q, letter]` inside `jit`.

    Attributes:
        delta: `(Q, L)` int32 transition table over the letters it was built for (all
            `2 ** len(atoms)` labels by default).
        accepting: `(Q,)` bool.
        rejecting: `(Q,)` bool, True at the rejecting sink.
        initial: `()` int32, the empty-prefix state.
    """

    delta: jax.Array
    accepting: jax.Array
    rejecting: jax.Array
    initial: jax.Array


class DFA:
    """A complete deterministic automaton over atom-valuation labels, with guard transitions.

    Build it with `to_dfa`, or by hand from an explicit table `delta (Q, 2 ** n)` (at most
    `MAX_EXPLICIT_ATOMS` atoms) or from `cubes`: per state, disjoint `(mask, value, target)`
    cubes covering every label. Instances are immutable; equality is identity.

    Attributes:
        atoms: atom names; bit i of a label is `atoms[i]` (`to_dfa` sorts them; a hand-built
            DFA keeps the order given).
        cubes: per state, a tuple of `(mask, value, target)` cubes (the guards).
        accepting: `(Q,)` bool (read-only).
        initial: the state of the empty prefix (0 for automata built by `to_dfa`).
        sink: the rejecting sink (non-accepting, every label loops), or None if none exists.
        formula: the specification's text (empty if the DFA was built by hand).
        residuals: per state, the formula the rest of the trace must satisfy (for display).

    Raises:
        InputError: bad atom names (or repeated, or more than `MAX_ATOMS`); a table of the
            wrong shape or dtype (booleans, non-whole floats, strings) or with states out of
            range; cubes that are not `(mask, value, target)` integer triples, name bits
            outside the atoms, lead outside `[0, Q)`, overlap or leave a label without
            successor; `accepting` not `(Q,)` booleans (or 0 / 1); `initial` or `sink` not an
            integer state in range (booleans refused), or a `sink` that is not a rejecting
            sink; `residuals` not one string per state.
    """

    def __init__(self, atoms: Sequence[str], delta=None, accepting=None, initial: int = 0,
                 sink: int | None = None, formula: str = "", residuals: Sequence[str] = (),
                 *, cubes=None):
        # Every argument is checked here, before anything is derived from it.
        atoms = _check_atom_names(atoms, "the DFA's atoms")
        if len(set(atoms)) != len(atoms):
            raise InputError(f"the DFA's atoms name an atom twice: {list(atoms)} (atom i is "
                             "bit i of a label)")
        if len(atoms) > MAX_ATOMS:
            raise InputError(f"{len(atoms)} atoms: labels are 64-bit integers, so at most "
                             f"{MAX_ATOMS} atoms are supported")
        if (delta is None) == (cubes is None):
            raise InputError("give the transitions either as delta (Q, 2 ** n) or as cubes")
        table = None
        if delta is not None:
            table = _check_delta(delta, len(atoms))
            diagrams = _guards.Diagrams()
            cubes = [sorted(diagrams.cubes(diagrams.from_table(row))) for row in table]
            table.setflags(write=False)
        else:
            cubes = _check_cube_rows(cubes)
        cubes = _guards.check_cubes(cubes, len(atoms))
        q = len(cubes)
        accepting = _check_accepting(accepting, q)
        initial = _index("initial state", initial, q)
        if sink is not None:
            sink = _index("sink", sink, q)
            if accepting[sink] or any(t != sink for _, _, t in cubes[sink]):
                raise InputError(f"state {sink} is not a rejecting sink")
        if not isinstance(formula, str):
            raise InputError(f"formula must be the specification's text, got "
                             f"{type(formula).__name__}")
        if isinstance(residuals, str) or not all(isinstance(r, str) for r in residuals):
            raise InputError("residuals must be a sequence of strings, one per state")
        if residuals and len(residuals) != q:
            raise InputError(f"residuals has {len(residuals)} entries for {q} states")
        accepting.setflags(write=False)
        self.atoms, self.cubes, self.accepting = atoms, cubes, accepting
        self.initial, self.sink, self.formula = initial, sink, formula
        self.residuals = tuple(residuals) or tuple(f"q{i}" for i in range(q))
        self._delta = table

    def __setattr__(self, name, value):
        if name in getattr(self, "__dict__", {}) and name != "_delta":
            raise AttributeError(f"DFA is immutable; cannot set {name!r}")
        object.__setattr__(self, name, value)

    def __repr__(self) -> str:
        return (f"DFA({self.num_states} states, atoms={list(self.atoms)}, "
                f"formula={self.formula!r})")

    @property
    def num_states(self) -> int:
        return len(self.cubes)

    @property
    def num_labels(self) -> int:
        """The alphabet size, `2 ** len(atoms)`."""
        return 1 << len(self.atoms)

    @property
    def delta(self) -> np.ndarray:
        """The explicit `(Q, 2 ** len(atoms))` int32 table (read-only).

        Raises:
            InputError: over more than `MAX_EXPLICIT_ATOMS` atoms (use `table(letters)`).
        """
        if self._delta is None:
            if len(self.atoms) > MAX_EXPLICIT_ATOMS:
                raise InputError(
                    f"this automaton has {len(self.atoms)} atoms, so its explicit table would "
                    f"have 2 ** {len(self.atoms)} columns (at most {MAX_EXPLICIT_ATOMS} atoms); "
                    "use dfa.table(letters) over the labels your environment produces "
                    "(ltl.alphabet(labels) lists them)")
            table = self.table(np.arange(self.num_labels))
            table.setflags(write=False)
            self._delta = table
        return self._delta

    def successors(self, q: int) -> list[int]:
        """The distinct successor states of `q`, sorted."""
        return sorted({t for _, _, t in self.cubes[q]})

    @property
    def satisfiable(self) -> bool:
        """Whether some non-empty trace is accepted."""
        seen, frontier = set(), set(self.successors(self.initial))
        while frontier:
            seen |= frontier
            frontier = {t for q in frontier for t in self.successors(q)} - seen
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
        """`(T,)` int64 labels of a trace (a sequence of sets of atom names)."""
        out = []
        for t, step in enumerate(trace):
            try:
                out.append(self.label(step))
            except InputError as err:
                raise InputError(f"step {t} of the trace: {err}") from None
        return np.asarray(out, dtype=np.int64)

    def check_letters(self, letters, name: str = "letters") -> np.ndarray:
        """Validate integer labels (any shape) against the alphabet; returns them as int64.

        Any integer type is accepted (NumPy signed or unsigned, Python ints of any size);
        booleans, floats (even whole ones: a float holds no 62-bit pattern exactly), strings
        and objects are refused.

        Raises:
            InputError: non-integers, or a label outside `[0, 2 ** len(atoms))`, naming the
                first offending index and its value as given.
        """
        return check_label_values(letters, self.num_labels, name,
                                  f" for atoms {list(self.atoms)}")

    def table(self, letters) -> np.ndarray:
        """`(Q, L)` int32 successors on the labels `letters (L,)` (column j: `letters[j]`).

        Raises:
            InputError: a label outside the alphabet.
        """
        letters = self.check_letters(letters).reshape(-1)
        return _guards.evaluate(self.cubes, letters)

    def step(self, q: int, label: int) -> int:
        """The successor of state `q` on `label`.

        Raises:
            InputError: `q` or `label` not an integer (booleans and floats included) or out of
                range (`[0, Q)` and `[0, 2 ** len(atoms))`).
        """
        q = _index("state", q, self.num_states)
        label = _index("label", label, self.num_labels)
        for mask, value, target in self.cubes[q]:
            if label & mask == value:
                return target
        raise InputError("internal error: guards do not cover the label")  # checked at init

    def run(self, trace: Sequence[Collection[str]]) -> list[int]:
        """The states visited on a trace: `[initial, after step 0, ..., after the last]`."""
        states = [self.initial]
        for label in self.labels(trace):
            states.append(self.step(states[-1], int(label)))
        return states

    def accepts(self, trace: Sequence[Collection[str]]) -> bool:
        """Whether the trace (a non-empty list of sets of atom names) satisfies the spec.

        Raises:
            InputError: on an empty trace or an unknown atom.
        """
        if len(trace) == 0:
            raise InputError("LTLf traces are non-empty; give at least one step")
        return bool(self.accepting[self.run(trace)[-1]])

    def as_jax(self, letters=None) -> DFAArrays:
        """The transition table over `letters (L,)` (default: every label) and the masks as
        JAX arrays; index the table by letter position, not by label."""
        table = self.delta if letters is None else self.table(letters)
        rejecting = np.zeros(self.num_states, bool)
        if self.sink is not None:
            rejecting[self.sink] = True
        return DFAArrays(jnp.asarray(table), jnp.asarray(self.accepting),
                         jnp.asarray(rejecting), jnp.asarray(self.initial, jnp.int32))

    def guards(self, q: int) -> dict[int, str]:
        """Successor state -> Boolean guard text (a sum of cubes over the atoms) from `q`."""
        out: dict[int, list[str]] = {}
        for mask, value, target in self.cubes[q]:
            lits = [("" if value >> i & 1 else "!") + a for i, a in enumerate(self.atoms)
                    if mask >> i & 1]
            out.setdefault(target, []).append(" & ".join(lits) or "true")
        return {t: " | ".join(out[t]) for t in sorted(out)}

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


def _index(name: str, value, upper: int) -> int:
    """A Python or NumPy integer (not a boolean) in `[0, upper)`, as an int."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise InputError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    if not 0 <= int(value) < upper:  # int() is exact for every NumPy integer type
        raise InputError(f"{name} {int(value)} lies outside [0, {upper})")
    return int(value)


def check_label_values(values, num_labels: int, name: str = "labels",
                       context: str = "") -> np.ndarray:
    """Validate integer labels (any shape) in `[0, num_labels)`; returns them as int64.

    Checked in the values' own type before any cast: a uint64 label of 2 ** 63 cast first
    would read as a negative int64, and Python ints beyond the int64 range arrive as float64
    or object arrays, which are read exactly here.

    Raises:
        InputError: booleans, floats, strings or objects, or a label out of range (naming
            the first offending index and the value as given).
    """
    try:
        arr = values if isinstance(values, np.ndarray) else np.asarray(values)
    except (ValueError, TypeError) as err:  # ragged
        raise InputError(f"{name} is not a rectangular array of integers ({err})") from None
    if arr.size and (arr.dtype.kind == "O" or (arr.dtype.kind == "f"
                                               and not isinstance(values, np.ndarray))):
        # Python ints beyond the int64 range arrive as float64 or objects: read them exactly.
        exact = np.asarray(values, dtype=object)
        if not all(isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)
                   for x in exact.reshape(-1)):
            shown = "Python objects" if arr.dtype.kind == "O" else f"dtype {arr.dtype}"
            raise InputError(f"{name} must be integers (bit i = atom i), got {shown}")
        arr = exact
    kind = arr.dtype.kind
    if kind == "b" and arr.size:
        raise InputError(f"{name} must be integers (bit i = atom i), not booleans")
    if kind not in "iuO" and arr.size:
        raise InputError(f"{name} must be integers (bit i = atom i), got dtype {arr.dtype}")
    if not arr.size:
        return np.zeros(arr.shape, np.int64)
    bad = arr < 0 if kind in "iO" else np.zeros(arr.shape, bool)
    # Compare in the array's own dtype only where the bound fits in it (no uint8 can exceed
    # 2 ** 62, and NumPy refuses to compare one with it).
    if kind == "O" or num_labels <= np.iinfo(arr.dtype).max:
        bad = bad | (arr >= num_labels)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f"[{idx[0]}]" if len(idx) == 1 else str(list(idx))
        raise InputError(f"{name}{where} = {int(arr[idx])} lies outside [0, {num_labels})"
                         f"{context}")
    return arr.astype(np.int64)


def _escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"')


def _check_atom_names(atoms: Iterable[str], what: str = "atoms") -> tuple[str, ...]:
    """The atom names in the order given, each a lower-case name other than true/false."""
    if isinstance(atoms, str):
        raise InputError(f"{what} must be a collection of names, got the string {atoms!r}")
    try:
        given = tuple(atoms)
    except TypeError:
        raise InputError(f"{what} must be a collection of names, got {atoms!r}") from None
    for name in given:  # before sorting, which would fail on mixed types with a TypeError
        if not isinstance(name, str) or not ATOM_PATTERN.fullmatch(name) or name in (
                "true", "false"):
            raise InputError(f"atom {name!r} is not a lower-case name [a-z][a-z0-9_]*")
    return given


def _check_delta(delta, num_atoms: int) -> np.ndarray:
    """`(Q, 2 ** n)` integer states in `[0, Q)`, checked in their own dtype, as int32."""
    if num_atoms > MAX_EXPLICIT_ATOMS:
        raise InputError(f"an explicit table over {num_atoms} atoms has 2 ** {num_atoms} "
                         f"columns; give cubes instead (at most {MAX_EXPLICIT_ATOMS} atoms for "
                         "delta)")
    array = v.as_array("delta", delta)
    num_labels = 1 << num_atoms
    if array.ndim != 2 or array.shape[1] != num_labels or array.shape[0] == 0:
        raise InputError(f"delta must have shape (Q, 2 ** {num_atoms} = {num_labels}) with "
                         f"Q >= 1, got {array.shape}")
    return v.index_array("delta", array, upper=array.shape[0], what="state")


def _check_cube_rows(cubes) -> list[list[tuple[int, int, int]]]:
    """Per state, a sequence of `(mask, value, target)` integer triples (ranges are checked
    by `_guards.check_cubes`)."""
    def integer(x):
        return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)

    if isinstance(cubes, str | bytes) or not isinstance(cubes, Iterable):
        raise InputError(f"cubes must be a sequence (one entry per state) of sequences of "
                         f"(mask, value, target) cubes, got {type(cubes).__name__}")
    rows = []
    for q, row in enumerate(cubes):
        if isinstance(row, str | bytes) or not isinstance(row, Iterable):
            raise InputError(f"state {q}: its cubes must be a sequence of (mask, value, "
                             f"target) triples, got {row!r:.60}")
        out = []
        for i, cube in enumerate(row):
            if isinstance(cube, str | bytes) or not isinstance(cube, Iterable) or len(
                    cube := tuple(cube)) != 3 or not all(integer(x) for x in cube):
                raise InputError(f"state {q}: cube {i} must be a (mask, value, target) triple "
                                 f"of integers, got {cube!r:.60}")
            out.append(tuple(int(x) for x in cube))
        rows.append(out)
    return rows


def _check_accepting(accepting, q: int) -> np.ndarray:
    """`(Q,)` booleans (or 0 / 1), as a bool array."""
    if accepting is None:
        raise InputError(f"accepting must be given: ({q},) booleans, one per state")
    array = v.as_array("accepting", accepting)
    if array.shape != (q,):
        raise InputError(f"accepting must have shape ({q},), one per state, got {array.shape}")
    if v.kind(array) not in "biuf":
        raise InputError(f"accepting must hold booleans, got {v.describe_dtype(array)}")
    off = (array != 0) & (array != 1)
    if off.any():
        idx = v.first_index(off)
        raise InputError(f"accepting must hold booleans (or 0 / 1), got {array[idx]} at "
                         f"index {idx[0]}")
    return array.astype(bool)


def _check_atoms(atoms: Iterable[str]) -> tuple[str, ...]:
    names = sorted(set(_check_atom_names(atoms)))
    if len(names) > MAX_ATOMS:
        raise InputError(f"{len(names)} atoms: labels are 64-bit integers, so at most "
                         f"{MAX_ATOMS} atoms are supported")
    return tuple(names)


def to_dfa(formula: Formula | str, atoms: Iterable[str] | None = None, *,
           simplify: bool = True, explicit: bool = False) -> DFA:
    """Translate an LTLf formula to its complete minimal DFA.

    Args:
        formula: a `Formula` or formula text.
        atoms: the alphabet's atoms. None: those the formula mentions. Given: must include
            every atom of the formula; extra ones (e.g. `'o'` for obstacles the formula
            ignores) widen the alphabet.
        simplify: prune progression states by syntactic implication (keep True; the
            benchmark switches it off to measure its effect).
        explicit: build the old way, one successor per label of the `2 ** n` alphabet and
            Moore refinement on the table (at most `MAX_EXPLICIT_ATOMS` atoms; for
            comparison: the automaton is the same).

    Returns:
        The `DFA`, minimal among complete DFAs that agree on every non-empty trace (the
        empty trace is no LTLf trace, so the initial state's accepting bit is whichever makes
        the automaton smaller). Unsatisfiable formulas give the one-state rejecting DFA; see
        `check_satisfiable`.

    Raises:
        InputError: on a malformed formula, one nesting deeper than `MAX_DEPTH`, bad atom
            names, more than `MAX_ATOMS` atoms (`MAX_EXPLICIT_ATOMS` with `explicit`), a
            formula atom missing from `atoms`, or an automaton too large to build.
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
    build = _construct.minimal_explicit if explicit else _construct.minimal_symbolic
    transitions, accepting, residuals = build(formula, atoms, simplify)
    return DFA(atoms, accepting=accepting, formula=str(formula), residuals=residuals,
               **transitions)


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
