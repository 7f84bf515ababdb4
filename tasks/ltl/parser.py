"""LTLf formulas: an immutable AST and a recursive-descent parser with column-exact errors.

Syntax::

    atom     [a-z][a-z0-9_]*        (lower-case name; `true` and `false` are constants)
    unary    ! f    X f (strong next)    WX f (weak next)    F f    G f
    binary   f U g    f R g    f & g    f | g    f -> g    f <-> g
    grouping ( f )

Precedence, tightest first: the unary operators; then `U`, `R` (right-associative); `&`;
`|`; `->` (right-associative); `<->` (right-associative, loosest). So
`!a U b & c -> F d` reads `(((!a) U b) & c) -> (F d)`. Operator keywords are upper-case
and need no space before an operand (`Fa`, `GF a`, `aUb` all parse); atoms are lower-case,
so `R1` is the release operator followed by a bad token, not an atom.
"""

from __future__ import annotations

import dataclasses
import re

from bcirl.models import InputError

__all__ = [
    "Formula",
    "Atom",
    "Const",
    "Not",
    "And",
    "Or",
    "Implies",
    "Iff",
    "Next",
    "WeakNext",
    "Eventually",
    "Always",
    "Until",
    "Release",
    "parse",
    "ATOM_PATTERN",
]

ATOM_PATTERN = re.compile(r"[a-z][a-z0-9_]*")
_KEYWORDS = {"true", "false"}


class Formula:
    """Base class of the AST nodes (frozen dataclasses, hashable, compared structurally)."""

    def atoms(self) -> frozenset[str]:
        """The atom names the formula mentions."""
        return _atoms(self)

    def __str__(self) -> str:
        return _show(self)


@dataclasses.dataclass(frozen=True)
class Atom(Formula):
    """An atomic proposition: true at a step iff `name` is in the step's set of atoms."""

    name: str


@dataclasses.dataclass(frozen=True)
class Const(Formula):
    """`true` or `false`."""

    value: bool


@dataclasses.dataclass(frozen=True)
class Not(Formula):
    arg: Formula


@dataclasses.dataclass(frozen=True)
class Next(Formula):
    """Strong next `X f`: there is a next step and `f` holds there."""

    arg: Formula


@dataclasses.dataclass(frozen=True)
class WeakNext(Formula):
    """Weak next `WX f`: this is the last step, or `f` holds at the next one."""

    arg: Formula


@dataclasses.dataclass(frozen=True)
class Eventually(Formula):
    arg: Formula


@dataclasses.dataclass(frozen=True)
class Always(Formula):
    arg: Formula


@dataclasses.dataclass(frozen=True)
class And(Formula):
    left: Formula
    right: Formula


@dataclasses.dataclass(frozen=True)
class Or(Formula):
    left: Formula
    right: Formula


@dataclasses.dataclass(frozen=True)
class Implies(Formula):
    left: Formula
    right: Formula


@dataclasses.dataclass(frozen=True)
class Iff(Formula):
    left: Formula
    right: Formula


@dataclasses.dataclass(frozen=True)
class Until(Formula):
    """`l U r`: `r` holds at some step j >= now, and `l` at every step before j."""

    left: Formula
    right: Formula


@dataclasses.dataclass(frozen=True)
class Release(Formula):
    """`l R r` = `!(!l U !r)`: `r` holds until and including a step where `l` holds, or
    to the end of the trace."""

    left: Formula
    right: Formula


_UNARY = {"!": Not, "X": Next, "WX": WeakNext, "F": Eventually, "G": Always}
_UNARY_TEXT = {cls: text for text, cls in _UNARY.items()}
_BINARY_TEXT = {And: "&", Or: "|", Implies: "->", Iff: "<->", Until: "U", Release: "R"}
_LEVEL = {Iff: 0, Implies: 1, Or: 2, And: 3, Until: 4, Release: 4}


def _atoms(f: Formula) -> frozenset[str]:
    if isinstance(f, Atom):
        return frozenset([f.name])
    if isinstance(f, Const):
        return frozenset()
    if hasattr(f, "arg"):
        return _atoms(f.arg)
    return _atoms(f.left) | _atoms(f.right)


def _show(f: Formula) -> str:
    """Text that `parse` reads back to the same AST (parentheses only where needed)."""
    if isinstance(f, Atom):
        return f.name
    if isinstance(f, Const):
        return "true" if f.value else "false"
    if type(f) in _UNARY_TEXT:
        op, arg = _UNARY_TEXT[type(f)], f.arg
        inner = _show(arg)
        if type(arg) in _LEVEL:
            inner = f"({inner})"
        sep = "" if op == "!" else " "
        return f"{op}{sep}{inner}"
    level = _LEVEL[type(f)]
    right_assoc = type(f) in (Implies, Iff, Until, Release)

    def side(child: Formula, is_left: bool) -> str:
        text = _show(child)
        child_level = _LEVEL.get(type(child))
        if child_level is None or child_level > level:
            return text
        if child_level == level and type(child) is type(f) and (is_left != right_assoc):
            return text
        return f"({text})"

    return f"{side(f.left, True)} {_BINARY_TEXT[type(f)]} {side(f.right, False)}"


