"""Figures (matplotlib, imported lazily; no pyplot, so no backend is touched unless the
caller brings its own axes)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_curves"]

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
