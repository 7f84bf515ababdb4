"""Reach-avoid decomposition of a specification and the heuristic value prior V0(q, s).

Every automaton state q that is neither accepting nor the sink is a reach-avoid sub-task:
reach a cell whose label moves the automaton forward, to acceptance or to a state that
cannot lead back to q (progress), and never enter a cell whose label leads to the sink
(avoid). The sub-tasks are solved by value iteration on the underlying MDP (S states, not
S * Q) and composed through the automaton backwards from the accepting states (a task is
solved after every task it can progress to): when the sub-task of q reaches a progress cell
s' (q' = delta[q, labels[s']]), it ends with the value V0(q', s') already computed for q';
entering an avoid cell ends it with the penalty.

This is a *heuristic* (Rajasekaran, part II): it ignores interactions between sub-tasks that
the product MDP would capture. Labels that move the automaton to another state that can lead
back to q (a detour inside a cycle of the automaton; goal sequences have none) are treated
as if the automaton stayed in q. On a chain of reach-avoid steps with self-loops, such as
`F(r1 & F(r2 & F r3)) & G !o`, it equals the optimal product value on every product state
the product can visit.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from bcirl.models import InputError, TabularMDP, value_iteration

from .dfa import DFA, MAX_EXPLICIT_ATOMS, check_satisfiable
from .product import alphabet, check_labels

__all__ = ["ReachAvoid", "reach_avoid_tasks", "distance_to_acceptance", "heuristic_values"]


@dataclasses.dataclass(frozen=True, eq=False)
class ReachAvoid:
    """One reach-avoid sub-task: the automaton state q and what its labels do.

    The per-label arrays run over `letters`: every label `0 .. 2 ** n - 1` for automata over
    at most `MAX_EXPLICIT_ATOMS` atoms (so `progress[label]` works), else the distinct labels
    the MDP shows.

    Attributes:
        state: the DFA state q (neither accepting nor the sink).
        distance: the fewest transitions from q to an accepting state (over the labels
            considered; -1 if none).
        letters: `(L,)` int64, the labels the arrays below run over.
        progress: `(L,)` bool, labels moving forward: to an accepting state, or to a
            non-sink state that cannot lead back to q.
        avoid: `(L,)` bool, labels moving to the rejecting sink.
        stay: `(L,)` bool, labels looping on q. The remaining labels (if any) are detours
            to states that can lead back to q, or labels the MDP never shows.
        successor: `(L,)` int32, `delta[q]`: the state each label leads to.
    """

    state: int
    distance: int
    letters: np.ndarray
    progress: np.ndarray
    avoid: np.ndarray
    stay: np.ndarray
    successor: np.ndarray


def _letters(dfa: DFA, labels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(letters (L,), allowed (L,) bool, table (Q, L))`: the labels considered, which of
    them the MDP shows (all, without labels), and the automaton over them.

    Raises:
        InputError: no labels for an automaton over more than `MAX_EXPLICIT_ATOMS` atoms.
    """
    small = len(dfa.atoms) <= MAX_EXPLICIT_ATOMS
    if labels is None and not small:
        raise InputError(f"an automaton over {len(dfa.atoms)} atoms has 2 ** {len(dfa.atoms)} "
                         "labels; pass the MDP's labels so only those it shows are considered")
    shown = None if labels is None else alphabet(
        dfa.check_letters(np.asarray(labels).reshape(-1), "labels"))[0]
    letters = np.arange(dfa.num_labels, dtype=np.int64) if small else shown
    allowed = np.ones(len(letters), bool)
    if shown is not None and small:
        allowed[:] = False
        allowed[shown] = True
    table = dfa.delta if small else dfa.table(letters)
    return letters, allowed, table


