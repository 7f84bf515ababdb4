"""The MaxEnt likelihood of a control sequence, `p(u) = exp(w . Phi(u)) / Z(w)`, with the
partition function `Z(w) = ∫ exp(w . Phi(u)) du` over `u in R^d` (`d = 2 T`) approximated.
A scene with a `length` L below its padded horizon T integrates over the `d = 2 L` controls of
its steps only (`Scene.length`): every function here gives a padded scene exactly the result
of its truncation to L steps.

Two approximations, both said to be approximations:

- Laplace (Levine & Koltun 2012): expand `r(u) = w . Phi(u)` to second order around a
  control sequence `u0`, `r(u0 + x) ≈ r0 + g.x + x.H x / 2`, and integrate the Gaussian:
  `log Z ≈ r0 + g.(-H)^-1 g / 2 + (d/2) log 2π - log det(-H) / 2`. Around the locally optimal
  sequence u* (g = 0) this is `w . Phi(u*) + (d/2) log 2π - log det(-H) / 2`; around a
  demonstration it gives Levine & Koltun's likelihood without an inner optimisation. Exact
  when `r` is quadratic in `u` (linear dynamics, quadratic features); `+inf` where `-H` is not
  positive definite (the expansion has no finite integral).
- Importance sampling from a Gaussian proposal `N(mean, diag(scale^2))` (e.g. perturbations
  of a demonstration's controls): `Z ≈ (1/K) sum_k exp(r(u_k)) / q(u_k)`, unbiased for Z
  (not for log Z), reported with the delta-method variance of its log and the effective
  sample size `(sum_k a_k)^2 / sum_k a_k^2`.

The expansion's pieces depend on the weights only linearly (`g = J^T w`, `H = sum_k w_k H_k`),
so `expand` computes the features' values, Jacobian and Hessians once per trajectory and a
fit evaluates the likelihood at any w from them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .trajectory import Scene, TrajectoryModel, live_controls, trajectory_features

__all__ = ["Expansion", "LaplaceResult", "ISEstimate", "expand", "laplace_log_partition",
           "laplace_log_likelihood", "reward_hessian", "optimal_controls",
           "laplace_at_optimum", "sample_laplace", "importance_log_partition",
           "importance_estimate", "trajectory_bayes", "SCENES_AXIS"]


class Expansion(NamedTuple):
    """Second-order expansion of the features around a control sequence (batch: leading N).

    Attributes:
        features: `(D,)` `Phi(u0)`.
        jacobian: `(D, d)` `dPhi/du` at u0 (controls flattened, `d = 2 T`).
        hessians: `(D, d, d)` the Hessian of each feature at u0.
        live: `(d,)` 1 for the controls of the trajectory's steps, 0 for those of padding
            past its length (`Scene.length`; no feature depends on them, and the partition
            function integrates over the live ones only); None: all live.
    """

    features: jax.Array
    jacobian: jax.Array
    hessians: jax.Array
    live: jax.Array | None = None


class LaplaceResult(NamedTuple):
    """`log_z` scalar (`+inf` where `-H` is not positive definite), `logdet` = log det(-H),
    `mode_shift (d,)` = `(-H)^-1 g` (the Newton step from u0 to the expansion's maximum), and
    `ok` (bool): `-H` positive definite."""

    log_z: jax.Array
    logdet: jax.Array
    mode_shift: jax.Array
    ok: jax.Array


class ISEstimate(NamedTuple):
    """An importance-sampling estimate of log Z (approximate).

    Attributes:
        log_z: scalar, `log` of the unbiased estimate of Z.
        log_z_variance: scalar, delta-method variance of `log_z`,
            `Var(a) / (K mean(a)^2)` with `a_k = exp(r(u_k)) / q(u_k)`.
        ess: scalar, effective sample size `(sum a)^2 / sum a^2` in `[1, K]`.
        log_weights: `(K,)` `log a_k`.
    """

    log_z: jax.Array
    log_z_variance: jax.Array
    ess: jax.Array
    log_weights: jax.Array


def expand(model: TrajectoryModel, scene: Scene, controls: jax.Array) -> Expansion:
    """The features, their Jacobian and Hessians at `controls (T, 2)` of one scene."""
    shape = controls.shape

    def phi(flat):
        return trajectory_features(model, scene, flat.reshape(shape))

    def jacobian(flat):
        value, pullback = jax.vjp(phi, flat)
        (jac,) = jax.vmap(pullback)(jnp.eye(value.shape[0], dtype=value.dtype))
        return jac, (value, jac)

    # One forward-over-reverse pass gives all three (`jax.hessian` is the same jacfwd of the
    # jacrev); separate calls traced and compiled the Jacobian twice and the features thrice.
    hessians, (value, jac) = jax.jacfwd(jacobian, has_aux=True)(controls.reshape(-1))
    return Expansion(value, jac, hessians, live_controls(scene))


def reward_hessian(weights: jax.Array, expansion: Expansion) -> jax.Array:
    """`(d, d)` Hessian `H = sum_k w_k H_k` of `w . Phi` at the expansion point."""
    return jnp.tensordot(weights, expansion.hessians, axes=1)


def laplace_log_partition(weights: jax.Array, expansion: Expansion) -> LaplaceResult:
    """Laplace approximation of log Z(w) from the expansion around u0 (see the module
    docstring; exact in the linear-quadratic case).

    Args:
        weights: `(D,)`.
        expansion: one trajectory's `Expansion` (no batch axis).

    Returns:
        `LaplaceResult`; `log_z = +inf` and `ok = False` where `-H` is not positive definite
        (the gradient there is 0, not NaN).
    """
    d = expansion.jacobian.shape[-1]
    r0 = jnp.dot(weights, expansion.features)
    g = expansion.jacobian.T @ weights
    neg_h = -reward_hessian(weights, expansion)
    neg_h = 0.5 * (neg_h + neg_h.T)
    if expansion.live is not None:
        # Padding coordinates (no feature depends on them: zero rows and columns of H, zero
        # g) get unit curvature, a block that adds 0 to log det(-H), and leave the Gaussian
        # integral's dimension: the result is the live steps' partition function exactly.
        neg_h = neg_h + jnp.diag(1.0 - expansion.live)
    live_dim = d if expansion.live is None else jnp.sum(expansion.live)
    chol = jnp.linalg.cholesky(neg_h)
    ok = jnp.all(jnp.isfinite(chol))
    # The second Cholesky sees a safe matrix where the first failed, so no NaN reaches grad.
    chol = jnp.linalg.cholesky(jnp.where(ok, neg_h, jnp.eye(d, dtype=neg_h.dtype)))
    shift = jax.scipy.linalg.cho_solve((chol, True), g)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol)))
    log_z = (r0 + 0.5 * jnp.dot(g, shift) + 0.5 * live_dim * math.log(2 * math.pi)
             - 0.5 * logdet)
    return LaplaceResult(jnp.where(ok, log_z, jnp.inf), logdet, shift, ok)


def laplace_log_likelihood(weights: jax.Array, expansion: Expansion) -> jax.Array:
    """Approximate `log p(u0) = w . Phi(u0) - log Z(w)`, the partition function by the
    Laplace expansion around u0 itself (Levine & Koltun 2012); `-inf` where `-H` is not
    positive definite. With `g`, `H` at u0 this is
    `-(1/2) g.(-H)^-1 g + (1/2) log det(-H) - (d/2) log 2π` (an approximation)."""
    return jnp.dot(weights, expansion.features) - laplace_log_partition(weights,
                                                                        expansion).log_z


#: The `vmap` axis name of scenes mapped through `optimal_controls` (and `sample_laplace`):
#: under it, the mapped calls share one un-batched decision per Newton step of whether any of
#: them needs an eigendecomposition (`tasks.crossing.demonstrate` maps its scenes so).
SCENES_AXIS = "scenes"


def _any_mapped(predicate: jax.Array) -> jax.Array:
    """Whether `predicate` holds in any call mapped under `SCENES_AXIS`, un-batched (so that
    `lax.cond` on it stays a branch under `vmap`); outside such a map, `predicate`."""
    try:
        return jax.lax.psum(jnp.asarray(predicate, jnp.int32), SCENES_AXIS) > 0
    except NameError:  # not inside a vmap over SCENES_AXIS
        return predicate


def _flat_reward(model: TrajectoryModel, scene: Scene, weights: jax.Array, shape):
    """`w . Phi` as a function of the flattened `(T * 2,)` controls, minus `|x|^2 / 2` over
    the padding coordinates `x` past the scene's length: no feature depends on them, and the
    unit quadratic keeps the Newton search convex there and at 0, and makes the Laplace
    draws of padding standard normal, which `sample_laplace` then zeroes."""
    dead = 1.0 - live_controls(scene)

    def reward(flat):
        value = jnp.dot(weights, trajectory_features(model, scene, flat.reshape(shape)))
        return value - 0.5 * jnp.sum(dead * flat**2)

    return reward


def optimal_controls(model: TrajectoryModel, scene: Scene, weights: jax.Array,
                     init: jax.Array, *, iterations: int = 30,
                     min_curvature: float = 0.05) -> jax.Array:
    """A locally optimal control sequence `argmax_u w . Phi(u)` by damped Newton ascent.

    Each step solves with `-H` made positive definite (saddle-free Newton: eigenvalues
    replaced by their absolute values, clipped below at `min_curvature`; where all of them
    exceed it already, that is the Newton step, solved by Cholesky) and keeps the best of the
    step sizes 1, 1/2, ..., 1/2048 (or no move), so the reward never decreases. Mapped with
    `jax.vmap(..., axis_name=SCENES_AXIS)`, a step skips the eigendecomposition unless some
    mapped call needs it.

    Args:
        model, scene: the features and one scene.
        weights: `(D,)`.
        init: `(T, 2)` start.
        iterations: Newton steps (static).
        min_curvature: smallest eigenvalue kept in `-H`.

    Returns:
        `(T, 2)` controls; 0 at the padding steps past `scene.length`.
    """
    shape = init.shape
    reward = _flat_reward(model, scene, weights, shape)
    live = live_controls(scene)
    steps = 0.5 ** jnp.arange(12.0)

    def body(flat, _):
        g = jax.grad(reward)(flat)
        neg_h = -jax.hessian(reward)(flat)
        neg_h = 0.5 * (neg_h + neg_h.T)
        eye = jnp.eye(neg_h.shape[0], dtype=neg_h.dtype)
        # Where every eigenvalue of -H exceeds min_curvature (near the optimum: all but the
        # first few steps) the saddle-free step is the plain Newton step, solved by Cholesky;
        # the eigendecomposition, most of a step's run time, runs only in the steps where some
        # call needs it (any of those mapped under `SCENES_AXIS`; the Newton step is then
        # taken where it is the saddle-free one, so no call's result depends on the others).
        convex = jnp.all(jnp.isfinite(jnp.linalg.cholesky(neg_h - min_curvature * eye)))
        chol = jnp.linalg.cholesky(jnp.where(convex, neg_h, eye))
        newton = jax.scipy.linalg.cho_solve((chol, True), g)

        def saddle_free():
            vals, vecs = jnp.linalg.eigh(neg_h)
            clipped = vecs @ ((vecs.T @ g) / jnp.maximum(jnp.abs(vals), min_curvature))
            return jnp.where(convex, newton, clipped)

        direction = jax.lax.cond(_any_mapped(~convex), saddle_free, lambda: newton)
        candidates = flat[None] + steps[:, None] * direction[None]
        values = jax.vmap(reward)(candidates)
        values = jnp.where(jnp.isfinite(values), values, -jnp.inf)
        best = jnp.argmax(values)
        better = values[best] > reward(flat)
        return jnp.where(better, candidates[best], flat), None

    flat, _ = jax.lax.scan(body, init.reshape(-1) * live, None, length=iterations)
    return flat.reshape(shape)


def laplace_at_optimum(model: TrajectoryModel, scene: Scene, weights: jax.Array,
                       init: jax.Array, *, iterations: int = 30) -> tuple[jax.Array,
                                                                          LaplaceResult]:
    """`(u* (T, 2), LaplaceResult)`: the Laplace log partition around the locally optimal
    controls found from `init` (`log Z ≈ w . Phi(u*) + (d/2) log 2π - log det(-H) / 2`)."""
    u_star = optimal_controls(model, scene, weights, init, iterations=iterations)
    return u_star, laplace_log_partition(weights, expand(model, scene, u_star))


def sample_laplace(key: jax.Array, model: TrajectoryModel, scene: Scene, weights: jax.Array,
                   init: jax.Array, num_samples: int, *, iterations: int = 30) -> jax.Array:
    """Draws from the Laplace approximation of `p(u) ∝ exp(w . Phi(u))`: `N(u*, (-H)^-1)`
    around the locally optimal controls (exact in the linear-quadratic case; otherwise an
    approximation of the MaxEnt distribution near its mode).

    Args:
        key: PRNG key.
        model, scene, weights: the distribution (one scene).
        init: `(T, 2)` start of the Newton search for u*.
        num_samples: K (static).
        iterations: Newton steps.

    Returns:
        `(K, T, 2)` control sequences (NaN if `-H(u*)` is not positive definite); 0 at the
        padding steps past `scene.length`.
    """
    u_star = optimal_controls(model, scene, weights, init, iterations=iterations)
    # The Hessian of w . Phi itself: the per-feature Hessians of `expand` cost D times more.
    neg_h = -jax.hessian(_flat_reward(model, scene, weights, u_star.shape))(u_star.reshape(-1))
    chol = jnp.linalg.cholesky(0.5 * (neg_h + neg_h.T))
    eps = jax.random.normal(key, (num_samples, u_star.size), u_star.dtype)
    # x = L^-T eps has covariance (L L^T)^-1 = (-H)^-1.
    x = jax.scipy.linalg.solve_triangular(chol, eps.T, lower=True, trans="T").T
    # -H is block-diagonal between live and padding coordinates, so the live ones are exact
    # draws of the truncated trajectory's distribution.
    x = x * live_controls(scene)
    return u_star[None] + x.reshape((num_samples,) + u_star.shape)


def importance_log_partition(key: jax.Array, model: TrajectoryModel, scene: Scene,
                             weights: jax.Array, mean: jax.Array, scale,
                             num_samples: int) -> ISEstimate:
    """Importance-sampling estimate of log Z(w) from the proposal `N(mean, diag(scale^2))`
    (an approximation whose error the returned variance and ESS describe).

    Args:
        key: PRNG key.
        model, scene, weights: the distribution (one scene).
        mean: `(T, 2)` proposal mean, e.g. a demonstration's controls.
        scale: proposal standard deviation, a scalar or `(T, 2)`.
        num_samples: K (static).

    Returns:
        `ISEstimate` of the partition function over the live controls (the steps before
        `scene.length`; the proposal does not perturb the padding).
    """
    scale = jnp.broadcast_to(jnp.asarray(scale, mean.dtype), mean.shape)
    live = live_controls(scene).reshape(mean.shape)
    eps = jax.random.normal(key, (num_samples,) + mean.shape, mean.dtype) * live
    # `where`, not products: a zero or infinite sd on the padding must not make NaNs.
    samples = mean[None] + jnp.where(live > 0, scale * eps, 0.0)
    log_q = (-0.5 * jnp.sum(eps**2, axis=(1, 2)) - jnp.sum(jnp.where(live > 0, jnp.log(scale),
                                                                       0.0))
             - 0.5 * jnp.sum(live) * math.log(2 * math.pi))
    phi = jax.vmap(lambda u: trajectory_features(model, scene, u))(samples)
    return importance_estimate(phi @ weights - log_q)


def importance_estimate(log_weights: jax.Array) -> ISEstimate:
    """`ISEstimate` from the log importance weights `(K,)` `log a_k = r(u_k) - log q(u_k)`."""
    k = log_weights.shape[0]
    log_sum = jax.scipy.special.logsumexp(log_weights)
    log_z = log_sum - math.log(k)
    normalised = jnp.exp(log_weights - log_sum)  # sum to 1
    ess = 1.0 / jnp.sum(normalised**2)
    # Var(a) / (K mean(a)^2) = (K sum(w^2) - 1) / K with w the normalised weights.
    variance = (k * jnp.sum(normalised**2) - 1.0) / k
    return ISEstimate(log_z, variance, ess, log_weights)


def trajectory_bayes(expansion: Expansion, mask: jax.Array, *, prior_mean: float = 0.0,
                     prior_scale: float = 10.0) -> None:
    """NumPyro program of Bayesian trajectory IRL: `w ~ N(prior_mean, prior_scale^2 I)` and
    one factor per demonstration, its Laplace log-likelihood (approximate, exact in the
    linear-quadratic case; `-inf` outside the weights where `-H` is positive definite, which
    the posterior therefore excludes).

    Args:
        expansion: `Expansion` batch, leading axis N.
        mask: `(N,)` 1 for a demonstration, 0 for padding (its factor is exactly 0).
        prior_mean, prior_scale: the Gaussian prior on each weight.
    """
    import numpyro
    import numpyro.distributions as dist

    d = expansion.features.shape[-1]
    weights = numpyro.sample("weights", dist.Normal(jnp.full(d, prior_mean), prior_scale)
                             .to_event(1))
    ll = jax.vmap(laplace_log_likelihood, in_axes=(None, 0))(weights, expansion)
    numpyro.factor("demonstrations", jnp.sum(jnp.where(mask > 0, ll, 0.0)))
