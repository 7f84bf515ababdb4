"""Fixed points by iteration, differentiated implicitly (memory independent of iterations)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

__all__ = ["solve_fixed_point", "implicit_fixed_point"]


def solve_fixed_point(operator, x0: jax.Array, *, tol: float, max_iterations: int) -> jax.Array:
    """Iterate `x <- operator(x)` until `max|dx| <= tol * max(1, max|x|)` or the cap.

    Not differentiable in reverse mode; see `implicit_fixed_point`.
    """

    def cond(carry):
        i, _, err = carry
        return (i < max_iterations) & (err > 0)

    def body(carry):
        i, x, _ = carry
        x_new = operator(x)
        scale = jnp.maximum(1.0, jnp.max(jnp.abs(x_new)))
        err = jnp.max(jnp.abs(x_new - x)) - tol * scale
        return i + 1, x_new, err

    _, x, _ = jax.lax.while_loop(cond, body, (0, x0, jnp.array(jnp.inf, x0.dtype)))
    return x


def implicit_fixed_point(operator, x0: jax.Array, *, tol: float, max_iterations: int):
    """The fixed point `x* = operator(x*)` of a contraction, with implicit gradients.

    Reverse mode solves the adjoint fixed point `u = g + J^T u` (J = d operator / dx at x*),
    which converges for the same contraction factor, then pulls `u` back to whatever the
    operator closes over (rewards, transition probabilities).

    Args:
        operator: `x (n,) -> (n,)`, a contraction; may close over differentiable arrays.
        x0: `(n,)` starting point.
        tol, max_iterations: as in `solve_fixed_point` (used by both solves).
    """
    converted, consts = _hoist_tracers(operator, x0)
    return _fixed_point(converted, tol, max_iterations, consts, x0)


def _hoist_tracers(operator, x0: jax.Array):
    """`operator` as `f(x, *consts)` with every closed-over tracer made an explicit argument.

    Unlike `jax.closure_convert`, which hoists only floating-point tracers, this also hoists
    integer ones (successor indices closed over from an enclosing `jit`): left inside the
    custom-VJP rule, they would escape their trace when the backward pass is built outside it
    (for instance `grad` of a function that calls a jitted likelihood).
    """
    closed = jax.make_jaxpr(operator)(x0)
    hoist = [isinstance(c, jax.core.Tracer) for c in closed.consts]
    hoisted = [c for c, h in zip(closed.consts, hoist, strict=True) if h]
    kept = [c for c, h in zip(closed.consts, hoist, strict=True) if not h]

    def converted(x, *args):
        args_it, kept_it = iter(args), iter(kept)
        consts = [next(args_it) if h else next(kept_it) for h in hoist]
        return jax.core.eval_jaxpr(closed.jaxpr, consts, x)[0]

    return converted, hoisted


@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2))
def _fixed_point(f, tol, max_iterations, consts, x0):
    return solve_fixed_point(lambda x: f(x, *consts), x0, tol=tol, max_iterations=max_iterations)


def _fixed_point_fwd(f, tol, max_iterations, consts, x0):
    x_star = _fixed_point(f, tol, max_iterations, consts, x0)
    return x_star, (consts, x_star)


def _fixed_point_bwd(f, tol, max_iterations, residuals, x_star_bar):
    consts, x_star = residuals
    _, vjp_x = jax.vjp(lambda x: f(x, *consts), x_star)
    u = solve_fixed_point(lambda u: x_star_bar + vjp_x(u)[0], x_star_bar, tol=tol,
                          max_iterations=max_iterations)
    _, vjp_consts = jax.vjp(lambda *c: f(x_star, *c), *consts)
    return list(vjp_consts(u)), jnp.zeros_like(x_star)


_fixed_point.defvjp(_fixed_point_fwd, _fixed_point_bwd)
