"""Tests for tasks/ltl/parser.py (syntax, precedence, errors) and tasks/ltl/semantics.py."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl import InputError
from bcirl.tasks.ltl import (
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
    evaluate,
    holds,
    parse,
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
