"""The hand-built `DFA(...)` constructor checks every argument in one place (tasks/ltl/dfa.py
`DFA.__init__`): each bad input is one `InputError` naming the argument, never a
TypeError / ValueError / IndexError from inside NumPy, and nothing is silently coerced (a
state 0.7 read as 0, an accepting flag 2 read as True)."""

import numpy as np
import pytest

from bcirl import InputError
from bcirl.tasks.ltl import DFA

# F a over one atom: state 0 waits for a, state 1 accepts and stays
DELTA = [[0, 1], [1, 1]]
CUBES = [[(1, 0, 0), (1, 1, 1)], [(0, 0, 1)]]


def test_valid_tables_and_cubes_build_the_same_automaton():
    for kwargs in (dict(delta=DELTA), dict(delta=np.array(DELTA, np.uint8)),
                   dict(delta=np.array(DELTA, float)), dict(cubes=CUBES),
                   dict(cubes=[[np.array(c) for c in row] for row in CUBES])):
        for accepting in ([False, True], np.array([0, 1]), (0.0, 1.0)):
            dfa = DFA(("a",), accepting=accepting, initial=np.int64(0), **kwargs)
            assert dfa.accepts([set(), {"a"}]) and not dfa.accepts([set()])
            assert dfa.accepting.dtype == bool and dfa.initial == 0
    sink = DFA(("a",), delta=[[1, 0], [1, 1]], accepting=[True, False], sink=np.int32(1))
    assert sink.sink == 1 and isinstance(sink.sink, int)


@pytest.mark.parametrize("kwargs, match", [
    # atoms
    (dict(atoms="ab"), "atoms must be a collection of names, got the string 'ab'"),
    (dict(atoms=("a", "a"), delta=[[0] * 4, [1] * 4]), "name an atom twice"),
    (dict(atoms=("A",)), "atom 'A' is not a lower-case name"),
    (dict(atoms=(3,)), "atom 3 is not a lower-case name"),
    (dict(atoms=[f"x{i}" for i in range(63)], delta=None, cubes=[[(0, 0, 0)]],
          accepting=[True]), "63 atoms: .* at most 62"),
    # the table
    (dict(delta=[[0, 0.7], [1, 1]]), "delta must hold integers; it has 0.7 at"),
    (dict(delta=[["x", 0], [1, 1]]), "delta must hold state indices, got strings"),
    (dict(delta=[[0, 1], [1]]), "delta is not a rectangular array"),
    (dict(delta=[[0, 2**40], [1, 1]]), r"delta has state index 1099511627776 at \(0, 1\), "
                                       r"outside \[0, 2\)"),
    (dict(delta=[[False, True], [True, True]]), "delta must hold state indices, not booleans"),
    (dict(delta=[[0, -1], [1, 1]]), "delta has negative index -1"),
    (dict(delta=[[0, 1, 1], [1, 1, 1]]), r"delta must have shape \(Q, 2 \*\* 1 = 2\)"),
    (dict(delta=DELTA, cubes=CUBES), "either as delta"),
    # the cubes
    (dict(delta=None, cubes=5), "cubes must be a sequence"),
    (dict(delta=None, cubes=[5, [(0, 0, 1)]]), "state 0: its cubes must be a sequence"),
    (dict(delta=None, cubes=[[(1, 0)], [(0, 0, 1)]]), "state 0: cube 0 must be a .* triple"),
    (dict(delta=None, cubes=[[(1, 0, 0), (1, 1, 0.9)], [(0, 0, 1)]]),
     r"state 0: cube 1 must be .* of integers, got \(1, 1, 0.9\)"),
    (dict(delta=None, cubes=[[(True, False, 0), (1, 1, 1)], [(0, 0, 1)]]),
     "cube 0 must be .* of integers"),
    (dict(delta=None, cubes=[[(2, 0, 0), (2, 2, 1)], [(0, 0, 1)]]),
     "names bits outside the 1 atoms"),  # a guard on a bit no atom has
    (dict(delta=None, cubes=[[(1, 0, 0), (1, 1, 2)], [(0, 0, 1)]]),
     r"cube 1 leads to state 2, outside \[0, 2\)"),
    (dict(delta=None, cubes=[[(1, 0, 0), (0, 0, 1)], [(0, 0, 1)]]), "overlap"),
    (dict(delta=None, cubes=[[(1, 0, 0)], [(0, 0, 1)]]), "cover 1 of the 2 labels"),
    # accepting, initial, sink
    (dict(accepting=None), r"accepting must be given: \(2,\) booleans"),
    (dict(accepting=[True]), r"accepting must have shape \(2,\)"),
    (dict(accepting=[0.5, 1]), r"accepting must hold booleans \(or 0 / 1\), got 0.5 at index 0"),
    (dict(accepting=[0, 2]), "got 2 at index 1"),
    (dict(accepting=["no", "yes"]), "accepting must hold booleans, got strings"),
    (dict(initial=0.5), "initial state must be an integer, got 0.5"),
    (dict(initial="x"), "initial state must be an integer, got 'x'"),
    (dict(initial=True), "initial state must be an integer, got True"),
    (dict(initial=2), r"initial state 2 lies outside \[0, 2\)"),
    (dict(initial=-1), r"initial state -1 lies outside \[0, 2\)"),
    (dict(sink=5), r"sink 5 lies outside \[0, 2\)"),
    (dict(sink=-1), r"sink -1 lies outside"),  # would have indexed the last state
    (dict(sink=1.0), "sink must be an integer"),
    (dict(sink=0), "state 0 is not a rejecting sink"),
    # display fields
    (dict(residuals=("x",)), "residuals has 1 entries for 2 states"),
    (dict(residuals=(1, 2)), "residuals must be a sequence of strings"),
    (dict(formula=3), "formula must be the specification's text"),
])
def test_bad_construction_is_one_input_error(kwargs, match):
    args = dict(atoms=("a",), delta=DELTA, accepting=[False, True]) | kwargs
    if "cubes" in kwargs and "delta" not in kwargs:
        args.pop("delta")
    with pytest.raises(InputError, match=match):
        DFA(args.pop("atoms"), **args)
