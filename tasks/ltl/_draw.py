"""Drawing a DFA with matplotlib alone (no Graphviz): states left to right in breadth-first
order, accepting states double-circled, the rejecting sink grey, guards on the arrows."""

from __future__ import annotations

import numpy as np


def _positions(dfa) -> np.ndarray:
    """Breadth-first layers left to right, states of a layer stacked vertically."""
    depth = {dfa.initial: 0}
    frontier = [dfa.initial]
    while frontier:
        nxt = []
        for q in frontier:
            for t in np.unique(dfa.delta[q]):
                if int(t) not in depth:
                    depth[int(t)] = depth[q] + 1
                    nxt.append(int(t))
        frontier = nxt
    for q in range(dfa.num_states):  # hand-built automata may have unreachable states
        depth.setdefault(q, max(depth.values()) + 1)
    pos = np.zeros((dfa.num_states, 2))
    for layer in set(depth.values()):
        members = sorted(q for q, d in depth.items() if d == layer)
        for i, q in enumerate(members):
            pos[q] = (2.2 * layer, 1.6 * (i - (len(members) - 1) / 2))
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
            bend = 0.25 if t < q else 0.0  # arrows pointing back curve away from forward ones
            ax.add_patch(FancyArrowPatch(tuple(start), tuple(end), arrowstyle="-|>",
                                         connectionstyle=f"arc3,rad={bend}", mutation_scale=10,
                                         color="dimgray"))
            mid = (start + end) / 2 + np.array([-direction[1], direction[0]]) * (0.15 + bend)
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