def _reachability(dfa: DFA, table: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """`(Q, Q)` bool: q' reachable from q in one or more steps, never leaving an accepting
    state (the product stops there)."""
    q_count = dfa.num_states
    step = np.zeros((q_count, q_count), bool)
    rows = np.repeat(np.arange(q_count), int(allowed.sum()))
    step[rows, table[:, allowed].reshape(-1)] = True
    step[dfa.accepting] = False
    reach = step.copy()
    while True:
        wider = reach | ((reach.astype(np.int32) @ reach.astype(np.int32)) > 0)
        if (wider == reach).all():
            return reach
        reach = wider


def distance_to_acceptance(dfa: DFA, labels=None) -> np.ndarray:
    """`(Q,)` int: fewest transitions from each state to an accepting one (0 if accepting,
    -1 if none can be reached, as from the sink).

    Args:
        dfa: the automaton.
        labels: optional `(S,)` labels of an MDP; only the labels it shows are used
            (required beyond `MAX_EXPLICIT_ATOMS` atoms).
    """
    _, allowed, table = _letters(dfa, labels)
    delta = table[:, allowed]
    dist = np.where(dfa.accepting, 0, -1)
    d = 0
    while True:
        reach = (dist < 0) & (dist[delta] == d).any(axis=1)
        if not reach.any():
            return dist
        d += 1
        dist[reach] = d


def reach_avoid_tasks(dfa: DFA, labels=None) -> list[ReachAvoid]:
    """The sub-tasks of a specification, in the order they are solved (later tasks first).

    There is exactly one per non-accepting state other than the sink (in a minimal DFA every
    such state can still reach acceptance). A task comes after every task it can progress
    to, so its successors' values are known when it is solved.

    Args:
        dfa: the automaton.
        labels: optional `(S,)` labels of an MDP; labels it never shows are ignored (they
            make neither progress nor detours).

    Raises:
        InputError: if the specification is unsatisfiable, or no labels are given for an
            automaton over more than `MAX_EXPLICIT_ATOMS` atoms.
    """
    check_satisfiable(dfa)
    letters, allowed, table = _letters(dfa, labels)
    reach = _reachability(dfa, table, allowed)
    dist = distance_to_acceptance(dfa, labels)
    order = sorted(range(dfa.num_states), key=lambda q: (int(reach[q].sum()), q))
    tasks = []
    for q in order:
        if dfa.accepting[q] or q == dfa.sink:
            continue
        succ = table[q].copy()
        avoid = allowed & (succ == dfa.sink) if dfa.sink is not None else np.zeros_like(allowed)
        stay = allowed & (succ == q)
        progress = allowed & ~avoid & ~stay & ~reach[succ, q]
        tasks.append(ReachAvoid(q, int(dist[q]), letters, progress, avoid, stay, succ))
    return tasks


@jax.jit
def _solve(mdp: TabularMDP, reward: jax.Array) -> jax.Array:
    return value_iteration(mdp, reward).v


def heuristic_values(
    mdp: TabularMDP,
    labels,
    dfa: DFA,
    *,
    success_reward: float = 10.0,
    obstacle_penalty: float = -5.0,
    discount: float | None = None,
) -> np.ndarray:
    """The heuristic value V0(q, s) of every product state, composed from reach-avoid tasks.

    Conventions: `V0[q, s]` is the value of product state `q * S + s`, the automaton having
    already read the label of s. An accepting q has `success_reward` and the sink
    `obstacle_penalty` (the reward collected on entering them; the product makes them
    terminal). For pairs the product can never visit (no transition reads `labels[s]` into
    q, e.g. an obstacle cell with a non-sink q) V0 is the value of *entering* s in q:
    the penalty on an avoid cell, the next state's value on a progress cell, which makes
    the heatmaps read naturally.

    Args:
        mdp: the labelled MDP (its own terminal states keep no future value).
        labels: `(S,)` int labels (see `labels_from_regions`).
        dfa: the specification's automaton.
        success_reward: value of satisfying the specification.
        obstacle_penalty: value of violating it (entering the sink).
        discount: per-step discount of the sub-tasks; default the MDP's, else 0.95.

    Returns:
        `(Q, S)` float32 values.

    Raises:
        InputError: bad labels, a discount outside (0, 1), or an unsatisfiable specification.
    """
    num_states = mdp.num_states
    labels = check_labels(labels, num_states, dfa)
    tasks = reach_avoid_tasks(dfa, labels)
    gamma = float(discount if discount is not None else mdp.discount or 0.95)
    if not 0.0 < gamma < 1.0:
        raise InputError(f"discount must lie in (0, 1), got {gamma}")
    values = np.zeros((dfa.num_states, num_states))
    values[dfa.accepting] = success_reward
    if dfa.sink is not None:
        values[dfa.sink] = obstacle_penalty
    cells = np.arange(num_states)
    mdp_terminal = np.asarray(mdp.terminal)
    next_states, next_probs = np.asarray(mdp.next_states), np.asarray(mdp.next_probs)
    available = None if mdp.action_mask is None else np.asarray(mdp.action_mask)
    # (Q, S): can the product be in (q, s)? Only if some transition reads labels[s] into q.
    letters, ids = alphabet(labels)
    visitable = np.zeros_like(values, bool)
    visitable[dfa.table(letters)[:, ids], cells[None, :]] = True
    for task in tasks:
        col = np.searchsorted(task.letters, labels)  # (S,) position of each cell's label
        succ = task.successor[col]  # (S,) automaton state after entering each cell
        ends = task.progress[col] | task.avoid[col]
        boundary = np.where(ends, values[succ, cells], 0.0)
        sub = TabularMDP(next_states, next_probs, np.full(num_states, 1.0 / num_states),
                         mdp_terminal | ends, discount=gamma, action_mask=mdp.action_mask)
        entered = np.asarray(_solve(sub, boundary), dtype=float)  # value of entering a cell
        moves = (next_probs * entered[next_states]).sum(-1)  # (S, A)
        if available is not None:  # only the actions the MDP offers
            moves = np.where(available, moves, -np.inf)
        after = gamma * moves.max(-1)
        after = np.where(mdp_terminal, 0.0, after)  # value of standing in a cell, q read
        values[task.state] = np.where(visitable[task.state], after, entered)
    return values.astype(np.float32)
