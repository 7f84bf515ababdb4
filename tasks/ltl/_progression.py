"""Formula progression for LTLf, on canonical negation-normal-form nodes (internal).

A DFA state is a *residual*: a formula that the rest of the trace must satisfy. Progressing
a residual through one step gives the next residual. The rest of the trace may be empty (the
trace ended), so every pure residual also has a value on the empty trace, `eps`:
`true`, `WX f`, `f R g` hold there; atoms, `X f`, `f U g` do not. Two markers express what
`X` and `WX` leave behind when `eps` alone cannot: `<more>` (the trace continues) and
`<end>` (the trace ends here); `X f` progresses to `f & <more>`, `WX f` to `f | <end>`.

Progression is symbolic: the atoms of the current step appear as `@a` / `@!a` nodes and the
result is split on them by Shannon expansion, so one state costs a few cofactors instead of
one progression per label of the `2 ** len(atoms)` alphabet. Residuals are kept canonical
(flattened, sorted, deduplicated `&` / `|`, constants folded, complementary literals and
markers resolved, subsumed disjuncts and conjuncts removed by syntactic implication, then
put in disjunctive normal form over temporal sub-formulas). The normal form is what keeps
the state count of goal sequences linear and guarantees that construction terminates.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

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
)

TRUE, FALSE, LIT, NOW, MORE, END = "true", "false", "lit", "now", "more", "end"
# Nodes carry their full canonical text as key, and `<->` puts both polarities of both its
# sides into the normal form, so nested `<->` doubles the text at every level (30 levels:
# 10^9 characters). Formulas whose normal form would exceed this many nodes are refused.
MAX_NNF_SIZE = 200_000
AND, OR, NEXT, WNEXT, UNTIL, RELEASE = "and", "or", "X", "WX", "U", "R"


class Node:
    """An immutable NNF node; equality and hashing go through the canonical `key` string.

    Attributes:
        op: the operator code.
        args: child nodes (`&` / `|` children in canonical order, literals first).
        name, positive: the atom of a literal (`LIT`, `NOW`) and its polarity.
        key: canonical text, unique per node.
        eps: value on the empty trace (None while current-step `NOW` atoms remain).
        now: whether the node contains `NOW` atoms.
    """

    __slots__ = ("op", "args", "name", "positive", "key", "_hash", "eps", "now")

    def __init__(self, op: str, args: tuple[Node, ...] = (), name: str = "",
                 positive: bool = True):
        self.op, self.args, self.name, self.positive = op, args, name, positive
        self.key = _key(self)
        self._hash = hash(self.key)
        self.now = op == NOW or any(a.now for a in args)
        self.eps = None if self.now else _eps(self)

    def __eq__(self, other) -> bool:
        return self is other or (isinstance(other, Node) and self.key == other.key)

    def __hash__(self) -> int:
        return self._hash

    def __repr__(self) -> str:
        return f"Node({self.key})"


def _key(n: Node) -> str:
    op, args = n.op, n.args
    if op in (TRUE, FALSE):
        return op
    if op in (LIT, NOW):
        return ("@" if op == NOW else "") + ("" if n.positive else "!") + n.name
    if op in (MORE, END):
        return f"<{op}>"
    if op in (NEXT, WNEXT):
        return f"{op} {args[0].key}"
    if op == UNTIL and args[0].op == TRUE:
        return f"F {args[1].key}"
    if op == RELEASE and args[0].op == FALSE:
        return f"G {args[1].key}"
    joiner = {AND: " & ", OR: " | ", UNTIL: " U ", RELEASE: " R "}[op]
    return "(" + joiner.join(a.key for a in args) + ")"


def _eps(n: Node) -> bool:
    if n.op == AND:
        return all(a.eps for a in n.args)
    if n.op == OR:
        return any(a.eps for a in n.args)
    return n.op in (TRUE, WNEXT, RELEASE, END)


T_NODE, F_NODE, MORE_NODE, END_NODE = Node(TRUE), Node(FALSE), Node(MORE), Node(END)


def _order(n: Node) -> tuple[bool, str]:
    """Canonical order of `&` / `|` arguments: literals first, then by key."""
    return n.op not in (LIT, NOW), n.key


def show(n: Node) -> str:
    """Readable text of a residual (outer parentheses dropped)."""
    return n.key[1:-1] if n.key.startswith("(") else n.key


def _complement(n: Node) -> str:
    return ("@" if n.op == NOW else "") + ("!" if n.positive else "") + n.name


class Builder:
    """Builds canonical nodes and progresses them; caches live per builder (per DFA).

    Args:
        simplify: remove subsumed conjuncts and disjuncts by syntactic implication (the
            benchmark turns it off to measure its effect).
    """

    def __init__(self, simplify: bool = True):
        self.simplify = simplify
        self._implies: dict[tuple[str, str], bool] = {}
        self._prog: dict[str, Node] = {}
        self._cofactor: dict[tuple[str, str, bool], Node] = {}
        self._dnf: dict[str, Node] = {}

    # -- Boolean constructors ---------------------------------------------------------------

    def conj(self, args: Iterable[Node]) -> Node:
        """Canonical `&` of the arguments."""
        return self._junction(args, AND)

    def disj(self, args: Iterable[Node]) -> Node:
        """Canonical `|` of the arguments."""
        return self._junction(args, OR)

    def _junction(self, args: Iterable[Node], op: str) -> Node:
        unit, zero = (T_NODE, F_NODE) if op == AND else (F_NODE, T_NODE)
        flat: dict[str, Node] = {}
        for a in args:
            for b in (a.args if a.op == op else (a,)):
                if b.op == zero.op:
                    return zero
                if b.op != unit.op:
                    flat[b.key] = b
        for b in list(flat.values()):
            if b.op in (LIT, NOW) and _complement(b) in flat:
                if op == AND:
                    return F_NODE
                if b.op == NOW:  # @a | @!a: the current step exists
                    return T_NODE
                # a | !a holds on every non-empty rest of the trace
                del flat[b.key], flat[_complement(b)]
                return self.disj([*flat.values(), MORE_NODE])
        items = list(flat.values())
        if self.simplify and len(items) > 1:
            items = self._prune(items, op)
        return self._markers(items, op)

    def _markers(self, items: list[Node], op: str) -> Node:
        rest = [a for a in items if a.op not in (MORE, END)]
        has_more = any(a.op == MORE for a in items)
        has_end = any(a.op == END for a in items)
        eps = None if any(a.now for a in rest) else (
            all(a.eps for a in rest) if op == AND else any(a.eps for a in rest))
        if op == AND:
            if has_end:  # <end> & r: false on a non-empty rest, eps(r) on the empty one
                if has_more or eps is False:
                    return F_NODE
                if eps is True:
                    return END_NODE
            elif has_more and rest and eps is False:
                items = rest  # r & <more> = r when r is false on the empty rest anyway
        else:
            if has_more:  # <more> | r: true on a non-empty rest, eps(r) on the empty one
                if has_end or eps is True:
                    return T_NODE
                if eps is False:
                    return MORE_NODE
            elif has_end and rest and eps is True:
                items = rest
        if not items:
            return T_NODE if op == AND else F_NODE
        if len(items) == 1:
            return items[0]
        return Node(op, tuple(sorted(items, key=_order)))

    def _prune(self, items: list[Node], op: str) -> list[Node]:
        """Drop conjuncts implied by another conjunct / disjuncts implying another one."""
        kept: list[Node] = []
        for c in items:
            if op == AND:
                if any(self.implies(d, c) for d in kept):
                    continue
                kept = [d for d in kept if not self.implies(c, d)]
            else:
                if any(self.implies(c, d) for d in kept):
                    continue
                kept = [d for d in kept if not self.implies(d, c)]
            kept.append(c)
        return kept

    # -- syntactic implication (sound, incomplete) ------------------------------------------

    def implies(self, p: Node, q: Node) -> bool:
        """True only if every rest of the trace (empty included) satisfying p satisfies q."""
        key = (p.key, q.key)
        if key not in self._implies:
            self._implies[key] = self._implies_uncached(p, q)
        return self._implies[key]

    def _implies_uncached(self, p: Node, q: Node) -> bool:
        imp = self.implies
        if p.key == q.key or p.op == FALSE or q.op == TRUE:
            return True
        if p.op == TRUE or q.op == FALSE:
            return False
        # Plain loops instead of all() / any() over generators: a generator is one more
        # stack frame per level, and this recursion is the deepest (see parser.MAX_DEPTH).
        if p.op == OR:
            for a in p.args:
                if not imp(a, q):
                    return False
            return True
        if q.op == AND:
            for b in q.args:
                if not imp(p, b):
                    return False
            return True
        if q.op == OR:
            for b in q.args:
                if imp(p, b):
                    return True
        if p.op == AND:
            for a in p.args:
                if imp(a, q):
                    return True
        if p.now or q.now or (p.eps and not q.eps) or p.op in (AND, MORE):
            return False
        if p.op == END or q.op == MORE:  # <end> holds only on the empty rest, <more> off it
            return p.op == END or not p.eps
        if q.op == END:
            return False
        pa, qa = p.args, q.args
        if q.op == UNTIL and (imp(p, qa[1]) or (
                p.op == UNTIL and imp(pa[0], qa[0]) and imp(pa[1], q))):
            return True
        if q.op == RELEASE and ((imp(p, qa[0]) and imp(p, qa[1])) or (
                p.op == RELEASE and imp(pa[0], qa[0]) and imp(p, qa[1]))):
            return True
        if p.op == RELEASE and imp(pa[1], q):
            return True
        if p.op == UNTIL and imp(pa[0], q) and imp(pa[1], q):
            return True
        if p.op in (NEXT, WNEXT) and q.op in (NEXT, WNEXT) and (p.op == NEXT or q.op == WNEXT):
            return imp(pa[0], qa[0])
        return False

    # -- from the AST -----------------------------------------------------------------------

    def nnf(self, f: Formula, positive: bool = True) -> Node:
        """The negation normal form of `f` (or of `!f` when `positive` is False).

        Iterative (post-order over `(sub-formula, polarity)` pairs with an explicit stack),
        each pair converted once: `<->` needs both polarities of its sides, which a plain
        recursion would recompute at every nested `<->`.

        Raises:
            InputError: if the normal form would exceed `MAX_NNF_SIZE` nodes.
        """
        size = nnf_size(f)
        if size > MAX_NNF_SIZE:
            raise InputError(f"the formula is too large to translate: its negation normal form "
                             f"has {size:,} nodes (each <-> copies both of its sides); at most "
                             f"{MAX_NNF_SIZE:,} are supported")
        done: dict[tuple[int, bool], Node] = {}  # by id: f is alive, so ids are stable
        stack = [(f, positive)]
        while stack:
            g, pos = stack[-1]
            needs = _nnf_needs(g, pos)
            todo = [(h, p) for h, p in needs if (id(h), p) not in done]
            if todo:
                stack.extend(todo)
                continue
            stack.pop()
            done[id(g), pos] = self._nnf_node(g, pos, [done[id(h), p] for h, p in needs])
        return done[id(f), positive]

    def _nnf_node(self, f: Formula, positive: bool, parts: list[Node]) -> Node:
        """The normal form of `f` (`!f` if not `positive`) from those of `_nnf_needs(f)`."""
        if isinstance(f, Atom):
            return Node(LIT, name=f.name, positive=positive)
        if isinstance(f, Const):
            return T_NODE if f.value == positive else F_NODE
        if isinstance(f, Not):
            return parts[0]
        if isinstance(f, (And, Or)):
            return self.conj(parts) if isinstance(f, And) == positive else self.disj(parts)
        if isinstance(f, Implies):  # l -> r = !l | r;  !(l -> r) = l & !r
            return self.disj(parts) if positive else self.conj(parts)
        if isinstance(f, Iff):
            lp, ln, rp, rn = parts
            if positive:
                return self.disj([self.conj([lp, rp]), self.conj([ln, rn])])
            return self.disj([self.conj([lp, rn]), self.conj([ln, rp])])
        if isinstance(f, (Next, WeakNext)):
            strong = isinstance(f, Next) == positive
            return self.temporal(NEXT if strong else WNEXT, parts[0])
        if isinstance(f, (Eventually, Always)):
            until = isinstance(f, Eventually) == positive
            return self.temporal(UNTIL if until else RELEASE,
                                 T_NODE if until else F_NODE, parts[0])
        if isinstance(f, (Until, Release)):
            until = isinstance(f, Until) == positive
            return self.temporal(UNTIL if until else RELEASE, *parts)
        raise InputError(f"not an LTLf formula node: {f!r}")

    @staticmethod
    def temporal(op: str, *args: Node) -> Node:
        """A temporal node, with the trivial cases folded."""
        last = args[-1]
        if op == NEXT and last.op == FALSE or op == UNTIL and last.op == FALSE:
            return F_NODE
        if op == WNEXT and last.op == TRUE or op == RELEASE and last.op == TRUE:
            return T_NODE
        return Node(op, tuple(args))

    # -- progression ------------------------------------------------------------------------

    def progress(self, n: Node) -> Node:
        """Symbolic progression: a Boolean formula over `NOW` atoms and next residuals."""
        if n.key in self._prog:
            return self._prog[n.key]
        op, args = n.op, n.args
        if op in (TRUE, FALSE):
            out = n
        elif op == LIT:
            out = Node(NOW, name=n.name, positive=n.positive)
        elif op == MORE:
            out = T_NODE
        elif op == END:
            out = F_NODE
        elif op == AND:
            out = self.conj(self.progress(a) for a in args)
        elif op == OR:
            out = self.disj(self.progress(a) for a in args)
        elif op == NEXT:
            out = args[0] if args[0].eps is False else self.conj([args[0], MORE_NODE])
        elif op == WNEXT:
            out = args[0] if args[0].eps is True else self.disj([args[0], END_NODE])
        elif op == UNTIL:
            out = self.disj([self.progress(args[1]), self.conj([self.progress(args[0]), n])])
        else:  # RELEASE
            out = self.conj([self.progress(args[1]), self.disj([self.progress(args[0]), n])])
        self._prog[n.key] = out
        return out

    def cofactor(self, n: Node, name: str, value: bool) -> Node:
        """`n` with the current-step atom `name` fixed to `value`."""
        if not n.now:
            return n
        key = (n.key, name, value)
        if key not in self._cofactor:
            if n.op == NOW:
                out = n if n.name != name else (T_NODE if n.positive == value else F_NODE)
            else:
                parts = [self.cofactor(a, name, value) for a in n.args]
                out = self.conj(parts) if n.op == AND else self.disj(parts)
            self._cofactor[key] = out
        return self._cofactor[key]

    def normal(self, n: Node) -> Node:
        """Disjunctive normal form over temporal sub-formulas, literals and markers."""
        if n.key not in self._dnf:
            clauses = self._clauses(n)
            self._dnf[n.key] = self.disj(self.conj(c) for c in clauses)
        return self._dnf[n.key]

    def _clauses(self, n: Node) -> list[list[Node]]:
        if n.op == OR:
            return [c for a in n.args for c in self._clauses(a)]
        if n.op == AND:
            out: list[list[Node]] = [[]]
            for a in n.args:
                out = [c + d for c in out for d in self._clauses(a)]
                if len(out) > 4096:
                    raise InputError("the formula is too large to translate (its normal form "
                                     "exceeds 4096 clauses); split the specification")
            return out
        return [[n]]

    def successors(self, n: Node, index: dict[str, int]) -> Iterator[tuple[int, int, Node]]:
        """`(mask, value, residual)` cubes covering all labels: a label `l` leads to the
        residual iff `l & mask == value` (bit `index[a]` of a label is atom `a`)."""
        stack = [(self.progress(n), 0, 0)]
        while stack:
            g, mask, value = stack.pop()
            if not g.now:
                yield mask, value, self.normal(g)
                continue
            name = _first_now(g)
            bit = 1 << index[name]
            stack.append((self.cofactor(g, name, False), mask | bit, value))
            stack.append((self.cofactor(g, name, True), mask | bit, value | bit))


def _nnf_needs(f: Formula, positive: bool) -> list[tuple[Formula, bool]]:
    """The `(sub-formula, polarity)` pairs whose normal forms make that of `f`, in the order
    `Builder._nnf_node` takes them."""
    if isinstance(f, Not):
        return [(f.arg, not positive)]
    if isinstance(f, (And, Or)):
        return [(x, positive) for x in chain(f)]  # a chain of any length: one level
    if isinstance(f, Implies):
        return [(f.left, not positive), (f.right, positive)]
    if isinstance(f, Iff):
        return [(f.left, True), (f.left, False), (f.right, True), (f.right, False)]
    if isinstance(f, (Until, Release)):
        return [(f.left, positive), (f.right, positive)]
    if hasattr(f, "arg"):
        return [(f.arg, positive)]
    return []


def nnf_size(f: Formula) -> int:
    """The number of nodes of the negation normal form of `f` written out as a tree (an
    upper bound: constants are not folded), computed iteratively without building it."""
    sizes: dict[int, int] = {}
    stack = [f]
    while stack:
        node = stack[-1]
        kids = chain(node) if isinstance(node, (And, Or)) else [
            getattr(node, name) for name in ("arg", "left", "right") if hasattr(node, name)]
        todo = [k for k in kids if id(k) not in sizes]
        if todo:
            stack.extend(todo)
            continue
        stack.pop()
        total = sum(sizes[id(k)] for k in kids)
        # <-> becomes (l & r) | (!l & !r); F / G gain a constant operand; ! vanishes
        extra = {Iff: 3 + total, Eventually: 2, Always: 2, Not: 0}.get(type(node), 1)
        sizes[id(node)] = total + extra
    return sizes[id(f)]


def _first_now(n: Node) -> str:
    """The current-step atom nearest the root (splitting on it first keeps trees small)."""
    level = [n]
    while level:
        for a in level:
            if a.op == NOW:
                return a.name
        level = [b for a in level for b in a.args if b.now]
    raise InputError("internal error: no current-step atom left")  # unreachable
