"""The product of a labelled tabular MDP with a DFA, and labels from grid regions.

Product state `p = q * S + s` pairs automaton state q with MDP state s. The automaton reads
the label of the state *entered*: acting in `(q, s)` and landing in `s'` gives
`q' = delta(q, labels[s'])`; an episode starts in `(delta(initial, labels[s0]), s0)`, so the
start state's label is read too. Accepting and sink product states are terminal.

Labels are atom valuations (bit i: `dfa.atoms[i]`), but an MDP shows only a few of the
`2 ** n`: `alphabet(labels)` lists the distinct ones (`letters (L,)`) and gives each state
its letter id, and the automaton is tabulated over those letters only (`dfa.table(letters)`,
`(Q, L)`), so the product costs O(Q * S * A * K) whatever the number of atoms.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from bcirl.models import InputError, TabularMDP

from .dfa import DFA, MAX_ATOMS, _check_atoms, check_label_values, check_satisfiable

__all__ = ["product_mdp", "table_product_mdp", "product_state", "labels_from_regions",
           "check_labels", "alphabet"]


def product_state(q: int, s: int, num_mdp_states: int) -> int:
    """The product index `q * S + s` (inverse: `divmod(p, S)`)."""
    return int(q) * int(num_mdp_states) + int(s)


def check_labels(labels, num_states: int, dfa: DFA) -> np.ndarray:
    """Validate `(S,)` integer labels against the MDP size and the DFA's alphabet.

    Returns:
        The labels as an int64 array.

    Raises:
        InputError: wrong shape, non-integers, or a label outside `[0, 2 ** len(atoms))`.
    """
    arr = np.asarray(labels)
    if arr.shape != (num_states,):
        raise InputError(f"labels must have shape ({num_states},) (one per MDP state), "
                         f"got {arr.shape}")
    return dfa.check_letters(arr, "labels")


def alphabet(labels) -> tuple[np.ndarray, np.ndarray]:
    """The letters an MDP actually shows, and each state's letter id.

    Args:
        labels: `(S,)` integer labels (atom valuations).

    Returns:
        `(letters (L,) int64, ids (S,) int32)`: the sorted distinct labels and, per state, the
        position of its label in `letters` (`letters[ids] == labels`).

    Raises:
        InputError: labels that are not a 1-D array of integers in `[0, 2 ** MAX_ATOMS)`
            (any integer type; booleans and floats refused, see `DFA.check_letters`).
    """
    arr = check_label_values(labels, 1 << MAX_ATOMS, "labels",
                             f" (atom valuations over at most {MAX_ATOMS} atoms)")
    if arr.ndim != 1 or arr.size == 0:
        raise InputError(f"labels must be a non-empty (S,) array of non-negative integers, got "
                         f"shape {arr.shape}")
    letters, ids = np.unique(arr, return_inverse=True)
    return letters, ids.astype(np.int32)


def table_product_mdp(mdp: TabularMDP, ids, table, accepting, initial: int,
                      stop=None) -> TabularMDP:
    """The product MDP of `mdp` with an automaton given as a table over letters.

    Args:
        mdp: the labelled MDP (S states).
        ids: `(S,)` int letter id of each state, columns of `table`.
        table: `(Q, L)` int automaton transitions over the letters.
        accepting: `(Q,)` bool.
        initial: the automaton's initial state.
        stop: `(Q,)` bool automaton states that end the episode (default: accepting).

    Returns:
        A `TabularMDP` over `Q * S` states (index `q * S + s`); the MDP's own terminal states
        stay terminal and its `action_mask` holds in every automaton state.

    Raises:
        InputError: ids outside the table's columns or tables of mismatched shapes.
    """
    table, ids = np.asarray(table), np.asarray(ids)
    q_count, num_states = table.shape[0], mdp.num_states
    accepting = np.asarray(accepting, bool)
    if table.ndim != 2 or accepting.shape != (q_count,) or ids.shape != (num_states,):
        raise InputError(f"table (Q, L) {table.shape}, accepting (Q,) {accepting.shape} and ids "
                         f"({num_states},) {ids.shape} do not fit together")
    if ids.size and (ids.min() < 0 or ids.max() >= table.shape[1]):
        raise InputError(f"letter ids must lie in [0, {table.shape[1]}), the table's columns")
    next_states = np.asarray(mdp.next_states)
    next_q = table[:, ids[next_states]]  # (Q, S, A, K)
    product_next = (next_q * num_states + next_states[None]).astype(np.int32)
    product_next = product_next.reshape(q_count * num_states, *next_states.shape[1:])
    probs = np.broadcast_to(np.asarray(mdp.next_probs)[None],
                            (q_count, *next_states.shape)).reshape(product_next.shape)
    start = np.zeros(q_count * num_states)
    start_q = table[int(initial), ids]
    start[start_q * num_states + np.arange(num_states)] = np.asarray(mdp.initial)
    stop = accepting if stop is None else np.asarray(stop, bool)
    terminal = stop[:, None] | np.asarray(mdp.terminal)[None, :]
    # the product keeps the base MDP's available actions in every automaton state
    mask = None if mdp.action_mask is None else np.tile(np.asarray(mdp.action_mask),
                                                        (q_count, 1))
    return TabularMDP(product_next, np.ascontiguousarray(probs), start, terminal.reshape(-1),
                      mdp.horizon, mdp.discount, action_mask=mask)


def product_mdp(mdp: TabularMDP, labels, dfa: DFA, *, terminal_on_accept: bool = True
                ) -> TabularMDP:
    """The product MDP over `Q * S` states (index `q * S + s`).

    The automaton is tabulated over the letters the MDP shows (`alphabet(labels)`), never
    over all `2 ** len(atoms)` labels.

    Args:
        mdp: the labelled MDP (S states, A actions, K successors).
        labels: `(S,)` int, the label of each state (bit i set iff `dfa.atoms[i]` holds there).
        dfa: the specification's automaton.
        terminal_on_accept: make accepting product states terminal (the episode ends once the
            trace so far satisfies the specification). Sink states are always terminal, and
            so are the MDP's own terminal states.

    Returns:
        A `TabularMDP` with the same actions, K, and horizon or discount as `mdp`.

    Raises:
        InputError: bad labels, or an unsatisfiable specification.
    """
    check_satisfiable(dfa)
    labels = check_labels(labels, mdp.num_states, dfa)
    letters, ids = alphabet(labels)
    stop = np.zeros(dfa.num_states, bool)
    if terminal_on_accept:
        stop |= dfa.accepting
    if dfa.sink is not None:
        stop[dfa.sink] = True
    return table_product_mdp(mdp, ids, dfa.table(letters), dfa.accepting, dfa.initial, stop)


def _region_mask(shape: tuple[int, int], atom: str, item) -> np.ndarray:
    height, width = shape
    mask = np.zeros(shape, bool)
    arr = np.asarray(item)
    if arr.dtype == bool and arr.shape == shape:
        return arr.copy()
    if arr.shape == (2,) and np.issubdtype(arr.dtype, np.integer):
        r, c = (int(x) for x in arr)
        if not (0 <= r < height and 0 <= c < width):
            raise InputError(f"region {atom!r}: cell {(r, c)} lies outside the "
                             f"{height} x {width} grid")
        mask[r, c] = True
        return mask
    if arr.shape == (4,) and np.issubdtype(arr.dtype, np.integer):
        r0, c0, r1, c1 = (int(x) for x in arr)
        if not (0 <= r0 < r1 <= height and 0 <= c0 < c1 <= width):
            raise InputError(f"region {atom!r}: rectangle {(r0, c0, r1, c1)} (rows r0:r1, "
                             f"columns c0:c1, half-open) lies outside the {height} x {width} "
                             "grid or is empty")
        mask[r0:r1, c0:c1] = True
        return mask
    raise InputError(f"region {atom!r}: {item!r} is neither a cell (row, col), a rectangle "
                     f"(row0, col0, row1, col1) nor a {height} x {width} bool mask")


def _items(items, shape: tuple[int, int]) -> list:
    """A region's list of cells / rectangles / masks (a lone one may come unwrapped)."""
    if isinstance(items, list):
        return items
    try:
        arr = np.asarray(items)
    except ValueError:  # ragged: a tuple mixing cells and rectangles
        return list(items)
    if (arr.ndim == 1 and arr.shape in ((2,), (4,))) or (arr.dtype == bool
                                                         and arr.shape == shape):
        return [items]
    return list(items)