_TOKEN = re.compile(
    r"\s*(?:(?P<op><->|->|WX|[()!&|XFGUR])|(?P<name>[a-z][a-z0-9_]*)|(?P<bad>\S))"
)


@dataclasses.dataclass(frozen=True)
class _Token:
    kind: str  # "op", "name" or "end"
    text: str
    column: int  # 1-based


def _error(text: str, column: int, problem: str) -> InputError:
    err = InputError(f"malformed formula {text!r}: {problem} (column {column})")
    err.column = column
    return err


def _tokenize(text: str) -> list[_Token]:
    tokens, pos = [], 0
    while True:
        match = _TOKEN.match(text, pos)
        if match is None:  # only whitespace left
            break
        column = match.start(match.lastgroup) + 1
        if match.lastgroup == "bad":
            bad = match.group("bad")
            hint = ("atoms are lower-case names like r1 or goal_2"
                    if bad.isalnum() else "operators are ! & | -> <-> X WX F G U R")
            raise _error(text, column, f"unknown token {bad!r}; {hint}")
        tokens.append(_Token(match.lastgroup, match.group(match.lastgroup), column))
        pos = match.end()
    tokens.append(_Token("end", "", len(text) + 1))
    return tokens


class _Parser:
    """Recursive descent over the precedence levels (one method per level)."""

    def __init__(self, text: str):
        self.text = text
        self.tokens = _tokenize(text)
        self.pos = 0

    def peek(self) -> _Token:
        return self.tokens[self.pos]

    def take(self) -> _Token:
        token = self.tokens[self.pos]
        self.pos += 1
        return token

    def at(self, *ops: str) -> bool:
        token = self.peek()
        return token.kind == "op" and token.text in ops

    def binary_right(self, ops: dict, lower):
        left = lower()
        if self.at(*ops):
            op = self.take().text
            return ops[op](left, self.binary_right(ops, lower))
        return left

    def binary_left(self, ops: dict, lower):
        left = lower()
        while self.at(*ops):
            op = self.take().text
            left = ops[op](left, lower())
        return left

    def iff(self) -> Formula:
        return self.binary_right({"<->": Iff}, self.implies)

    def implies(self) -> Formula:
        return self.binary_right({"->": Implies}, self.disjunction)

    def disjunction(self) -> Formula:
        return self.binary_left({"|": Or}, self.conjunction)

    def conjunction(self) -> Formula:
        return self.binary_left({"&": And}, self.until)

    def until(self) -> Formula:
        return self.binary_right({"U": Until, "R": Release}, self.unary)

    def unary(self) -> Formula:
        token = self.peek()
        if token.kind == "op" and token.text in _UNARY:
            self.take()
            return _UNARY[token.text](self.unary())
        if token.kind == "name":
            self.take()
            if token.text in _KEYWORDS:
                return Const(token.text == "true")
            return Atom(token.text)
        if self.at("("):
            self.take()
            inner = self.iff()
            close = self.peek()
            if self.at(")"):
                self.take()
                return inner
            if close.kind == "end":
                raise _error(self.text, token.column,
                             "unbalanced parenthesis: this '(' is never closed")
            raise _error(self.text, close.column,
                         f"expected an operator or ')' (to close the '(' at column "
                         f"{token.column}), found {close.text!r}")
        found = "the end of the formula" if token.kind == "end" else repr(token.text)
        raise _error(self.text, token.column, f"expected an operand, found {found}")

    def formula(self) -> Formula:
        if self.peek().kind == "end":
            raise _error(self.text, 1, "empty formula; write for example 'F goal'")
        result = self.iff()
        token = self.peek()
        if token.kind == "end":
            return result
        if self.at(")"):
            raise _error(self.text, token.column,
                         "unbalanced parenthesis: this ')' has no matching '('")
        raise _error(self.text, token.column,
                     f"unexpected {token.text!r} after a complete formula (missing operator?)")


def parse(text: str) -> Formula:
    """Parse an LTLf formula.

    Args:
        text: the formula, e.g. `"F(r1 & F(r2 & F r3)) & G !o"`.

    Returns:
        The AST (a `Formula`).

    Raises:
        InputError: on an empty formula, an unknown token, an unbalanced parenthesis, a
            missing operand or trailing input. The message (and the exception's `column`
            attribute) gives the 1-based column of the problem.
    """
    if not isinstance(text, str):
        raise InputError(f"a formula must be a string, got {type(text).__name__}")
    return _Parser(text).formula()
