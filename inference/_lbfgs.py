"""An L-BFGS that evaluates its objective's gradient in one place.

EM refits a cluster's reward by L-BFGS in every move it proposes (a new cluster, a merge, a
split-and-merge), in the final polish and in the refinement's scores, so the refit is inlined
in most of the programs a fit compiles. `optax.lbfgs` with its zoom line search traces the
objective's value and gradient three times (the first iteration's, the line search's first
trial, the zoom loop's), and for the soft-Bellman likelihood each copy is a forward and a
backward pass over the horizon that XLA compiles anew: a refit compiled in about twice the
time of the one here. Here every objective evaluation happens at one call site, a
`lax.while_loop` step that either accepts its trial point (Armijo's sufficient decrease) and
takes the next L-BFGS direction there, or backs off: one traced copy, at most `evaluations`
of them, stopping once an accepted step gains nothing above float32 rounding.

No curvature (Wolfe) condition is enforced; a pair `(s, y)` enters the history only where
`s . y > 0`, which keeps the inverse-Hessian estimate positive definite. A rejected trial is
followed by the minimum of the quadratic through the values (clipped to [0.1, 0.5] of the
step); an accepted one by the quasi-Newton step, capped at twice the step taken after a step
that had to back off. `tests/test_lbfgs.py` checks it against closed forms, SciPy, and the
optimum that `optax.lbfgs` reaches on EM's block-world refits.

Limitation: there is no extrapolation (a zoom line search's expansion), so a trial is never
longer than the quasi-Newton step. On a badly conditioned objective with a large offset (e.g.
`1e3 + 1e4 x0^2 + 1e-2 (x1 - 10)^2`, float32) the first curvature pair scales the slow direction
so small that an accepted step gains nothing above rounding and the search stops short, where
`optax.lbfgs` gets there. EM's refits (conditioning up to about 1e3 in the probes) did not hit
this, but it is why `"optax"` is the safer default for other objectives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["minimize_lbfgs", "lbfgs_trace"]

_ARMIJO = 1e-4  # sufficient-decrease constant c1


class _Search(NamedTuple):
    point: jax.Array        # (D,) the accepted point
    value: jax.Array        # objective there (inf before the first evaluation)
    grad: jax.Array         # (D,) gradient there
    direction: jax.Array    # (D,) current search direction
    step: jax.Array         # step length of the next trial
    s_hist: jax.Array       # (M, D) point differences, newest first
    y_hist: jax.Array       # (M, D) gradient differences
    rho: jax.Array          # (M,) 1 / (s . y); 0 marks an empty slot
    started: jax.Array      # bool: the start point has been evaluated
    backed_off: jax.Array   # bool: the current step is shorter than its first trial


def _two_loop(grad, s_hist, y_hist, rho):
    """`-H grad` for the L-BFGS inverse-Hessian estimate H (Nocedal & Wright, alg. 7.4);
    empty slots (rho = 0) change nothing."""

    def newest_first(q, i):
        a = rho[i] * (s_hist[i] @ q)
        return q - a * y_hist[i], a

    memory = rho.shape[0]
    q, alphas = jax.lax.scan(newest_first, grad, jnp.arange(memory))
    yy = y_hist[0] @ y_hist[0]
    gamma = jnp.where(rho[0] > 0, (s_hist[0] @ y_hist[0]) / jnp.maximum(yy, 1e-30), 1.0)

    def oldest_first(z, i):
        b = rho[i] * (y_hist[i] @ z)
        return z + s_hist[i] * (alphas[i] - b), None

    z, _ = jax.lax.scan(oldest_first, gamma * q, jnp.arange(memory)[::-1])
    return -z


def _backtrack(search: _Search, value, slope):
    """The next, shorter step after a rejected trial: the minimum of the quadratic through the
    value and slope at the point and the trial's value, kept within [0.1, 0.5] of the step
    (a halving where the trial's value is not finite)."""
    t = search.step
    curvature = value - search.value - slope * t
    interpolated = -slope * t * t / jnp.maximum(2.0 * curvature, 1e-30)
    shorter = jnp.clip(interpolated, 0.1 * t, 0.5 * t)
    return jnp.where(jnp.isfinite(value) & (curvature > 0), shorter, 0.5 * t).astype(t.dtype)


def minimize_lbfgs(fun: Callable[[jax.Array], jax.Array], start: jax.Array, *,
                   evaluations: int, memory: int = 10, rtol: float | None = None) -> jax.Array:
    """Minimise `fun` from `start` with at most `evaluations` evaluations of its value and
    gradient.

    Args:
        fun: `(D,) -> ()` scalar objective, differentiable.
        start: `(D,)` start point.
        evaluations: the budget (static); the first evaluates `start`.
        memory: L-BFGS history length.
        rtol: stop once an accepted step lowers `fun` by at most `rtol * |fun|` (default: the
            machine epsilon of `start`'s dtype, where what is left is rounding).

    Returns:
        `(D,)` the last point accepted (`start` if no trial decreased `fun`, e.g. where it
        is not finite). Pure and jittable; traces `jax.value_and_grad(fun)` once.
    """
    return lbfgs_trace(fun, start, evaluations=evaluations, memory=memory, rtol=rtol)[0]


def lbfgs_trace(fun: Callable[[jax.Array], jax.Array], start: jax.Array, *,
                evaluations: int, memory: int = 10, rtol: float | None = None):
    """`minimize_lbfgs` with its record: `(point (D,), values (E,), accepted (E,))`, the
    objective at the point after each evaluation and whether that evaluation moved it (the
    first, at `start`, counts as moved); entries after the stop repeat the last value and are
    False."""
    if evaluations < 1 or memory < 1:
        raise ValueError(f"evaluations and memory must be >= 1, got {evaluations}, {memory}")
    if not jnp.issubdtype(start.dtype, jnp.floating):
        raise ValueError(f"start must be floating point, got {start.dtype}")
    value_and_grad = jax.value_and_grad(fun)
    dim = start.shape[0]
    dtype = start.dtype
    eps = float(jnp.finfo(dtype).eps)
    tol = eps if rtol is None else rtol

    def gradient_step(grad):  # a bare-gradient trial moves at most unit length
        return jnp.minimum(1.0, 1.0 / jnp.maximum(jnp.linalg.norm(grad), 1e-30))

    def evaluate(carry):
        search, count, done, values, moves = carry
        trial = jnp.where(search.started, search.point + search.step * search.direction,
                          search.point)
        value, grad = value_and_grad(trial)
        value, grad = value.astype(dtype), grad.astype(dtype)  # the carry keeps start's dtype
        slope = search.grad @ search.direction
        accepted = search.started & jnp.isfinite(value) & (
            value <= search.value + _ARMIJO * search.step * slope)
        moved = accepted | ~search.started  # the start point's evaluation is taken as is
        done = accepted & (search.value - value <= tol * jnp.abs(value))
        s, y = trial - search.point, grad - search.grad
        sy = s @ y
        learn = accepted & (sy > 0)
        s_hist = jnp.where(learn, jnp.roll(search.s_hist, 1, axis=0).at[0].set(s),
                           search.s_hist)
        y_hist = jnp.where(learn, jnp.roll(search.y_hist, 1, axis=0).at[0].set(y),
                           search.y_hist)
        rho = jnp.where(learn, jnp.roll(search.rho, 1).at[0].set(1.0 / jnp.where(learn, sy,
                                                                                  1.0)),
                        search.rho)
        value_at_trial = value
        value = jnp.where(moved, value, search.value)
        grad = jnp.where(moved, grad, search.grad)
        direction = _two_loop(grad, s_hist, y_hist, rho)
        # A direction that does not descend (rounding) falls back to the gradient's.
        direction = jnp.where(grad @ direction < 0, direction, -grad)
        # The next trial: the full quasi-Newton step, but after a quasi-Newton step that had
        # to back off, at most twice the step taken, so that it does not overshoot again at
        # once. Without curvature pairs the direction is the bare gradient, stepped at most
        # unit length.
        capped = accepted & search.backed_off & (search.rho[0] > 0)
        unit = jnp.where(rho[0] > 0, jnp.where(capped, jnp.minimum(1.0, 2.0 * search.step), 1.0),
                         gradient_step(grad))
        step = jnp.where(moved, unit, _backtrack(search, value_at_trial, slope))
        # Backing off has left no step that moves the point (at rounding level): a
        # quasi-Newton search restarts along the bare gradient with its history cleared; a
        # gradient search that gets there has converged.
        point = jnp.where(moved, trial, search.point)
        direction = jnp.where(moved, direction, search.direction)
        stuck = ~moved & (step * jnp.max(jnp.abs(direction))
                          <= eps * (1.0 + jnp.max(jnp.abs(point))))
        restart = stuck & (rho[0] > 0)
        done = done | (stuck & ~restart)
        rho = jnp.where(restart, 0.0, rho)
        direction = jnp.where(restart, -grad, direction)
        step = jnp.where(restart, gradient_step(grad), step)
        search = _Search(point, value, grad, direction, step.astype(dtype),
                         s_hist, y_hist, rho, jnp.array(True), ~moved & ~restart)
        return (search, count + 1, done, values.at[count].set(value),
                moves.at[count].set(moved))

    zeros = jnp.zeros((memory, dim), dtype)
    init = _Search(start, jnp.array(jnp.inf, dtype), jnp.zeros_like(start),
                   jnp.zeros_like(start), jnp.ones((), dtype), zeros, zeros,
                   jnp.zeros(memory, dtype), jnp.array(False), jnp.array(False))
    # A while loop, not a scan: a refit that has converged stops (most of EM's do within
    # the budget); under `vmap` it runs to the slowest member's count.
    search, count, _, values, moves = jax.lax.while_loop(
        lambda c: (c[1] < evaluations) & ~c[2], evaluate,
        (init, jnp.array(0, jnp.int32), jnp.array(False),
         jnp.full(evaluations, jnp.inf, dtype), jnp.zeros(evaluations, bool)))
    values = jnp.where(jnp.arange(evaluations) < count, values, search.value)
    return search.point, values, moves
