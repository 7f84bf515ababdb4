"""LTLf formulas: text to the immutable AST (`_ast`), by operator-precedence parsing with
column-exact errors.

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

Limits: at most `MAX_LENGTH` characters, and at most `MAX_DEPTH` levels of nesting (see
`depth`: a chain of `&` or of `|` of any length counts as one level; parentheses alone add
none). The parser itself uses no recursion.
"""

from __future__ import annotations

import dataclasses
import re

from bcirl.models import InputError

from ._ast import (
    _UNARY,
    MAX_DEPTH,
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
    _depth_error,
    chain,
    check_depth,
    depth,
)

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
    "depth",
    "check_depth",
    "chain",
    "ATOM_PATTERN",
    "MAX_DEPTH",
    "MAX_LENGTH",
]

ATOM_PATTERN = re.compile(r"[a-z][a-z0-9_]*")
_KEYWORDS = {"true", "false"}
MAX_LENGTH = 100_000  # characters of formula text (specifications are a few dozen)


_TOKEN = re.compile(
    r"\s*(?:(?P<op><->|->|WX|[()!&|XFGUR])|(?P<name>[a-z][a-z0-9_]*)|(?P<bad>\S))"
)


@dataclasses.dataclass(frozen=True)
class _Token:
    kind: str  # "op", "name" or "end"
    text: str
    column: int  # 1-based


def _error(text: str, column: int, problem: str) -> InputError:
    # long formulas are cut in the message (the column still says where): one short line
    shown = text if len(text) <= 60 else text[:57] + "..."
    err = InputError(f"malformed formula {shown!r}: {problem} (column {column})")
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


_BINARY = {  # token -> (node, precedence level, right-associative)
    "<->": (Iff, 0, True), "->": (Implies, 1, True), "|": (Or, 2, False),
    "&": (And, 3, False), "U": (Until, 4, True), "R": (Release, 4, True),
}
_UNARY_LEVEL = 5  # the unary operators bind tightest


def _reduce(operands: list[Formula], ops: list[_Token], stop: float) -> None:
    """Apply the pending operators on top of `ops` whose level is >= `stop` (never past an
    open parenthesis), replacing their operands on `operands` by the built node."""
    while ops and ops[-1].text != "(":
        top = ops[-1]
        level = _UNARY_LEVEL if top.text in _UNARY else _BINARY[top.text][1]
        if level < stop:
            return
        ops.pop()
        if top.text in _UNARY:
            operands[-1] = _UNARY[top.text](operands[-1])
        else:
            right = operands.pop()
            operands[-1] = _BINARY[top.text][0](operands[-1], right)


def _open_paren(ops: list[_Token]) -> _Token | None:
    """The innermost '(' not yet closed."""
    return next((t for t in reversed(ops) if t.text == "("), None)


def _parse_tokens(text: str, tokens: list[_Token]) -> Formula:
    """Operator-precedence parsing with explicit stacks (shunting-yard): no recursion, so
    nesting is bounded by `MAX_DEPTH` after the parse, never by Python's call stack."""
    if tokens[0].kind == "end":
        raise _error(text, 1, "empty formula; write for example 'F goal'")
    operands: list[Formula] = []
    ops: list[_Token] = []  # pending operators and open parentheses
    expect_operand = True
    for token in tokens:
        is_op = token.kind == "op"
        if expect_operand:
            if is_op and (token.text in _UNARY or token.text == "("):
                ops.append(token)
            elif token.kind == "name":
                operands.append(Const(token.text == "true") if token.text in _KEYWORDS
                                else Atom(token.text))
                expect_operand = False
            else:
                found = "the end of the formula" if token.kind == "end" else repr(token.text)
                raise _error(text, token.column, f"expected an operand, found {found}")
        elif is_op and token.text in _BINARY:
            _, level, right_assoc = _BINARY[token.text]
            _reduce(operands, ops, level + 1 if right_assoc else level)
            ops.append(token)
            expect_operand = True
        elif is_op and token.text == ")":
            _reduce(operands, ops, float("-inf"))
            if not ops:
                raise _error(text, token.column,
                             "unbalanced parenthesis: this ')' has no matching '('")
            ops.pop()  # the matching '('; the group is now an operand
        elif token.kind == "end":
            _reduce(operands, ops, float("-inf"))
            if ops:  # only open parentheses can be left
                raise _error(text, ops[-1].column,
                             "unbalanced parenthesis: this '(' is never closed")
            return operands[0]
        else:
            paren = _open_paren(ops)
            if paren is None:
                raise _error(text, token.column, f"unexpected {token.text!r} after a "
                             "complete formula (missing operator?)")
            raise _error(text, token.column, f"expected an operator or ')' (to close the "
                         f"'(' at column {paren.column}), found {token.text!r}")
    raise InputError("internal error: the token list has no end")  # unreachable


def parse(text: str) -> Formula:
    """Parse an LTLf formula.

    Args:
        text: the formula, e.g. `"F(r1 & F(r2 & F r3)) & G !o"`.

    Returns:
        The AST (a `Formula`), nesting at most `MAX_DEPTH` levels (see `depth`).

    Raises:
        InputError: on an empty formula, an unknown token, an unbalanced parenthesis, a
            missing operand or trailing input (the message, and the exception's `column`
            attribute, give the 1-based column of the problem); on text longer than
            `MAX_LENGTH` characters or a formula nesting deeper than `MAX_DEPTH` levels.
    """
    if not isinstance(text, str):
        raise InputError(f"a formula must be a string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise InputError(f"the formula is {len(text):,} characters long; at most "
                         f"{MAX_LENGTH:,} are supported")
    formula = _parse_tokens(text, _tokenize(text))
    found = depth(formula)
    if found > MAX_DEPTH:
        raise _depth_error(found)
    return formula
