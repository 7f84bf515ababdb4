"""The product of a labelled tabular MDP with a DFA, and labels from grid regions.

Product state `p = q * S + s` pairs automaton state q with MDP state s. The automaton reads
the label of the state *entered*: acting in `(q, s)` and landing in `s'` gives
`q' = delta[q, labels[s']]`; an episode starts in `(delta[initial, labels[s0]], s0)`, so the
start state's label is read too. Accepting and sink product states are terminal.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from bcirl.models import InputError, TabularMDP

from .dfa import DFA, _check_atoms, check_satisfiable

__all__ = ["product_mdp", "product_state", "labels_from_regions", "check_labels"]


def product_state(q: int, s: int, num_mdp_states: int) -> int:
    """The product index `q * S + s` (inverse: `divmod(p, S)`)."""
    return int(q) * int(num_mdp_states) + int(s)


def check_labels(labels, num_states: int, dfa: DFA) -> np.ndarray:
    """Validate `(S,)` integer labels against the MDP size and the DFA's alphabet.

    Returns:
        The labels as an int32 array.

    Raises:
        InputError: wrong shape, non-integers, or a label outside `[0, 2 ** len(atoms))`.
    """
    arr = np.asarray(labels)
    if arr.shape != (num_states,):
        raise InputError(f"labels must have shape ({num_states},) (one per MDP state), "
                         f"got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"labels must be integers (bit i = atom {list(dfa.atoms)}[i]), got "
                         f"dtype {arr.dtype}")
    bad = (arr < 0) | (arr >= dfa.num_labels)
    if bad.any():
        s = int(np.argmax(bad))
        raise InputError(f"labels[{s}] = {int(arr[s])} lies outside [0, {dfa.num_labels}) for "
                         f"atoms {list(dfa.atoms)}")
    return arr.astype(np.int32)


def product_mdp(mdp: TabularMDP, labels, dfa: DFA, *, terminal_on_accept: bool = True
                ) -> TabularMDP:
    """The product MDP over `Q * S` states (index `q * S + s`).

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
    num_states, q_count = mdp.num_states, dfa.num_states
    labels = check_labels(labels, num_states, dfa)
    next_states = np.asarray(mdp.next_states)
    next_q = dfa.delta[:, labels[next_states]]  # (Q, S, A, K)
    product_next = (next_q * num_states + next_states[None]).astype(np.int32)
    product_next = product_next.reshape(q_count * num_states, *next_states.shape[1:])
    probs = np.broadcast_to(np.asarray(mdp.next_probs)[None],
                            (q_count, *next_states.shape)).reshape(product_next.shape)
    initial = np.zeros(q_count * num_states)
    start_q = dfa.delta[dfa.initial, labels]
    initial[start_q * num_states + np.arange(num_states)] = np.asarray(mdp.initial)
    stop = np.zeros(q_count, bool)
    if terminal_on_accept:
        stop |= dfa.accepting
    if dfa.sink is not None:
        stop[dfa.sink] = True
    terminal = stop[:, None] | np.asarray(mdp.terminal)[None, :]
    return TabularMDP(product_next, np.ascontiguousarray(probs), initial, terminal.reshape(-1),
                      mdp.horizon, mdp.discount)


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
        `(height * width,)` int32 labels, bit i set iff atom i holds in the cell.

    Raises:
        InputError: an atom not in the alphabet, or a cell or rectangle off the grid.
    """
    atoms = dfa_or_atoms.atoms if isinstance(dfa_or_atoms, DFA) else _check_atoms(dfa_or_atoms)
    if len(shape) != 2 or int(shape[0]) < 1 or int(shape[1]) < 1:
        raise InputError(f"shape must be (height, width) with positive sizes, got {shape}")
    shape = (int(shape[0]), int(shape[1]))
    labels = np.zeros(shape, np.int32)
    for atom, items in regions.items():
        if atom not in atoms:
            raise InputError(f"region {atom!r} is not an atom of the specification; the atoms "
                             f"are {list(atoms)}")
        for item in _items(items, shape):
            labels[_region_mask(shape, atom, item)] |= 1 << atoms.index(atom)
    return labels.reshape(-1)
