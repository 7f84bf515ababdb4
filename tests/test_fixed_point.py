"""Tests of `bcirl.models.fixed_point`: iteration to a fixed point and its implicit gradient.

The reference is the affine contraction x = b + gamma * M x, whose fixed point and gradients
have closed forms via `numpy.linalg.solve`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models.fixed_point import implicit_fixed_point, solve_fixed_point


def affine_problem(seed, n=5, gamma=0.9):
    """A random row-stochastic M and offset b (float64 NumPy)."""
    rng = np.random.default_rng(seed)
    M = rng.random((n, n))
    M /= M.sum(1, keepdims=True)
    b = rng.normal(size=n)
    g = rng.normal(size=n)  # cotangent for a linear loss g . x*
    return M, b, g, gamma


def fixed_point_of(M, b, gamma, tol=1e-12, max_iterations=10_000):
    def operator(x):
        return b + gamma * (M @ x)

    return implicit_fixed_point(operator, jnp.zeros(b.shape[0], b.dtype), tol=tol,
                                max_iterations=max_iterations)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solution_matches_linear_solve(seed):
    with jax.enable_x64(True):
        M, b, _, gamma = affine_problem(seed)
        x = solve_fixed_point(lambda x: jnp.asarray(b) + gamma * (jnp.asarray(M) @ x),
                              jnp.zeros(5), tol=1e-13, max_iterations=10_000)
        np.testing.assert_allclose(x, np.linalg.solve(np.eye(5) - gamma * M, b), rtol=1e-10,
                                   atol=1e-10)


def test_stops_at_the_iteration_cap():
    x = solve_fixed_point(lambda x: 0.5 * x + 1.0, jnp.zeros(3), tol=1e-12, max_iterations=3)
    np.testing.assert_allclose(x, np.full(3, 1.75))  # 0 -> 1 -> 1.5 -> 1.75


def test_stops_when_the_change_is_within_relative_tolerance():
    """x_k = 2 - 2^-k: the first k with 2^-k <= tol * max(1, |x_k|) = 0.1 * x_k is k = 3."""
    x = solve_fixed_point(lambda x: 0.5 * x + 1.0, jnp.zeros(()), tol=0.1, max_iterations=100)
    np.testing.assert_allclose(x, 1.875)


@pytest.mark.parametrize("seed", [0, 1])
def test_implicit_gradient_matches_closed_form(seed):
    """d(g . x*)/db = (I - gamma M)^-T g; d/dM = gamma * u x*^T with u that vector."""
    with jax.enable_x64(True):
        M, b, g, gamma = affine_problem(seed)

        def loss(M, b):
            return jnp.dot(jnp.asarray(g), fixed_point_of(M, b, gamma))

        grad_M, grad_b = jax.grad(loss, argnums=(0, 1))(jnp.asarray(M), jnp.asarray(b))
        A = np.eye(5) - gamma * M
        x_star = np.linalg.solve(A, b)
        u = np.linalg.solve(A.T, g)
        np.testing.assert_allclose(grad_b, u, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(grad_M, gamma * np.outer(u, x_star), rtol=1e-9, atol=1e-9)


def test_implicit_gradient_under_jit_and_vmap():
    with jax.enable_x64(True):
        M, _, g, gamma = affine_problem(3)
        bs = np.random.default_rng(3).normal(size=(4, 5))

        def loss(b):
            return jnp.dot(jnp.asarray(g), fixed_point_of(jnp.asarray(M), b, gamma))

        batched = jax.jit(jax.vmap(jax.grad(loss)))(jnp.asarray(bs))
        u = np.linalg.solve((np.eye(5) - gamma * M).T, g)
        np.testing.assert_allclose(batched, np.broadcast_to(u, (4, 5)), rtol=1e-9, atol=1e-9)
        values = jax.jit(jax.vmap(loss))(jnp.asarray(bs))
        ref = [g @ np.linalg.solve(np.eye(5) - gamma * M, b) for b in bs]
        np.testing.assert_allclose(values, ref, rtol=1e-9)


def test_gradient_does_not_depend_on_the_starting_point():
    M, b, g, gamma = affine_problem(4)

    def loss(x0):
        x = implicit_fixed_point(lambda x: jnp.asarray(b, jnp.float32) + gamma * (
            jnp.asarray(M, jnp.float32) @ x), x0, tol=1e-6, max_iterations=1000)
        return jnp.dot(jnp.asarray(g, jnp.float32), x)

    np.testing.assert_array_equal(jax.grad(loss)(jnp.ones(5)), np.zeros(5))


def test_reverse_mode_holds_no_per_iteration_state():
    """The gradient's program is the same whatever the iteration cap (nothing is stacked)."""
    M, b, g, gamma = affine_problem(5)

    def grad_program(max_iterations):
        def loss(b):
            x = implicit_fixed_point(lambda x: b + gamma * (jnp.asarray(M, jnp.float32) @ x),
                                     jnp.zeros(5), tol=1e-7, max_iterations=max_iterations)
            return jnp.dot(jnp.asarray(g, jnp.float32), x)

        return str(jax.make_jaxpr(jax.grad(loss))(jnp.asarray(b, jnp.float32)))

    small, large = grad_program(7777), grad_program(123456)
    assert "scan" not in large and "7777" in small and "123456" in large
    assert small.replace("7777", "#") == large.replace("123456", "#")


def test_integer_arrays_closed_over_from_an_inner_jit_do_not_leak():
    """Regression: `jax.closure_convert` hoists only float tracers; an index array closed
    over inside a jitted caller escaped its trace when `grad` built the backward pass."""
    gamma, n = 0.5, 4
    perm = jnp.array([2, 0, 3, 1])

    @jax.jit
    def solve(b, index):
        return implicit_fixed_point(lambda x: b + gamma * x[index], jnp.zeros(n), tol=1e-7,
                                    max_iterations=1000)

    b = jnp.arange(1.0, n + 1.0)
    x = solve(b, perm)
    np.testing.assert_allclose(x, b + gamma * x[perm], rtol=1e-5)
    # sum(x*) = sum(b) / (1 - gamma) for a permutation, so every partial is 1 / (1 - gamma).
    grad = jax.grad(lambda b: solve(b, perm).sum())(b)
    np.testing.assert_allclose(grad, np.full(n, 1.0 / (1.0 - gamma)), rtol=1e-5)
