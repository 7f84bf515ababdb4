"""The reference semantics: direct recursive evaluation of LTLf on a finite trace.

The recursion follows the formula (a chain of `&` or `|` is one level), so formulas are
checked against `MAX_DEPTH` first.

LTLf (De Giacomo & Vardi 2013) interprets a formula over a non-empty finite trace
`pi = pi_0 ... pi_{n-1}`, each `pi_i` the set of atoms true at step i:

- `pi, i |= a` iff `a in pi_i`;  `!`, `&`, `|`, `->`, `<->` as usual;
- `X f` (strong next): `i + 1 < n` and `pi, i+1 |= f`;
- `WX f` (weak next): `i + 1 == n` or `pi, i+1 |= f`;
- `f U g`: some `j` in `[i, n)` has `pi, j |= g`, and every `k` in `[i, j)` has `f`;
- `f R g` = `!(!f U !g)`;  `F f` = `true U f`;  `G f` = `false R f`.

This module is the slow, obviously-correct oracle the automata are tested against.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

from bcirl.models import InputError

from .parser import (
    Always,
    And,
    Atom,
    Const,
    Eventually,
    Formula,
    Iff,
    Implies,
    Next,
    Not,
    Or,
    Release,
    Until,
    WeakNext,
    chain,
    check_depth,
    parse,
)

__all__ = ["holds", "evaluate"]


def holds(formula: Formula, trace: Sequence[Collection[str]], position: int = 0) -> bool:
    """Whether `trace, position |= formula` under LTLf semantics.

    Args:
        formula: a parsed formula.
        trace: the steps, each a collection of the atom names true there; non-empty.
        position: the step to evaluate at, in `[0, len(trace))`.

    Returns:
        The truth value.

    Raises:
        InputError: if the trace is empty or the position lies outside it, or the
            formula nests deeper than `MAX_DEPTH` (the evaluation recurses over it).
    """
    check_depth(formula)
    n = len(trace)
    if n == 0:
        raise InputError("LTLf traces are non-empty; give at least one step")
    if not 0 <= position < n:
        raise InputError(f"position {position} lies outside the trace of length {n}")
    steps = [frozenset(step) for step in trace]
    memo: dict[tuple[int, int], bool] = {}
    chains: dict[int, list[Formula]] = {}

    def operands(f: Formula) -> list[Formula]:
        if id(f) not in chains:
            chains[id(f)] = chain(f)
        return chains[id(f)]

    def at(f: Formula, i: int) -> bool:
        key = (id(f), i)
        if key not in memo:
            memo[key] = _value(f, i)
        return memo[key]

    def _value(f: Formula, i: int) -> bool:
        if isinstance(f, Atom):
            return f.name in steps[i]
        if isinstance(f, Const):
            return f.value
        if isinstance(f, Not):
            return not at(f.arg, i)
        if isinstance(f, And):  # a chain of any length is one level of recursion
            return all(at(x, i) for x in operands(f))
        if isinstance(f, Or):
            return any(at(x, i) for x in operands(f))
        if isinstance(f, Implies):
            return (not at(f.left, i)) or at(f.right, i)
        if isinstance(f, Iff):
            return at(f.left, i) == at(f.right, i)
        if isinstance(f, Next):
            return i + 1 < n and at(f.arg, i + 1)
        if isinstance(f, WeakNext):
            return i + 1 == n or at(f.arg, i + 1)
        if isinstance(f, Eventually):
            return any(at(f.arg, j) for j in range(i, n))
        if isinstance(f, Always):
            return all(at(f.arg, j) for j in range(i, n))
        if isinstance(f, Until):
            for j in range(i, n):
                if at(f.right, j):
                    return True
                if not at(f.left, j):
                    return False
            return False
        if isinstance(f, Release):
            for j in range(i, n):
                if not at(f.right, j):
                    return False
                if at(f.left, j):
                    return True
            return True
        raise InputError(f"not an LTLf formula node: {f!r}")

    return at(formula, position)


def evaluate(formula: Formula | str, trace: Sequence[Collection[str]]) -> bool:
    """Whether the whole trace satisfies the formula (evaluation at step 0).

    Args:
        formula: a `Formula` or formula text (parsed with `parse`).
        trace: non-empty list of sets of atom names.

    Raises:
        InputError: on a malformed formula or an empty trace.
    """
    if isinstance(formula, str):
        formula = parse(formula)
    return holds(formula, trace, 0)
