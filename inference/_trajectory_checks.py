"""Checks shared by the continuous-trajectory fits (`trajectory_maxent`, `relent`) and the
command line's `"trajectory"` method: what makes a fit's answer meaningless although the
optimiser stopped on its tolerance (internal)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import InputError

__all__ = ["MAX_WEIGHT", "PROPOSAL_FLOOR", "diverged", "check_proposal_scale",
           "check_samples_move", "check_laplace_informative", "check_samples_informative",
           "check_expansion"]

#: weights beyond this are a fit that ran off: the features are O(1-100), so the reward would
#: be a hard maximum, far outside any demonstrator's temperature of 1
MAX_WEIGHT = 1e6


def _growing(weight_history, window: int = 5, growth: float = 1.5,
             floor: float = 100.0) -> bool:
    """Whether the weights were still growing geometrically when the fit stopped: the norm
    rose by more than `growth` over the last `window` steps and exceeds `floor`. Where the
    likelihood has its supremum at infinity the gradient shrinks like 1 / |w|, so the
    optimiser's gradient (or relative-change) tolerance reports convergence part of the way
    there (a heuristic test)."""
    history = np.asarray(weight_history, float)
    if history.ndim != 2 or len(history) <= window:
        return False
    end, before = np.linalg.norm(history[-1]), np.linalg.norm(history[-1 - window])
    return bool(end > floor and end > growth * before)


def diverged(weights, weight_history) -> bool:
    """Whether a fit ran off towards infinity: a weight beyond `MAX_WEIGHT`, or the weight
    norm still growing geometrically (over 1.5x in the last 5 steps, above 100)."""
    largest = float(np.max(np.abs(np.asarray(weights, float))))
    return not largest <= MAX_WEIGHT or _growing(weight_history)


#: the smallest proposal sd, relative to the demonstrations' control scale (their RMS in the
#: larger channel), that the importance-sampled partition function accepts
PROPOSAL_FLOOR = 1e-2


def check_proposal_scale(name: str, scale: float, controls, live=None) -> None:
    """Refuse a proposal sd negligible against the demonstrations' controls.

    The demonstrations are draws from the MaxEnt distribution, so their controls' size is
    the scale its mass lives on. Perturbations far smaller than that never leave the
    demonstration: the samples' rewards are all the demonstration's, the importance estimate
    of Z is the proposal's own normaliser (`log Z` falls by `2 T log 10` per tenfold smaller
    sd, so the log-likelihood rises by `N 2 T log 10` whatever the weights: +1105 nats per
    decade on 12 scenes of 20 steps) and the gradient carries no information. The effective
    sample size does not show it: there the weights vary only through the proposal density
    `exp(|eps|^2 / 2)`, as unevenly in 40 dimensions as for a useful proposal (median ESS 2.5
    of 1000 at every sd from 1 down to 1e-30 on that data).

    `controls (N, T, 2)`; `live (N, T)` (optional) marks the steps before each scene's length,
    the only ones counted.

    Raises:
        InputError: `scale < PROPOSAL_FLOOR * RMS` (RMS of the controls, larger channel).
    """
    controls = np.asarray(controls, float)
    c = controls.reshape(-1, controls.shape[-1])
    steps = (np.ones(controls.shape[:-1]) if live is None else np.asarray(live, float))
    steps = steps.reshape(-1)
    size = float(np.max(np.sqrt(steps @ c**2 / max(steps.sum(), 1.0))))
    if scale < PROPOSAL_FLOOR * size:
        raise InputError(
            f"{name} {scale:g} is negligible against the demonstrations' controls (RMS "
            f"{size:.3g} in the larger channel): perturbations that small never leave the "
            f"demonstration, so the importance estimate of the partition function is the "
            f"proposal's own normaliser and the fit means nothing (its effective sample size "
            f"does not show it); use a sd of at least {PROPOSAL_FLOOR * size:.3g} "
            f"({PROPOSAL_FLOOR:.0%} of that RMS), about the controls' size, or the Laplace "
            f"partition")


def check_samples_move(name: str, scale: float, sample_features, demo_features) -> None:
    """Refuse samples whose features are all exactly the demonstrations' (perturbations lost
    to float32 rounding, e.g. sd 1e-30 around zero controls): the dual is then constant in
    the weights, and the start would be reported as the answer.

    Raises:
        InputError: every sampled feature equals its demonstration's.
    """
    if np.array_equal(np.asarray(sample_features),
                      np.broadcast_to(np.asarray(demo_features)[:, None],
                                      np.shape(sample_features))):
        raise InputError(
            f"the perturbations of {name} {scale:g} change no feature of any demonstration "
            f"(lost to float32 rounding), so the importance-sampled likelihood does not depend "
            f"on the weights; use a sd about the size of the controls")


def _refuse_uninformative(names, still, where: str) -> None:
    if still.any():
        dead = [n for n, x in zip(names, still, strict=True) if x]
        raise InputError(
            f"the feature(s) {dead} do not vary with the controls {where}, so the likelihood "
            f"does not depend on their weights and the fit would report its start as learned "
            f"(e.g. proximity with no other agent anywhere near); drop them from the model's "
            f"features (feature_names)")


@jax.jit
def _laplace_varies(jacobian, hessians):
    return jnp.any(jacobian != 0, axis=(0, 2)) | jnp.any(hessians != 0, axis=(0, 2, 3))


def check_laplace_informative(names, expansion) -> None:
    """Refuse features whose gradient and curvature are exactly zero at every demonstration:
    the Laplace likelihood reads a feature only through them (its value cancels against the
    partition function's), so their weights are not identified at all.

    Raises:
        InputError: naming those features.
    """
    still = ~np.asarray(_laplace_varies(expansion.jacobian, expansion.hessians))
    _refuse_uninformative(names, still, "at any demonstration (zero gradient and curvature)")


def check_samples_informative(names, sample_features, demo_features) -> None:
    """Refuse features equal to their demonstration's in every sample of every scene: they
    cancel from the importance-sampled likelihood, so their weights are not identified.

    Raises:
        InputError: naming those features.
    """
    same = np.asarray(sample_features) == np.asarray(demo_features)[:, None]
    _refuse_uninformative(names, same.all(axis=(0, 1)),
                          "in any of the sampled perturbations")


@jax.jit
def _expansion_summary(features, jacobian, hessians):
    finite = (jnp.all(jnp.isfinite(features), axis=1) & jnp.all(jnp.isfinite(jacobian),
                                                                 axis=(1, 2))
              & jnp.all(jnp.isfinite(hessians), axis=(1, 2, 3)))
    return finite, features


def check_expansion(model, scenes, controls, expansion, n: int) -> None:
    """Refuse data whose features leave float32's useful range at some demonstration: a
    feature, gradient or curvature that overflows (which the Laplace fit would report as
    "improper", and the importance fit as NaN weights), or a feature beyond
    `MAX_FEATURE_MAGNITUDE` (1e6; there the float32 reward is known only to about 0.1 nat and
    the fit stops where it starts). The cause is a scale: `dt`, `radius`, the scenes'
    coordinates or the controls, all named with their sizes.

    Raises:
        InputError: naming the demonstration, the feature and the scales.
    """
    from bcirl.models._validation import MAX_FEATURE_MAGNITUDE

    finite, phi = (np.asarray(x)[:n] for x in _expansion_summary(
        expansion.features, expansion.jacobian, expansion.hessians))
    big = ~np.isfinite(phi) | (np.abs(np.nan_to_num(phi, nan=np.inf)) > MAX_FEATURE_MAGNITUDE)
    bad = ~finite | big.any(axis=1)
    if not bad.any():
        return
    i = int(np.argmax(bad))
    if big[i].any():
        j = int(np.argmax(big[i]))
        what = (f"its feature {model.features[j]!r} is {phi[i, j]:.3g} (beyond "
                f"{MAX_FEATURE_MAGNITUDE:.0e}, the float32 likelihood knows the reward only "
                f"to about 0.1 nat)" if np.isfinite(phi[i, j]) else
                f"its feature {model.features[j]!r} overflows float32 ({phi[i, j]})")
    else:
        what = "the gradient or curvature of its features overflows float32"
    coords = max(float(np.max(np.abs(np.asarray(x)[:n]))) for x in
                 (scenes.start, scenes.goal, scenes.others))
    raise InputError(
        f"demonstration {i}: {what}; the scales are dt {model.dt:g} s, radius "
        f"{model.radius:g} m, coordinates up to {coords:.3g}, controls up to "
        f"{float(np.max(np.abs(np.asarray(controls)[:n]))):.3g}: rescale the one that is "
        f"out of proportion (e.g. kilometres for metres, or a shorter dt)")
