"""Tests for tasks/ltl/dfa.py: LTLf -> complete minimal DFA, checked against the reference."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl import InputError
from bcirl.tasks.ltl import DFA, check_satisfiable, evaluate, parse, to_dfa
from bcirl.tasks.ltl.dfa import progression_automaton

from .test_ltl_parser import formulas

ATOMS = ("a", "b", "c")
traces = st.lists(st.frozensets(st.sampled_from(ATOMS)), min_size=1, max_size=6)


def distinguishable(dfa: DFA, delta=None) -> np.ndarray:
    """Table filling (independent of the Moore refinement in the library): `(Q, Q)` bool,
    True where some word (the empty one included) tells the two states apart."""
    delta = dfa.delta if delta is None else delta
    acc = dfa.accepting
    marked = acc[:, None] != acc[None, :]
    while True:
        wider = marked | marked[delta[:, None, :], delta[None, :, :]].any(axis=-1)
        if (wider == marked).all():
            return marked
        marked = wider


def assert_minimal(dfa: DFA, delta=None) -> None:
    """Reachability and table filling on `delta (Q, L)` (default: the full table)."""
    delta = dfa.delta if delta is None else delta
    q = dfa.num_states
    reachable = {dfa.initial}
    frontier = [dfa.initial]
    while frontier:
        nxt = {int(t) for s in frontier for t in delta[s]} - reachable
        reachable |= nxt
        frontier = list(nxt)
    assert reachable == set(range(q)), "unreachable states"
    marked = distinguishable(dfa, delta)
    assert marked[~np.eye(q, dtype=bool)].all(), "two states accept the same language"
    if not (delta == dfa.initial).any():
        # The empty trace is no LTLf trace: the initial state must differ from every other
        # state on some non-empty trace too.
        for other in range(q):
            if other != dfa.initial:
                assert marked[delta[dfa.initial], delta[other]].any()


def assert_complete(dfa: DFA) -> None:
    assert dfa.delta.shape == (dfa.num_states, 2 ** len(dfa.atoms))
    assert dfa.delta.dtype == np.int32
    assert ((dfa.delta >= 0) & (dfa.delta < dfa.num_states)).all()
    assert dfa.accepting.shape == (dfa.num_states,)


@settings(max_examples=250, deadline=None)
@given(formulas(), st.lists(traces, min_size=1, max_size=12))
def test_dfa_agrees_with_the_recursive_semantics(f, trace_list):
    dfa = to_dfa(f, atoms=ATOMS)
    assert_complete(dfa)
    for trace in trace_list:
        assert dfa.accepts(trace) == evaluate(f, trace), (str(f), trace)


@settings(max_examples=120, deadline=None)
@given(formulas(("a", "b")))
def test_dfa_agrees_on_every_short_trace_and_is_minimal(f):
    dfa = to_dfa(f, atoms=("a", "b"))
    steps = [frozenset(s) for s in ([], ["a"], ["b"], ["a", "b"])]
    accepted = False
    for n in range(1, 5):
        for trace in itertools.product(steps, repeat=n):
            assert dfa.accepts(trace) == evaluate(f, trace)
            accepted |= dfa.accepts(trace)
    assert_minimal(dfa)
    if accepted:
        assert dfa.satisfiable
    elif dfa.num_states <= 4:  # a shortest accepted trace is shorter than the state count
        assert not dfa.satisfiable


@settings(max_examples=60, deadline=None)
@given(formulas())
def test_without_pruning_the_language_is_the_same(f):
    pruned, plain = to_dfa(f, atoms=ATOMS), to_dfa(f, atoms=ATOMS, simplify=False)
    assert pruned.num_states == plain.num_states
    # Same minimal DFA up to the breadth-first numbering, which both use.
    assert (pruned.delta == plain.delta).all() and (pruned.accepting == plain.accepting).all()


@pytest.mark.parametrize("text, states, has_sink", [
    ("F a", 2, False),
    ("G a", 2, True),
    ("a U b", 3, True),
    ("F(a & F b)", 3, False),
    ("X a", 4, True),
    ("WX a", 4, True),
    ("a", 3, True),
    ("true", 1, False),
    ("false", 1, True),
    ("G false", 1, True),  # no non-empty trace satisfies it
    ("G F a", 2, False),
    ("a R b", 3, True),
    ("F(r1 & F(r2 & F r3)) & G !o", 5, True),
])
def test_known_minimal_sizes(text, states, has_sink):
    dfa = to_dfa(text)
    assert dfa.num_states == states
    assert (dfa.sink is not None) == has_sink
    assert dfa.initial == 0
    assert_minimal(dfa)
    assert_complete(dfa)


def test_eventually_a_structure():
    dfa = to_dfa("F a")
    assert dfa.atoms == ("a",)
    assert not dfa.accepting[dfa.initial]
    done = dfa.step(dfa.initial, dfa.label({"a"}))
    assert dfa.accepting[done] and (dfa.delta[done] == done).all()
    assert dfa.step(dfa.initial, dfa.label(set())) == dfa.initial


def test_always_a_has_an_explicit_sink():
    dfa = to_dfa("G a")
    sink = dfa.step(dfa.initial, dfa.label(set()))
    assert sink == dfa.sink and not dfa.accepting[sink]
    assert (dfa.delta[sink] == sink).all()
    assert dfa.accepts([{"a"}, {"a"}]) and not dfa.accepts([{"a"}, set(), {"a"}])


def test_goal_sequence_is_linear_and_ordered():
    dfa = to_dfa("F(r1 & F(r2 & F r3)) & G !o")
    assert dfa.atoms == ("o", "r1", "r2", "r3")
    states = dfa.run([{"r1"}, set(), {"r2"}, {"r3"}])
    assert len(set(states)) == 4 and dfa.accepting[states[-1]]
    assert dfa.accepts([{"r1", "r2", "r3"}])  # one step may satisfy several goals
    assert dfa.run([{"o"}])[-1] == dfa.sink


def test_extra_atoms_widen_the_alphabet():
    dfa = to_dfa("F r1", atoms=["r2", "o", "r1"])
    assert dfa.atoms == ("o", "r1", "r2") and dfa.num_labels == 8
    assert dfa.num_states == 2
    assert dfa.accepts([{"o"}, {"r1", "r2"}])
    assert dfa.label({"r1", "r2"}) == 0b110


def test_unknown_atoms_are_reported():
    for atoms in (["a", 1], ["a", None], ["a", ["b"]], 5):  # not a TypeError from sorting
        with pytest.raises(InputError, match="atom"):
            to_dfa("F a", atoms=atoms)
    with pytest.raises(InputError, match="unknown atom 'r4'"):
        to_dfa("F r4 & G !o", atoms=["o", "r1", "r2", "r3"])
    dfa = to_dfa("F a")
    with pytest.raises(InputError, match="unknown atom 'z'"):
        dfa.accepts([{"a"}, {"z"}])
    with pytest.raises(InputError, match="step 1"):
        dfa.accepts([{"a"}, {"z"}])
    with pytest.raises(InputError, match="set of atom names"):
        dfa.label("a")
    with pytest.raises(InputError, match="lower-case"):
        to_dfa("F a", atoms=["a", "B"])
    with pytest.raises(InputError, match="non-empty"):
        dfa.accepts([])


def test_unsatisfiable_specifications_are_detected():
    for text in ("F a & G !a", "a & !a", "X false", "G a & F !a", "F(a & X false) & G !b & b"):
        dfa = to_dfa(text)
        assert not dfa.satisfiable
        with pytest.raises(InputError, match="unsatisfiable"):
            check_satisfiable(dfa)
    assert check_satisfiable(to_dfa("F a")).num_states == 2


def test_too_many_atoms_is_an_input_error():
    with pytest.raises(InputError, match="at most 62 atoms"):
        to_dfa(" | ".join(f"g{i}" for i in range(63)))
    names = " | ".join(f"g{i}" for i in range(17))
    with pytest.raises(InputError, match="at most 16 atoms"):
        to_dfa(names, explicit=True)
    dfa = to_dfa(names)  # symbolic: fine, but no explicit (Q, 2 ** 17) table
    assert dfa.num_states == 3 and dfa.accepts([{"g16"}]) and not dfa.accepts([set()])
    with pytest.raises(InputError, match=r"dfa\.table\(letters\)"):
        _ = dfa.delta


def test_arrays_are_read_only_and_jax_indexable():
    dfa = to_dfa("F(a & F b) & G !c")
    with pytest.raises(ValueError):
        dfa.delta[0, 0] = 1
    arrays = dfa.as_jax()
    labels = jnp.array([dfa.label({"a"}), 0, dfa.label({"b"})])

    @jax.jit
    def run(labels):
        def step(q, label):
            q = arrays.delta[q, label]
            return q, q
        return jax.lax.scan(step, arrays.initial, labels)[0]

    final = run(labels)
    assert bool(arrays.accepting[final])
    assert int(jnp.argmax(arrays.rejecting)) == dfa.sink


def test_hand_built_dfa_is_validated():
    with pytest.raises(InputError, match="shape"):
        DFA(("a",), np.zeros((2, 3), int), np.zeros(2, bool))
    with pytest.raises(InputError, match="outside"):
        DFA(("a",), np.full((1, 2), 5), np.zeros(1, bool))
    with pytest.raises(InputError, match="not a rejecting sink"):
        DFA(("a",), np.array([[0, 1], [1, 1]]), np.array([False, True]), sink=1)


def test_guards_dot_and_drawing():
    dfa = to_dfa("F(r1 & F r2) & G !o")
    guards = dfa.guards(dfa.initial)
    assert guards[dfa.sink] == "o"
    assert guards[dfa.initial] == "!o & !r1"
    assert set().union(*[dfa.guards(q).keys() for q in range(dfa.num_states)]) == set(
        range(dfa.num_states))
    dot = dfa.to_dot()
    assert dot.startswith("digraph") and "doublecircle" in dot and 'label="o"' in dot
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ax = dfa.draw()
    assert ax.get_title().startswith("F (r1")
    plt.close("all")


def test_progression_stays_linear_for_goal_sequences():
    for n in (3, 6, 8):
        inner = f"g{n}"
        for k in range(n - 1, 0, -1):
            inner = f"g{k} & F({inner})"
        f = parse(f"F({inner}) & G !o")
        delta, accepting, residuals = progression_automaton(f, tuple(sorted(f.atoms())))
        assert len(residuals) == n + 2  # one per goal reached, the start, and the sink
        assert to_dfa(f).num_states == n + 2


# -- the symbolic alphabet -----------------------------------------------------------------

MANY = tuple(f"p{i}" for i in range(30))
many_traces = st.lists(st.frozensets(st.sampled_from(MANY), max_size=4), min_size=1,
                       max_size=6)


def projected_table(dfa: DFA, atoms) -> np.ndarray:
    """`(Q, 2 ** k)` successors on every valuation of `atoms` (the others false): the labels
    that can tell states apart when the formula mentions only `atoms`."""
    bits = [1 << dfa.atoms.index(a) for a in sorted(atoms)]
    letters = [sum(b for i, b in enumerate(bits) if v >> i & 1) for v in range(1 << len(bits))]
    return dfa.table(np.array(letters, np.int64))


@settings(max_examples=150, deadline=None)
@given(formulas(("p0", "p7", "p19", "p29")), st.lists(many_traces, min_size=1, max_size=8))
def test_dfa_over_thirty_atoms_agrees_with_the_semantics_and_is_minimal(f, trace_list):
    dfa = to_dfa(f, atoms=MANY)
    assert dfa.atoms == tuple(sorted(MANY)) and dfa.num_labels == 2 ** 30
    for trace in trace_list:
        assert dfa.accepts(trace) == evaluate(f, trace), (str(f), trace)
    assert_minimal(dfa, projected_table(dfa, f.atoms()))


def sequence_text(goals) -> str:
    """`F(g1 & F(g2 & ... F gn))` over the given atoms."""
    inner = goals[-1]
    for goal in reversed(goals[:-1]):
        inner = f"{goal} & F({inner})"
    return f"F({inner})"


@st.composite
def many_atom_tasks(draw):
    """One goal sequence of up to 28 atoms, or a conjunction of 2-3 of up to 5 (their
    automaton is the product, capped at 120 states; a long sequence conjoined with another
    builds in seconds, not milliseconds: 7 s for 25 and 3 goals), and 0-2 `G !x`, over
    distinct atoms of `MANY` (up to 30 in one formula); and traces that follow it partly:
    the goals in order with steps dropped, repeated, swapped or an avoided atom added, plus
    random letters.

    Returns:
        (formula text, traces, the sequences' lengths)."""
    atoms = list(draw(st.permutations(MANY)))
    sequences, product = [], 1
    count = draw(st.integers(1, 3))
    for _ in range(count):
        longest = min(28 if count == 1 else 5, 120 // product - 1)
        if longest < 1:
            break
        length = draw(st.integers(1, longest))
        sequences.append(atoms[:length])
        atoms, product = atoms[length:], product * (length + 1)
    avoided = atoms[:draw(st.integers(0, 2))]
    text = " & ".join([sequence_text(s) for s in sequences] + [f"G !{a}" for a in avoided])
    goals = [frozenset({g}) for s in sequences for g in s]
    traces = []
    for _ in range(draw(st.integers(1, 4))):
        trace = list(goals)
        for _ in range(draw(st.integers(0, 3))):
            i = draw(st.integers(0, len(trace) - 1))
            edit = draw(st.sampled_from(["drop", "repeat", "swap", "avoid", "random"]))
            if edit == "drop" and len(trace) > 1:
                trace.pop(i)
            elif edit == "repeat":
                trace.insert(i, trace[i])
            elif edit == "swap" and i + 1 < len(trace):
                trace[i], trace[i + 1] = trace[i + 1], trace[i]
            elif edit == "avoid" and avoided:
                trace.insert(i, frozenset({draw(st.sampled_from(avoided))}))
            else:
                trace.insert(i, draw(st.frozensets(st.sampled_from(MANY), max_size=4)))
        traces.append(trace)
    return text, traces, [len(s) for s in sequences]


@settings(max_examples=40, deadline=None)
@given(many_atom_tasks())
def test_dfa_of_formulas_mentioning_up_to_thirty_atoms_agrees_with_the_semantics(task):
    text, traces, lengths = task
    f = parse(text)
    dfa = to_dfa(f, atoms=MANY)
    for trace in traces:
        assert dfa.accepts(trace) == evaluate(f, trace), (text, trace)
    # the states count the goals reached in each sequence (they interleave freely), plus a
    # sink when something is avoided
    assert dfa.num_states <= np.prod([n + 1 for n in lengths]) + 1


@settings(max_examples=80, deadline=None)
@given(formulas())
def test_symbolic_and_explicit_constructions_give_the_same_automaton(f):
    symbolic, explicit = to_dfa(f, atoms=ATOMS), to_dfa(f, atoms=ATOMS, explicit=True)
    assert (symbolic.delta == explicit.delta).all()
    assert (symbolic.accepting == explicit.accepting).all()
    assert symbolic.sink == explicit.sink and symbolic.residuals == explicit.residuals


def goal_sequence(n: int) -> str:
    inner = f"g{n}"
    for k in range(n - 1, 0, -1):
        inner = f"g{k} & F({inner})"
    return f"F({inner}) & G !o"


def test_twenty_goals_give_twenty_two_states():
    # (its construction time is measured in benchmarks/bench_dfa.py, not asserted here)
    dfa = to_dfa(goal_sequence(20))
    assert dfa.num_states == 22 and len(dfa.atoms) == 21 and dfa.sink is not None
    goals = [{f"g{k}"} for k in range(1, 21)]
    assert dfa.accepts(goals) and not dfa.accepts(goals[:-1])
    assert not dfa.accepts(goals[:5] + [{"o"}] + goals[5:])
    assert not dfa.accepts(goals[1:] + goals[:1])  # order matters
    # one step may reach several goals at once, so a state's guards mention the goals
    # ahead of it: O(n) cubes per state, against 2 ** 21 labels per state for a table
    assert sum(len(row) for row in dfa.cubes) < 22 * 100
    # the table over the labels a grid can show: one goal or the obstacle at a time
    letters = np.array([0] + [dfa.label({a}) for a in dfa.atoms], np.int64)
    table = dfa.table(letters)
    assert table.shape == (22, 22)
    for q in range(dfa.num_states):
        assert [dfa.step(q, int(x)) for x in letters] == table[q].tolist()
    assert_minimal(dfa, table)
    arrays = dfa.as_jax(letters)
    assert arrays.delta.shape == (22, 22) and bool(arrays.rejecting[dfa.sink])


def test_hand_built_dfa_from_cubes_is_validated():
    a = 1  # bit of atom "a"
    dfa = DFA(("a",), cubes=[[(a, a, 1), (a, 0, 0)], [(0, 0, 1)]], accepting=[False, True])
    assert dfa.delta.tolist() == [[0, 1], [1, 1]] and dfa.guards(0) == {0: "!a", 1: "a"}
    with pytest.raises(InputError, match="overlap"):
        DFA(("a",), cubes=[[(a, a, 1), (0, 0, 0)], [(0, 0, 1)]], accepting=[False, True])
    with pytest.raises(InputError, match="cover 1 of the 2"):
        DFA(("a",), cubes=[[(a, a, 1)], [(0, 0, 1)]], accepting=[False, True])
    with pytest.raises(InputError, match="outside"):
        DFA(("a",), cubes=[[(0, 0, 3)]], accepting=[False])
    with pytest.raises(InputError, match="either"):
        DFA(("a",), np.zeros((1, 2), int), [False], cubes=[[(0, 0, 0)]])
    with pytest.raises(InputError, match="outside"):
        to_dfa("F a").table([0, 2])
