"""Drawing a DFA with matplotlib alone (no Graphviz): states left to right in the order the
automaton moves through them, the rejecting sink grey and alone below, accepting states
double-circled, guards on the arrows."""

from __future__ import annotations

import numpy as np


def _layers(dfa) -> np.ndarray:
    """`(Q,)` column of each state: the longest path from the initial state through the
    automaton's strongly connected components (states of one cycle share a column)."""
    q_count = dfa.num_states
    step = np.zeros((q_count, q_count), bool)
    for q in range(q_count):
        step[q, dfa.successors(q)] = True
    reach = step.copy()
    while True:
        wider = reach | ((reach.astype(np.int32) @ reach.astype(np.int32)) > 0)
        if (wider == reach).all():
            break
        reach = wider
    same = (reach & reach.T) | np.eye(q_count, dtype=bool)
    layer = np.zeros(q_count, int)
    for q in sorted(range(q_count), key=lambda q: -int(reach[q].sum())):  # ancestors first
        for t in np.flatnonzero(step[q] & ~same[q]):
            layer[t] = max(layer[t], layer[q] + 1)
    return layer


def _positions(dfa) -> np.ndarray:
    """Columns by `_layers`, states of a column stacked; the sink alone below the middle."""
    layer = _layers(dfa)
    others = [q for q in range(dfa.num_states) if q != dfa.sink]
    if dfa.sink is not None and others:
        layer[dfa.sink] = -1
    pos = np.zeros((dfa.num_states, 2))
    for column in sorted(set(layer[others].tolist())):
        members = [q for q in others if layer[q] == column]
        for i, q in enumerate(members):
            pos[q] = (2.2 * column, 1.6 * (i - (len(members) - 1) / 2))
    if dfa.sink is not None and others:
        pos[dfa.sink] = (pos[others, 0].mean(), pos[others, 1].min() - 2.0)
    return pos


def draw_dfa(dfa, ax=None, *, fontsize: float = 8.0, radius: float = 0.35, max_guard: int = 40):
    """Draw `dfa` on `ax` (a new figure's axes if None) and return the axes.

    Args:
        dfa: the automaton.
        ax: matplotlib axes.
        fontsize: text size of state names and guards.
        radius: state circle radius (data units; layers are 2.2 apart).
        max_guard: guards longer than this many characters are shortened with an ellipsis.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, FancyArrowPatch

    if ax is None:
        _, ax = plt.subplots(figsize=(2.2 + 1.8 * dfa.num_states, 3.5))
    pos = _positions(dfa)
    layer = _layers(dfa)

    def short(text: str) -> str:
        return text if len(text) <= max_guard else text[: max_guard - 3] + "..."

    for q in range(dfa.num_states):
        x, y = pos[q]
        colour = "lightgrey" if q == dfa.sink else "white"
        ax.add_patch(Circle((x, y), radius, facecolor=colour, edgecolor="black", zorder=2))
        if dfa.accepting[q]:
            ax.add_patch(Circle((x, y), radius * 0.82, fill=False, edgecolor="black", zorder=3))
        ax.text(x, y, f"q{q}", ha="center", va="center", fontsize=fontsize, zorder=4)
    x0, y0 = pos[dfa.initial]
    ax.add_patch(FancyArrowPatch((x0 - 3 * radius, y0), (x0 - radius, y0), arrowstyle="-|>",
                                 mutation_scale=10, color="black"))
    for q in range(dfa.num_states):
        for t, guard in dfa.guards(q).items():
            (x, y), (u, v) = pos[q], pos[t]
            if t == q:
                ax.add_patch(FancyArrowPatch((x - radius / 2, y + radius), (x + radius / 2,
                             y + radius), connectionstyle="arc3,rad=-1.6", arrowstyle="-|>",
                             mutation_scale=8, color="dimgray"))
                ax.text(x, y + 2.3 * radius, short(guard), ha="center", va="bottom",
                        fontsize=fontsize * 0.85)
                continue
            direction = np.array([u - x, v - y]) / np.hypot(u - x, v - y)
            start, end = pos[q] + radius * direction, pos[t] - radius * direction
            gap = layer[t] - layer[q]
            # arrows skipping columns arc over the ones in between; backward ones bend too
            bend = 0.0 if t == dfa.sink or gap == 1 else (-0.2 * (gap - 1) if gap > 1 else 0.3)
            ax.add_patch(FancyArrowPatch(tuple(start), tuple(end), arrowstyle="-|>",
                                         connectionstyle=f"arc3,rad={bend}", mutation_scale=10,
                                         color="dimgray"))
            chord = end - start  # arc3's curve passes mid + bend / 2 * (dy, -dx)
            mid = (start + end) / 2 + 0.5 * bend * np.array([chord[1], -chord[0]])
            ax.text(mid[0], mid[1], short(guard), ha="center", va="center",
                    fontsize=fontsize * 0.85, bbox=dict(facecolor="white", edgecolor="none",
                                                        alpha=0.8, pad=0.5))
    xs, ys = pos[:, 0], pos[:, 1]
    ax.set_xlim(xs.min() - 4 * radius, xs.max() + 2 * radius)
    ax.set_ylim(ys.min() - 2 * radius, ys.max() + 4 * radius)
    ax.set_aspect("equal")
    ax.axis("off")
    if dfa.formula:
        ax.set_title(dfa.formula, fontsize=fontsize + 1)
    return ax
