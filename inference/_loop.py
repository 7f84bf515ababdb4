"""Running a pure `step` to convergence: jitted chunks of `lax.scan`, a progress bar between.

Chunking keeps the hot loop compiled while still letting Python show progress and stop early;
the step itself must freeze once converged (so extra steps in the last chunk change nothing).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

__all__ = ["run_chunked"]


def run_chunked(
    step: Callable[..., tuple[Any, Any]],
    state: Any,
    args: tuple = (),
    *,
    max_iterations: int,
    is_converged: Callable[[Any], Any],
    chunk: int = 25,
    progress: bool | None = None,
    description: str = "fit",
    metric: Callable[[Any], float] | None = None,
) -> tuple[Any, Any, int]:
    """Iterate `state, info = step(state)` up to `max_iterations` times.

    Args:
        step: pure `(state, *args) -> (state, info)`; `info` leaves are stacked over steps.
        state: initial state pytree.
        args: data pytrees passed to every step (traced, not baked into the compiled code).
        max_iterations: cap on steps.
        is_converged: `state -> bool` (checked between chunks).
        chunk: steps per compiled `lax.scan`.
        progress: show a tqdm bar (default: when stderr is a terminal).
        description: bar label.
        metric: `info -> float` shown on the bar (applied to the last info of a chunk).

    Returns:
        `(final state, infos stacked over the steps run, number of steps run)`.
    """
    if progress is None:
        progress = sys.stderr.isatty()
    chunk = max(1, min(chunk, max_iterations))

    @jax.jit
    def run(s, a):
        return jax.lax.scan(lambda c, _: step(c, *a), s, None, length=chunk)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_iterations, desc=description, leave=False)
    infos, done = [], 0
    try:
        while done < max_iterations:
            state, info = run(state, args)
            infos.append(info)
            done += chunk
            if bar is not None:
                bar.update(chunk)
                if metric is not None:
                    bar.set_postfix(value=f"{metric(jax.tree.map(lambda x: x[-1], info)):.4g}")
            if bool(is_converged(state)):
                break
    finally:
        if bar is not None:
            bar.close()
    stacked = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *infos)
    return state, stacked, min(done, max_iterations)
