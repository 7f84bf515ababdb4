"""The LTLf abstract syntax tree: immutable nodes and the walks over them (internal; the
public names are re-exported by `parser` and the package).

Every walk here is iterative (explicit stacks), so it works on formulas of any depth:
atoms, depth, equality, hashing, `repr` and `str`. The algorithms elsewhere that recurse
over formulas (the semantics, the normal form, progression) are safe up to `MAX_DEPTH`
levels, which `parse` enforces and `check_depth` checks on formulas built by hand.
"""

from __future__ import annotations

import dataclasses

from bcirl.models import InputError

__all__ = [
    "Formula", "Atom", "Const", "Not", "And", "Or", "Implies", "Iff", "Next", "WeakNext",
    "Eventually", "Always", "Until", "Release", "chain", "depth", "check_depth", "MAX_DEPTH",
]

# The deepest recursion over formulas is syntactic implication between two residuals
# (`_progression.Builder.implies`): two frames per level of both, about 4 * MAX_DEPTH = 400
# frames at this limit; the normal form and the semantics take at most 3 per level. That
# leaves 600 of Python's default recursion limit of 1000 to the caller (tests run every
# shape at the limit with 300 frames already in use). Deeper formulas: InputError.
MAX_DEPTH = 100


class Formula:
    """Base class of the AST nodes (frozen dataclasses, hashable, compared structurally).

    Equality, hashing, `repr` and `str` are written here, iteratively, instead of the
    dataclass-generated ones, which recurse once per node: a left-nested chain of 1,000 `&`
    is only one level of `depth` but 1,000 nodes deep.
    """

    def atoms(self) -> frozenset[str]:
        """The atom names the formula mentions."""
        return _atoms(self)

    def __str__(self) -> str:
        return _show(self)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Formula):
            return NotImplemented
        pairs = [(self, other)]
        while pairs:
            x, y = pairs.pop()
            if x is y:
                continue
            if type(x) is not type(y) or _leaf_value(x) != _leaf_value(y):
                return False
            pairs.extend(zip(_children(x), _children(y), strict=True))
        return True

    def __hash__(self) -> int:
        hashes: dict[int, int] = {}  # by id: shared sub-formulas are hashed once
        stack = [self]
        while stack:
            node = stack[-1]
            todo = [k for k in _children(node) if id(k) not in hashes]
            if todo:
                stack.extend(todo)
                continue
            stack.pop()
            hashes[id(node)] = hash((type(node).__name__, _leaf_value(node),
                                     *(hashes[id(k)] for k in _children(node))))
        return hashes[id(self)]

    def __repr__(self) -> str:
        """The dataclass-style repr, e.g. `Not(arg=Atom(name='a'))`."""
        pieces: list[str] = []
        stack: list[Formula | str] = [self]
        while stack:
            item = stack.pop()
            if isinstance(item, str):
                pieces.append(item)
                continue
            fields = [f.name for f in dataclasses.fields(item)]
            if not _children(item):
                pieces.append(f"{type(item).__name__}({fields[0]}={_leaf_value(item)!r})")
                continue
            pieces.append(f"{type(item).__name__}(")
            stack.append(")")
            for index in reversed(range(len(fields))):  # pushed last-first
                stack.append(getattr(item, fields[index]))
                stack.append(("" if index == 0 else ", ") + f"{fields[index]}=")
        return "".join(pieces)


# Frozen (immutable) value classes; equality, hashing and repr come from `Formula`.
_node = dataclasses.dataclass(frozen=True, eq=False, repr=False)


@_node
class Atom(Formula):
    """An atomic proposition: true at a step iff `name` is in the step's set of atoms."""

    name: str


@_node
class Const(Formula):
    """`true` or `false`."""

    value: bool


@_node
class Not(Formula):
    arg: Formula


@_node
class Next(Formula):
    """Strong next `X f`: there is a next step and `f` holds there."""

    arg: Formula


@_node
class WeakNext(Formula):
    """Weak next `WX f`: this is the last step, or `f` holds at the next one."""

    arg: Formula


@_node
class Eventually(Formula):
    arg: Formula


@_node
class Always(Formula):
    arg: Formula


@_node
class And(Formula):
    left: Formula
    right: Formula


@_node
class Or(Formula):
    left: Formula
    right: Formula


@_node
class Implies(Formula):
    left: Formula
    right: Formula


@_node
class Iff(Formula):
    left: Formula
    right: Formula


@_node
class Until(Formula):
    """`l U r`: `r` holds at some step j >= now, and `l` at every step before j."""

    left: Formula
    right: Formula


@_node
class Release(Formula):
    """`l R r` = `!(!l U !r)`: `r` holds until and including a step where `l` holds, or
    to the end of the trace."""

    left: Formula
    right: Formula


