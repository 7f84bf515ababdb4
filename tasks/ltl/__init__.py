"""Temporal-logic tasks: LTLf formulas, their minimal DFAs, product MDPs and value priors.

    spec = parse("F(r1 & F(r2 & F r3)) & G !o")
    dfa = check_satisfiable(to_dfa(spec, atoms=["o", "r1", "r2", "r3"]))
    labels = labels_from_regions((8, 8), {"r1": [(0, 7)], "o": [(3, 2, 5, 4)]}, dfa)
    prod = product_mdp(mdp, labels, dfa)            # state p = q * S + s
    letters, ids = alphabet(labels)                 # the labels the grid shows, per-cell ids
    table = dfa.table(letters)                      # (Q, L) transitions over them
    v0 = heuristic_values(mdp, labels, dfa)         # (Q, S) critic initialisation
"""

from .decompose import ReachAvoid, distance_to_acceptance, heuristic_values, reach_avoid_tasks
from .dfa import DFA, MAX_ATOMS, MAX_EXPLICIT_ATOMS, DFAArrays, check_satisfiable, to_dfa
from .parser import (
    ATOM_PATTERN,
    MAX_DEPTH,
    MAX_LENGTH,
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
    check_depth,
    depth,
    parse,
)
from .product import (
    alphabet,
    check_labels,
    labels_from_regions,
    product_mdp,
    product_state,
    table_product_mdp,
)
from .semantics import evaluate, holds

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
    "MAX_DEPTH",
    "MAX_LENGTH",
    "depth",
    "check_depth",
    "holds",
    "evaluate",
    "DFA",
    "DFAArrays",
    "MAX_ATOMS",
    "MAX_EXPLICIT_ATOMS",
    "to_dfa",
    "check_satisfiable",
    "product_mdp",
    "table_product_mdp",
    "alphabet",
    "product_state",
    "labels_from_regions",
    "check_labels",
    "ReachAvoid",
    "reach_avoid_tasks",
    "distance_to_acceptance",
    "heuristic_values",
]
