"""Figures (matplotlib, imported lazily; no pyplot, so no backend is touched unless the
caller brings its own axes)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_curves", "plot_cluster_weights", "plot_assignments", "plot_tracks",
           "plot_history"]

_VARIANT_LABELS = {"prior": "heuristic critic init (V0)", "no_prior": "no prior"}


def plot_curves(summary: dict[str, dict], path: str | None = None, *, axes=None,
                title: str = "", threshold: float = 0.9):
    """Success rate and mean return vs environment steps, mean and 5-95% band per variant.

    Args:
        summary: from `bcirl.experiments.summarise`.
        path: where to save a PNG (only when `axes` is None).
        axes: two matplotlib axes to draw into (e.g. from `plt.subplots(1, 2)`); default a
            new figure (no pyplot, so no backend is touched).
        title: figure title.
        threshold: drawn as a dashed line on the success panel.

    Returns:
        The matplotlib `Figure`.
    """
    from matplotlib.figure import Figure

    if axes is None:
        fig = Figure(figsize=(10, 3.8))
        axes = fig.subplots(1, 2)
    fig = axes[0].figure
    for name, s in summary.items():
        steps = np.asarray(s["env_steps"])
        for ax, key in zip(axes, ("success_rate", "return"), strict=True):
            band = s[key]
            line, = ax.plot(steps, band["mean"], label=_VARIANT_LABELS.get(name, name))
            ax.fill_between(steps, band["p5"], band["p95"], color=line.get_color(), alpha=0.2)
    axes[0].axhline(threshold, color="grey", lw=0.8, ls="--")
    axes[0].set(xlabel="environment steps (per seed)", ylabel="success rate", ylim=(-0.02, 1.02))
    axes[1].set(xlabel="environment steps (per seed)", ylabel="episode return")
    axes[0].legend(loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _figure(width: float, height: float, axes=None):
    from matplotlib.figure import Figure

    if axes is None:
        return Figure(figsize=(width, height)).subplots()
    return axes


def _save(ax, path: str | None):
    fig = ax.figure
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def plot_cluster_weights(weights, feature_names, path: str | None = None, *, axes=None,
                         labels=None, title: str = "", apart=()):
    """A grouped bar chart of reward weights, one group per feature, one bar per cluster.

    Args:
        weights: `(K, D)`; feature_names: D names; labels: K legend entries (default
            "cluster k").
        apart: feature names drawn in a second panel with their own scale (e.g. a collision
            weight that dwarfs the others); `axes` must then be two axes.
    """
    weights = np.asarray(weights)
    names = list(feature_names)
    groups = [[i for i, n in enumerate(names) if n not in apart],
              [i for i, n in enumerate(names) if n in apart]]
    groups = [g for g in groups if g]
    if axes is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(1.5 + 1.3 * len(names), 3.6))
        axes = fig.subplots(1, len(groups), width_ratios=[len(g) for g in groups],
                            squeeze=False)[0]
    axes = np.atleast_1d(axes)
    K = weights.shape[0]
    width = 0.8 / K
    for ax, group in zip(axes, groups, strict=True):
        for k in range(K):
            ax.bar(np.arange(len(group)) + (k - (K - 1) / 2) * width, weights[k, group], width,
                   label=labels[k] if labels is not None else f"cluster {k}")
        ax.axhline(0, color="black", lw=0.6)
        ax.set_xticks(np.arange(len(group)), [names[i] for i in group])
    axes[0].set(ylabel="reward weight", title=title)
    axes[0].legend(fontsize=8)
    return _save(axes[0], path)


def plot_assignments(responsibilities, labels, label_names, path: str | None = None, *,
                     axes=None, title: str = ""):
    """The responsibility matrix `(N, K)`, demonstrations sorted by their true label."""
    resp = np.asarray(responsibilities)
    labels = np.asarray(labels)
    order = np.argsort(labels, kind="stable")
    ax = _figure(1.5 + 0.6 * resp.shape[1], 5.0, axes)
    image = ax.imshow(resp[order], aspect="auto", vmin=0, vmax=1, cmap="viridis",
                      interpolation="nearest")
    edges = np.flatnonzero(np.diff(labels[order])) + 0.5
    for y in edges:
        ax.axhline(y, color="white", lw=1)
    centres = [np.mean(np.flatnonzero(labels[order] == i)) for i in np.unique(labels)]
    ax.set_yticks(centres, [label_names[i] for i in np.unique(labels)])
    ax.set_xticks(np.arange(resp.shape[1]), [f"{k}" for k in range(resp.shape[1])])
    ax.set(xlabel="cluster", title=title or "responsibilities")
    ax.figure.colorbar(image, ax=ax, fraction=0.08)
    return _save(ax, path)


def plot_tracks(x, y, lengths, groups, group_names, path: str | None = None, *, axes=None,
                per_group: int = 4, title: str = ""):
    """A few trajectories (road position) per group, one panel per group.

    Args:
        x, y: `(N, T)` positions in metres; lengths: `(N,)` points per trajectory;
        groups: `(N,)` group of each (e.g. the assigned cluster); group_names: per group.
    """
    from matplotlib.figure import Figure

    groups = np.asarray(groups)
    shown = [g for g in np.unique(groups)]
    if axes is None:
        fig = Figure(figsize=(9, 1.3 + 1.2 * len(shown)))
        axes = np.atleast_1d(fig.subplots(len(shown), 1, sharex=True))
    for ax, g in zip(axes, shown, strict=True):
        for n in np.flatnonzero(groups == g)[:per_group]:
            m = int(lengths[n])
            ax.plot(x[n, :m] - x[n, 0], y[n, :m], marker=".", ms=3, lw=1)
        ax.set_ylim(ax.get_ylim()[::-1])  # lane 0 (the left-most) on top, as on screen
        ax.set(ylabel="lateral (m)", title=group_names[g] if group_names else f"{g}")
    axes[-1].set(xlabel="distance driven (m)")
    if title:
        axes[0].figure.suptitle(title)
    return _save(axes[0], path)


def plot_history(curves: dict[str, np.ndarray], path: str | None = None, *, axes=None,
                 ylabel: str = "log-likelihood", title: str = ""):
    """Objective per iteration, one line per fit (e.g. `{"maxent": ..., "em": ...}`)."""
    ax = _figure(6, 3.6, axes)
    for name, values in curves.items():
        ax.plot(np.arange(1, len(values) + 1), values, label=name)
    ax.set(xlabel="iteration", ylabel=ylabel, title=title)
    ax.legend()
    return _save(ax, path)