_UNARY = {"!": Not, "X": Next, "WX": WeakNext, "F": Eventually, "G": Always}
_UNARY_TEXT = {cls: text for text, cls in _UNARY.items()}
_BINARY_TEXT = {And: "&", Or: "|", Implies: "->", Iff: "<->", Until: "U", Release: "R"}
_LEVEL = {Iff: 0, Implies: 1, Or: 2, And: 3, Until: 4, Release: 4}


def _children(f: Formula) -> tuple[Formula, ...]:
    if hasattr(f, "arg"):
        return (f.arg,)
    if hasattr(f, "left"):
        return (f.left, f.right)
    return ()


def _leaf_value(f: Formula):
    """The data of a leaf (an atom's name, a constant's value); None for operators."""
    return f.name if isinstance(f, Atom) else f.value if isinstance(f, Const) else None


def chain(f: Formula) -> list[Formula]:
    """The operands of the maximal chain of `f`'s own operator below `f`, left to right.

    `a & (b & c) & d` gives `[a, b, c, d]`. Only `&` and `|` chains are flattened (they are
    associative; everything that walks formulas treats such a chain as one n-ary node, which
    is why a chain counts as one level of `depth`). Iterative, so chains of any length work.
    """
    kind = type(f)
    if kind not in (And, Or):
        return [f]
    out, stack = [], [f]
    while stack:
        node = stack.pop()
        if type(node) is kind:
            stack.extend((node.right, node.left))
        else:
            out.append(node)
    return out


def _atoms(f: Formula) -> frozenset[str]:
    names, stack = set(), [f]
    while stack:  # iterative: hand-built formulas may nest beyond any depth limit
        node = stack.pop()
        if isinstance(node, Atom):
            names.add(node.name)
        stack.extend(_children(node))
    return frozenset(names)


def depth(f: Formula) -> int:
    """How deep `f` nests: 0 for an atom or constant, one more per operator, where a chain of
    `&` (or of `|`) counts as one level whatever its length (see `chain`). Iterative."""
    result, stack = 0, [(f, 0)]
    while stack:
        node, level = stack.pop()
        result = max(result, level)
        if type(node) in (And, Or):
            stack.extend((x, level + 1) for x in chain(node))
        else:
            stack.extend((x, level + 1) for x in _children(node))
    return result


def _depth_error(found: int) -> InputError:
    return InputError(f"the formula nests {found} levels deep; at most {MAX_DEPTH} are "
                      "supported (a chain of & or of | counts as one level); split the "
                      "specification")


def check_depth(f: Formula) -> Formula:
    """Return `f` if it nests at most `MAX_DEPTH` levels (see `depth`).

    The recursive algorithms over formulas (semantics, normal form, progression, implication)
    are safe under Python's default recursion limit up to this depth; `parse` enforces it on
    the formulas it builds, and `to_dfa` / `holds` check formulas built by hand.

    Raises:
        InputError: naming the depth found and the limit.
    """
    found = depth(f)
    if found > MAX_DEPTH:
        raise _depth_error(found)
    return f


def _show(f: Formula) -> str:
    """Text that `parse` reads back to the same AST (parentheses only where needed).

    Iterative (an explicit stack of nodes and text pieces), and linear in the text's length.
    """
    pieces: list[str] = []
    stack: list[Formula | str] = [f]
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            pieces.append(item)
        elif isinstance(item, Atom):
            pieces.append(item.name)
        elif isinstance(item, Const):
            pieces.append("true" if item.value else "false")
        elif type(item) in _UNARY_TEXT:
            op = _UNARY_TEXT[type(item)]
            pieces.append(op if op == "!" else op + " ")
            stack.extend(_grouped(item.arg, type(item.arg) in _LEVEL))
        else:
            # pushed in reverse: the right side is written last
            stack.extend(_grouped(item.right, _needs_parens(item, item.right, False)))
            stack.append(f" {_BINARY_TEXT[type(item)]} ")
            stack.extend(_grouped(item.left, _needs_parens(item, item.left, True)))
    return "".join(pieces)


def _grouped(child: Formula, parens: bool) -> list[Formula | str]:
    """Stack items (in push order) that write `child`, in parentheses if asked."""
    return [")", child, "("] if parens else [child]


def _needs_parens(parent: Formula, child: Formula, is_left: bool) -> bool:
    level, child_level = _LEVEL[type(parent)], _LEVEL.get(type(child))
    if child_level is None or child_level > level:
        return False
    right_assoc = type(parent) in (Implies, Iff, Until, Release)
    same = child_level == level and type(child) is type(parent)
    return not (same and is_left != right_assoc)
