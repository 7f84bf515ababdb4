"""The Laplace log evidence of a soft clustering, the score every EM move and refinement keeps.

Each cluster k is charged an Occam factor `0.5 log det(I + s^2 C_k) - log N(w_k; m, s^2)`,
the Laplace approximation of its marginal likelihood under the Gaussian base measure
`N(m, s^2 I)`, where `C_k` is the curvature of the cluster's responsibility-weighted
log-likelihood at its weights `w_k`. Two curvatures (`EMConfig.occam`; `"fisher"` is the
default, kept by held-out seeds in `benchmarks/heldout_occam.py`):

- `"fisher"`: the empirical Fisher `sum_n r_nk g_nk g_nk^T` (per-demonstration gradients
  `g_nk`). Cheap to update when one cluster changes, but it is not the curvature: a cluster
  whose demonstrations all agree has small gradients there and so a small Occam factor,
  however many parameters it spends. On block-world seeds it left a fourth cluster split off
  one behaviour where the exact curvature preferred the three (`benchmarks/occam_probe.py`).
- `"hessian"`: the exact `-d^2/dw^2 sum_n r_nk log p(demo_n | w_k)` (`jax.hessian`, D
  forward-over-reverse passes per cluster, about three times a Fisher's D forward passes).
  A merge or split-and-merge test computes it for every active cluster of the current
  clustering (at its responsibilities), and each candidate recomputes it only for the
  clusters it refits, at the responsibilities of that refit, keeping the others'; the final
  polish takes it at the responsibilities of its refit. The soft-Bellman
  log-likelihood is concave in the reward weights (it is the dual of the maximum causal
  entropy problem), so this is positive semi-definite; eigenvalues rounded below zero are
  clamped. (The Fisher is instead taken at the E-step's responsibilities after the move;
  it is cheap to recompute for every cluster from stored per-demonstration gradients.)

Shapes: K cluster slots with an `active (K,)` mask, N (padded) demonstrations with a
`demo_mask (N,)` (padded rows weigh nothing), D features.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import gammaln

from bcirl.models import log_likelihood
from bcirl.models._validation import one_of
from bcirl.models.mixture import log_gaussian_prior, mixture_log_likelihood

__all__ = ["OCCAM_CURVATURES", "check_occam", "demo_log_likelihood", "total_log_likelihood",
           "log_mixing", "demo_gradients", "fisher_curvature", "cluster_hessian",
           "hessian_curvature", "occam_curvature", "occam_log_det", "log_evidence"]

OCCAM_CURVATURES = ("fisher", "hessian")


def check_occam(occam) -> str:
    """`occam` (one of `OCCAM_CURVATURES`), or `InputError`. `fit_em`, `refine_partition`
    and `partition_evidence` check it first; `occam_curvature` again at trace time, for an
    `EMConfig` built by hand."""
    return one_of("occam", occam, OCCAM_CURVATURES)


def demo_log_likelihood(problem, temperature, lapse):
    """`w (D,) -> (N,)`: every demonstration's log-likelihood under the reward `features . w`
    (0 for padding, whose length is 0); `lapse` as in `log_likelihood` (required here, so
    that no part of a fit can fall back to a lapse-free likelihood by omission)."""
    return lambda w: log_likelihood(problem.mdp, problem.features.reward(w), problem.demos,
                                    temperature=temperature, lapse=lapse)


def total_log_likelihood(mask, log_mix, loglik) -> jax.Array:
    """`sum_n mask_n log sum_k pi_k p_nk`, the marginal log-likelihood of the real rows."""
    return jnp.sum(mask * mixture_log_likelihood(log_mix, loglik))


def log_mixing(mass: jax.Array, active: jax.Array) -> jax.Array:
    m = jnp.where(active, mass, 0.0)
    return jnp.where(active, jnp.log(jnp.maximum(m, 1e-30) / jnp.maximum(m.sum(), 1e-30)),
                     -jnp.inf)


def demo_gradients(problem, weights, temperature, lapse, active=None) -> jax.Array:
    """`(K, N, D)`: gradient of each demonstration's log-likelihood at each cluster's weights.

    With `active (K,)` only the active slots are computed (the others are zero), one slot
    after another with a real branch: a fit uses a few of its K slots, and the D forward-mode
    passes per slot are the bulk of a merge test (5 of 10 slots active on the 8x8 block world:
    2.2 ms instead of 7.4 ms). Under `vmap` (batched restarts) the branch becomes a select and
    every slot is computed, sequentially.
    """
    jacobian = jax.jacfwd(demo_log_likelihood(problem, temperature, lapse))
    if active is None:
        return jax.vmap(jacobian)(weights)
    shape = (problem.demo_mask.shape[0], weights.shape[1])

    def one(args):
        w, on = args
        return jax.lax.cond(on, jacobian, lambda w: jnp.zeros(shape, w.dtype), w)

    return jax.lax.map(one, (weights, active))


def fisher_curvature(resp, grads) -> jax.Array:
    """`(K, D, D)` empirical Fisher `sum_n r_nk g_nk g_nk^T` from `resp (N, K)` and
    `grads (K, N, D)`."""
    return jnp.einsum("nk,knd,kne->kde", resp, grads, grads)


def cluster_hessian(problem, w, r, temperature, lapse) -> jax.Array:
    """`(D, D)`: `-d^2/dw^2 sum_n r_n log p(demo_n | w)` at `w (D,)`, `r (N,)`."""
    ll_of = demo_log_likelihood(problem, temperature, lapse)
    return -jax.hessian(lambda v: jnp.sum(r * ll_of(v)))(w)


def hessian_curvature(problem, weights, resp, active, temperature, lapse) -> jax.Array:
    """`(K, D, D)`: `cluster_hessian` at each active `w_k` under `resp[:, k]` (zero for
    inactive slots; a real branch per slot, as in `demo_gradients`)."""
    d = weights.shape[1]

    def one(args):
        w, r, on = args
        return jax.lax.cond(on, lambda w: cluster_hessian(problem, w, r, temperature, lapse),
                            lambda w: jnp.zeros((d, d), w.dtype), w)

    return jax.lax.map(one, (weights, resp.T, active))


def occam_curvature(problem, config, weights, resp, active, grads=None) -> jax.Array:
    """`(K, D, D)` the curvature `config.occam` names, at `weights (K, D)` under
    `resp (N, K)`; `grads (K, N, D)` (from `demo_gradients`) is what `"fisher"` reads and
    `"hessian"` ignores."""
    if check_occam(config.occam) == "hessian":
        return hessian_curvature(problem, weights, resp, active, config.temperature,
                                 config.lapse)
    return fisher_curvature(resp, grads)


def occam_log_det(curvature, scale_sq, exact: bool) -> jax.Array:
    """`(K,)` `log det(I + s^2 C_k)`."""
    if exact:
        # Symmetric PSD up to rounding: eigenvalues, clamped at zero, so that rounding cannot
        # flip the determinant's sign.
        sym = 0.5 * (curvature + jnp.swapaxes(curvature, -1, -2))
        return jnp.sum(jnp.log1p(scale_sq * jnp.maximum(jnp.linalg.eigvalsh(sym), 0.0)), -1)
    eye = jnp.eye(curvature.shape[-1], dtype=curvature.dtype)
    return jnp.linalg.slogdet(eye + scale_sq * curvature)[1]


def log_evidence(weights, mass, active, loglik, curvature, config, mask):
    """Laplace-approximated log evidence of a soft clustering (the merge-test score).

    Args:
        weights: `(K, D)`; mass, active: `(K,)`; loglik: `(N, K)`.
        curvature: `(K, D, D)` each cluster's curvature (`occam_curvature`).
        config: supplies alpha, the base measure and `occam` (which curvature it is).
        mask: `(N,)`, 1 for a demonstration, 0 for padding.

    Returns:
        `(score, log_likelihood)`: `sum_nk r_nk log(p_nk / r_nk) + log Ewens(mass; alpha) -
        sum_k Occam_k` (up to a constant), and the marginal log-likelihood
        `sum_n log sum_k pi_k p_nk` with `pi = mass / N`.
    """
    log_mix = log_mixing(mass, active)
    ll = total_log_likelihood(mask, log_mix, loglik)
    # Collapsed over the mixing proportions: replace the plug-in `sum_k m_k log pi_k` inside
    # `ll` by the Ewens log-probability `sum_k (log alpha + log Gamma(m_k))` (soft counts,
    # clamped at one so that a nearly empty cluster earns nothing).
    plug_in = jnp.sum(jnp.where(active, mass * log_mix, 0.0))
    ewens = jnp.sum(jnp.where(active, jnp.log(config.alpha) + gammaln(jnp.maximum(mass, 1.0)),
                              0.0))
    logdet = occam_log_det(curvature, config.prior_scale**2, config.occam == "hessian")
    occam = 0.5 * logdet - log_gaussian_prior(weights, config.prior_mean, config.prior_scale)
    return ll - plug_in + ewens - jnp.sum(jnp.where(active, occam, 0.0)), ll