def labels_from_regions(shape: Sequence[int], regions: Mapping[str, object],
                        dfa_or_atoms: DFA | Iterable[str]) -> np.ndarray:
    """Per-cell labels of a grid whose regions make atoms true.

    Args:
        shape: `(height, width)`; cell `(row, col)` is state `row * width + col`.
        regions: atom -> a list of cells `(row, col)`, half-open rectangles
            `(row0, col0, row1, col1)` or `(height, width)` bool masks (a single cell or
            rectangle may be given without the list). Regions may overlap.
        dfa_or_atoms: the DFA (its `atoms` fix the bit order) or the atom names (sorted).

    Returns:
        `(height * width,)` int32 labels (int64 beyond 31 atoms), bit i set iff atom i holds
        in the cell.

    Raises:
        InputError: an atom not in the alphabet, or a cell or rectangle off the grid.
    """
    atoms = dfa_or_atoms.atoms if isinstance(dfa_or_atoms, DFA) else _check_atoms(dfa_or_atoms)
    if len(shape) != 2 or int(shape[0]) < 1 or int(shape[1]) < 1:
        raise InputError(f"shape must be (height, width) with positive sizes, got {shape}")
    shape = (int(shape[0]), int(shape[1]))
    labels = np.zeros(shape, np.int32 if len(atoms) <= 31 else np.int64)
    for atom, items in regions.items():
        if atom not in atoms:
            raise InputError(f"region {atom!r} is not an atom of the specification; the atoms "
                             f"are {list(atoms)}")
        for item in _items(items, shape):
            labels[_region_mask(shape, atom, item)] |= 1 << atoms.index(atom)
    return labels.reshape(-1)
