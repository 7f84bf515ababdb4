"""Tests for tasks/ltl/parser.py (syntax, precedence, errors) and tasks/ltl/semantics.py."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl import InputError
from bcirl.tasks.ltl import (
    MAX_DEPTH,
    Always,
    And,
    Atom,
    Const,
    Eventually,
    Iff,
    Implies,
    Next,
    Not,
    Or,
    Release,
    Until,
    WeakNext,
    check_depth,
    depth,
    evaluate,
    holds,
    parse,
    to_dfa,
)

a, b, c, d = Atom("a"), Atom("b"), Atom("c"), Atom("d")


def formulas(names=("a", "b", "c")):
    leaves = st.one_of(st.sampled_from(names).map(Atom), st.booleans().map(Const))

    def extend(children):
        unary = st.sampled_from([Not, Next, WeakNext, Eventually, Always])
        binary = st.sampled_from([And, Or, Implies, Iff, Until, Release])
        return st.one_of(st.builds(lambda op, x: op(x), unary, children),
                         st.builds(lambda op, x, y: op(x, y), binary, children, children))

    return st.recursive(leaves, extend, max_leaves=10)


@pytest.mark.parametrize("text, expected", [
    ("a", a),
    ("true", Const(True)),
    ("false", Const(False)),
    ("!a", Not(a)),
    ("X a", Next(a)),
    ("WX a", WeakNext(a)),
    ("Fa", Eventually(a)),
    ("GF a", Always(Eventually(a))),
    ("aUb", Until(a, b)),
    ("a R b", Release(a, b)),
    ("goal_2 & r10", And(Atom("goal_2"), Atom("r10"))),
    ("Xtrue", Next(Const(True))),
])
def test_parses_each_construct(text, expected):
    assert parse(text) == expected


@pytest.mark.parametrize("text, expected", [
    # unary binds tightest, then U/R, &, |, ->, <->
    ("!a U b & c -> F d", Implies(And(Until(Not(a), b), c), Eventually(d))),
    ("a & b | c", Or(And(a, b), c)),
    ("a | b & c", Or(a, And(b, c))),
    ("a & b U c", And(a, Until(b, c))),
    ("F a U b", Until(Eventually(a), b)),
    ("a -> b -> c", Implies(a, Implies(b, c))),  # right-associative
    ("a <-> b <-> c", Iff(a, Iff(b, c))),
    ("a U b U c", Until(a, Until(b, c))),
    ("a U b R c", Until(a, Release(b, c))),
    ("a -> b <-> c", Iff(Implies(a, b), c)),
    ("a & b & c", And(And(a, b), c)),  # left-associative
    ("X (a | b)", Next(Or(a, b))),
    ("((a))", a),
])
def test_precedence_and_associativity(text, expected):
    assert parse(text) == expected


def test_nodes_are_immutable_and_hashable():
    f = parse("F(r1 & F(r2 & F r3)) & G !o")
    assert hash(f) == hash(parse("F (r1 & F (r2 & F r3)) & G !o"))
    assert len({f, parse(str(f))}) == 1
    with pytest.raises(AttributeError):
        f.left = a
    assert f.atoms() == frozenset({"r1", "r2", "r3", "o"})


@settings(max_examples=200, deadline=None)
@given(formulas())
def test_str_round_trips(f):
    assert parse(str(f)) == f


@pytest.mark.parametrize("text, column, phrase", [
    ("", 1, "empty formula"),
    ("   ", 1, "empty formula"),
    ("F (a & b", 3, "never closed"),
    ("(a | (b)", 1, "never closed"),
    ("a & b)", 6, "no matching '('"),
    ("F a b", 5, "after a complete formula"),
    ("a & R1", 6, "unknown token '1'"),
    ("F A", 3, "unknown token 'A'"),
    ("a # b", 3, "unknown token '#'"),
    ("a W b", 3, "unknown token 'W'"),
    ("a &", 4, "expected an operand"),
    ("()", 2, "expected an operand"),
    ("(a b)", 4, "expected an operator or ')'"),
    ("a - > b", 3, "unknown token '-'"),
])
def test_malformed_formulas_report_the_column(text, column, phrase):
    with pytest.raises(InputError) as info:
        parse(text)
    message = str(info.value)
    assert phrase in message
    assert f"column {column}" in message
    assert info.value.column == column


def test_non_string_input():
    with pytest.raises(InputError, match="string"):
        parse(3)


# -- the reference semantics ------------------------------------------------------------------

@pytest.mark.parametrize("text, trace, expected", [
    ("a", [{"a"}], True),
    ("a", [set(), {"a"}], False),
    ("X a", [{"a"}], False),  # strong next needs a next step
    ("WX a", [{"a"}], True),  # weak next holds at the last step
    ("WX a", [set(), set()], False),
    ("X a", [set(), {"a"}], True),
    ("F a", [set(), set(), {"a"}], True),
    ("F a", [set(), set()], False),
    ("G a", [{"a"}, {"a"}], True),
    ("G a", [{"a"}, set()], False),
    ("a U b", [{"a"}, {"a"}, {"b"}], True),
    ("a U b", [{"a"}, set(), {"b"}], False),
    ("a U b", [{"a"}, {"a"}], False),  # b must eventually hold
    ("a R b", [{"b"}, {"b"}], True),  # b to the end of the trace
    ("a R b", [{"b"}, {"a", "b"}, set()], True),
    ("a R b", [{"b"}, {"a"}], False),
    ("G F a", [set(), {"a"}], True),  # LTLf: G F a = a at the last step
    ("G F a", [{"a"}, set()], False),
    ("F(r1 & F(r2 & F r3)) & G !o", [{"r1"}, set(), {"r2"}, {"r3"}], True),
    ("F(r1 & F(r2 & F r3)) & G !o", [{"r2"}, {"r1"}, {"r3"}], False),
    ("F(r1 & F(r2 & F r3)) & G !o", [{"r1"}, {"r2", "o"}, {"r3"}], False),
    ("F(r1 & F r2)", [{"r1", "r2"}], True),
])
def test_reference_semantics(text, trace, expected):
    assert evaluate(text, trace) is expected


def test_holds_at_a_position_and_errors():
    f = parse("X a")
    assert holds(f, [set(), {"a"}], 0)
    assert not holds(f, [set(), {"a"}], 1)
    with pytest.raises(InputError, match="non-empty"):
        evaluate("a", [])
    with pytest.raises(InputError, match="position"):
        holds(f, [set()], 3)


# -- nesting limits (issue 9, item 8): no RecursionError at any depth ------------------------

D = MAX_DEPTH


def _alternating(n):  # (b | (a & (b | ... a))): every level a new operator, in parentheses
    text = "a"
    for i in range(n):
        text = f"({'ab'[i % 2]} {'&|'[i % 2]} {text})"
    return text


def _chain(op, n):  # n - 1 levels: a op b op a ...
    return f" {op} ".join("ab"[i % 2] for i in range(n + 1))


SHAPES = {  # name -> text nesting n levels deep
    "parentheses": _alternating,
    "X": lambda n: "X " * n + "a",
    "WX": lambda n: "WX " * n + "a",
    "F": lambda n: "F" * n + " a",
    "G": lambda n: "G" * n + " a",
    "!": lambda n: "!" * n + "a",
    "U chain": lambda n: _chain("U", n),
    "R chain": lambda n: _chain("R", n),
    "-> chain": lambda n: _chain("->", n),
    # two U chains side by side: syntactic implication between them is the deepest recursion
    "U | U": lambda n: f"({_chain('U', n - 1)}) | ({_chain('U', n - 2)} U c)",
    "goals": lambda n: "X " * (n % 2) + "F(a & " * (n // 2) + "b" + ")" * (n // 2),
}


def _with_frames_in_use(frames, fn):
    """Call fn with `frames` more stack frames in use (a caller deep in its own code)."""
    return fn() if frames == 0 else _with_frames_in_use(frames - 1, fn)


@pytest.mark.parametrize("shape", SHAPES)
def test_formulas_at_the_depth_limit_work_with_300_frames_in_use(shape):
    text = SHAPES[shape](D)
    f = parse(text)
    assert depth(f) == D

    def everything():
        assert parse(str(f)) == f and hash(f) == hash(parse(text)) and repr(f).count("(") > D
        evaluate(f, [{"a"}, {"b"}, {"a", "b"}, set()])
        return to_dfa(f)

    assert _with_frames_in_use(300, everything).num_states >= 1


@pytest.mark.parametrize("shape", SHAPES)
def test_formulas_beyond_the_depth_limit_are_refused(shape):
    text = SHAPES[shape](D + 1)
    for call in (parse, to_dfa, lambda t: evaluate(t, [{"a"}])):
        with pytest.raises(InputError, match=f"nests {D + 1} levels deep; at most {D} "):
            call(text)


def test_chains_of_one_operator_count_as_one_level():
    assert depth(parse("a & b & c & d")) == 1 and depth(parse("a & (b & (c | d))")) == 2
    for op in "&|":
        f = parse(f" {op} ".join(f"a{i % 5}" for i in range(3_000)))  # 3,000 nodes deep
        assert depth(f) == 1 and parse(str(f)) == f and hash(f) == hash(parse(str(f)))
        assert to_dfa(f).num_states == 3  # the atoms' conjunction (disjunction), true, false
        assert evaluate(f, [{f"a{i}" for i in range(5)}])
    assert parse("(" * 10_000 + "a" + ")" * 10_000) == a  # parentheses alone add no level


def test_nested_iff_is_refused_as_too_large_not_too_slow():
    f = parse(_chain("<->", 40))  # each <-> doubles the normal form: 2^40 nodes
    with pytest.raises(InputError, match="too large to translate"):
        to_dfa(f)


def test_hand_built_deep_formulas_print_compare_and_are_refused_by_to_dfa():
    f = a
    for _ in range(5_000):
        f = Next(Not(f))
    g = a
    for _ in range(5_000):
        g = Next(Not(g))
    assert f == g and hash(f) == hash(g) and f.atoms() == {"a"} and depth(f) == 10_000
    assert str(f).startswith("X !X !") and repr(f).startswith("Next(arg=Not(arg=Next(")
    for call in (to_dfa, lambda h: holds(h, [{"a"}]), check_depth):
        with pytest.raises(InputError, match="nests 10000 levels deep"):
            call(f)


def test_overlong_formula_text_is_refused_and_errors_stay_short():
    with pytest.raises(InputError, match="at most 100,000 are supported"):
        parse("a & " * 30_000 + "a")
    with pytest.raises(InputError) as info:
        parse("a & " * 1_000 + "#")
    assert len(str(info.value)) < 200 and info.value.column == 4_001
