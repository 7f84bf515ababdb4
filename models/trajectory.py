"""Continuous trajectories: known dynamics driven by control sequences, and reward features.

A trajectory is a control sequence `u (T, 2)` rolled out through known, differentiable
dynamics from a scene's start state; its reward is linear in trajectory features,
`R(u) = w . Phi(u)`, and the MaxEnt demonstrator draws `p(u) ∝ exp(w . Phi(u))`
(`models.trajectory_likelihood` approximates the partition function).

Dynamics (`TrajectoryModel.dynamics`):
- `"unicycle"`: state `(x, y, heading, speed)`, control `(acceleration, turn rate)`;
  `x += dt v cos(h)`, `y += dt v sin(h)`, `h += dt omega`, `v += dt a`.
- `"double_integrator"`: state `(x, y, vx, vy)`, control `(ax, ay)`; linear, so with the
  quadratic features (`goal`, `effort*`) `w . Phi` is a quadratic in `u` and the MaxEnt
  distribution is exactly Gaussian (the linear-quadratic case).

Features (each a negated cost, so positive weights mean the demonstrator dislikes the cost;
the time sums are scaled by `dt`, i.e. they are integrals over the 5 s of a 50-step scene):
- `goal`: `-dt sum_t |p_t - g|^2`, squared distance of the ego position to its goal;
- `effort`: `-dt sum_t |u_t|^2`; `effort_velocity`: only `u_t[0]` (acceleration, the
  velocity control); `effort_heading`: only `u_t[1]` (turn rate, the heading control);
- `proximity`: `-dt sum_t sum_a exp(-|p_t - q_{a,t}|^2 / (2 r^2))`, a smooth penalty on the
  distance to the other agents now;
- `predicted_proximity`: the same on the positions predicted one step ahead at constant
  velocity, `p_t + dt v_t` for the ego and `q_{a,t} + (q_{a,t} - q_{a,t-1})` for agent a.
All are smooth (infinitely differentiable) in the controls.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _validation as v
from .errors import InputError

__all__ = ["FEATURES", "DYNAMICS", "Scene", "TrajectoryModel", "rollout", "positions",
           "trajectory_features", "live_steps", "live_controls", "check_scenes",
           "check_controls"]

#: The trajectory features a `TrajectoryModel` may name, in the study's order.
FEATURES = ("goal", "effort", "effort_velocity", "effort_heading", "proximity",
            "predicted_proximity")
#: The dynamics a `TrajectoryModel` may name.
DYNAMICS = ("unicycle", "double_integrator")
#: the range of `dt` (s) and `radius` (m) a `TrajectoryModel` accepts
MIN_SCALE, MAX_SCALE = 1e-6, 1e6
STATE_DIM = 4
CONTROL_DIM = 2


class Scene(NamedTuple):
    """One scene (or a batch, with a leading axis N on every field).

    Attributes:
        start: `(4,)` the ego's initial state (see the module docstring for its layout).
        goal: `(2,)` the ego's goal position.
        others: `(M, T + 1, 2)` positions of the M other agents at steps 0..T (known).
        others_mask: `(M,)` float, 1 for an agent and 0 for padding (batches with fewer
            agents pad to M; padding agents add nothing to any feature).
        length: `()` int in `[1, T]`, the steps this scene's trajectory has, or None (the
            default) for all T. A batch of trajectories of different lengths pads them to the
            longest, T: the controls of steps `t >= length` (and the other agents' positions
            after step `length`) change no feature, and the likelihoods of
            `models.trajectory_likelihood` integrate over the `2 length` live controls only,
            so a padded scene has exactly the features and likelihood of its truncation.
    """

    start: jax.Array
    goal: jax.Array
    others: jax.Array
    others_mask: jax.Array
    length: jax.Array | None = None

    @property
    def horizon(self) -> int:
        """T, the number of controls of a trajectory in this scene (the padded length)."""
        return int(self.others.shape[-2]) - 1


def live_steps(scene: Scene) -> jax.Array:
    """`(T,)` float, 1 for the steps `t < scene.length` (all of them when `length` is None)
    and 0 for padding; one scene, no batch axis.

    Raises:
        InputError: a concrete `length` that is not a whole number in `[1, T]` (traced
            lengths are the callers' to check: `check_scenes` does it for every fit).
    """
    t = scene.horizon
    if scene.length is None:
        return jnp.ones(t, scene.start.dtype)
    if v.is_concrete(scene.length):
        _check_length("length", np.asarray(scene.length), np.shape(scene.length), t)
    return (jnp.arange(t) < scene.length).astype(scene.start.dtype)


def live_controls(scene: Scene) -> jax.Array:
    """`(T * 2,)` float, 1 for the flattened controls of live steps (`live_steps`), 0 for
    padding: the coordinates the likelihood integrates over."""
    return jnp.repeat(live_steps(scene), CONTROL_DIM)


@dataclasses.dataclass(frozen=True)
class TrajectoryModel:
    """What a trajectory reward is made of (hashable: static under `jit`).

    Attributes:
        features: names from `FEATURES`, in the order of the weight vector.
        dynamics: `"unicycle"` or `"double_integrator"`.
        dt: seconds per step, in [1e-6, 1e6].
        radius: length scale r (m) of the proximity features, in [1e-6, 1e6].

    Raises:
        InputError: an unknown or repeated feature, an unknown dynamics, or `dt` / `radius`
            not a number in [1e-6, 1e6].
    """

    features: tuple[str, ...] = ("goal", "effort", "proximity", "predicted_proximity")
    dynamics: str = "unicycle"
    dt: float = 0.1
    radius: float = 1.0

    def __post_init__(self):
        names = self.features
        if isinstance(names, str) or not isinstance(names, tuple | list):
            raise InputError(f"features must be a tuple of names from {FEATURES}, got "
                             f"{names!r}")
        if not names:
            raise InputError(f"features must name at least one of {FEATURES}")
        unknown = [n for n in names if n not in FEATURES]
        if unknown:
            raise InputError(f"unknown trajectory feature {unknown[0]!r}; choose from "
                             f"{FEATURES}")
        if len(set(names)) != len(names):
            raise InputError(f"features name a feature twice: {tuple(names)}")
        object.__setattr__(self, "features", tuple(names))
        if self.dynamics not in DYNAMICS:
            raise InputError(f"dynamics must be one of {DYNAMICS}, got {self.dynamics!r}")
        # The features use dt^2 and 1 / radius^2 in float32: outside [1e-6, 1e6] these leave
        # its range (or its resolution) before any data is seen; other units belong there.
        object.__setattr__(self, "dt", v.real_scalar(
            "dt", self.dt, low=MIN_SCALE, high=MAX_SCALE, open_interval=False,
            expected=f"be a positive number of seconds in [{MIN_SCALE:g}, {MAX_SCALE:g}] (the "
                     "features use dt^2 in float32)"))
        object.__setattr__(self, "radius", v.real_scalar(
            "radius", self.radius, low=MIN_SCALE, high=MAX_SCALE, open_interval=False,
            expected=f"be a positive length in [{MIN_SCALE:g}, {MAX_SCALE:g}] (the proximity "
                     "features use 1 / radius^2 in float32)"))

    @property
    def num_features(self) -> int:
        return len(self.features)


def _step(model: TrajectoryModel, state: jax.Array, control: jax.Array) -> jax.Array:
    dt = model.dt
    if model.dynamics == "unicycle":
        x, y, heading, speed = state
        accel, turn = control
        return jnp.stack([x + dt * speed * jnp.cos(heading), y + dt * speed * jnp.sin(heading),
                          heading + dt * turn, speed + dt * accel])
    pos, vel = state[:2], state[2:]
    return jnp.concatenate([pos + dt * vel + 0.5 * dt**2 * control, vel + dt * control])


def rollout(model: TrajectoryModel, start: jax.Array, controls: jax.Array) -> jax.Array:
    """The states reached by a control sequence.

    Args:
        model: the dynamics.
        start: `(4,)` initial state.
        controls: `(T, 2)` controls.

    Returns:
        `(T + 1, 4)` states, `start` first.
    """

    def body(state, control):
        nxt = _step(model, state, control)
        return nxt, nxt

    _, states = jax.lax.scan(body, start, controls)
    return jnp.concatenate([start[None], states])


def positions(model: TrajectoryModel, states: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`(positions (..., 2), velocities (..., 2))` of states `(..., 4)`."""
    if model.dynamics == "unicycle":
        heading, speed = states[..., 2], states[..., 3]
        return states[..., :2], speed[..., None] * jnp.stack([jnp.cos(heading),
                                                               jnp.sin(heading)], -1)
    return states[..., :2], states[..., 2:]


def _proximity(ego: jax.Array, others: jax.Array, mask: jax.Array, radius: float,
               live: jax.Array) -> jax.Array:
    """`sum_t live_t sum_a mask_a exp(-|ego_t - others_{a,t}|^2 / (2 r^2))` for `ego (T, 2)`,
    `others (M, T, 2)`, `live (T,)`."""
    sq = jnp.sum((ego[None] - others) ** 2, axis=-1)
    return jnp.sum(mask[:, None] * live[None] * jnp.exp(-0.5 * sq / radius**2))


def trajectory_features(model: TrajectoryModel, scene: Scene, controls: jax.Array) -> jax.Array:
    """The features `Phi(u)` of one trajectory.

    Args:
        model: features and dynamics.
        scene: one `Scene` (no batch axis).
        controls: `(T, 2)` controls, T = `scene.horizon`.

    Returns:
        `(D,)` features in the order of `model.features` (see the module docstring).
    """
    dt = model.dt
    live = live_steps(scene)  # (T,): padding steps count in no feature
    # Padded controls are zeroed, not only their steps unweighted: the effort features sum the
    # controls themselves (the dynamics are causal, so no live step's state depends on them).
    controls = jnp.where(live[:, None] > 0, controls, 0.0)
    states = rollout(model, scene.start, controls)
    pos, vel = positions(model, states[1:])  # (T, 2) after each control
    others = scene.others[:, 1:]  # (M, T, 2)
    values = {}
    names = model.features
    if "goal" in names:
        values["goal"] = -dt * jnp.sum(live * jnp.sum((pos - scene.goal) ** 2, -1))
    if "effort" in names:
        values["effort"] = -dt * jnp.sum(controls**2)
    if "effort_velocity" in names:
        values["effort_velocity"] = -dt * jnp.sum(controls[:, 0] ** 2)
    if "effort_heading" in names:
        values["effort_heading"] = -dt * jnp.sum(controls[:, 1] ** 2)
    if "proximity" in names:
        values["proximity"] = -dt * _proximity(pos, others, scene.others_mask, model.radius,
                                               live)
    if "predicted_proximity" in names:
        ego_next = pos + dt * vel
        others_next = 2.0 * others - scene.others[:, :-1]
        values["predicted_proximity"] = -dt * _proximity(ego_next, others_next,
                                                         scene.others_mask, model.radius, live)
    return jnp.stack([values[n] for n in names])


def check_scenes(scenes: Scene, *, batched: bool = True, prefix: str = "scenes.",
                 length_name: str | None = None) -> Scene:
    """Validate concrete scenes and return them as float arrays.

    Args:
        scenes: a `Scene`, with a leading axis N on every field when `batched`.
        batched: whether the scenes carry the leading N axis.
        prefix: what messages put before a field's name (`""` names a file's members
            `start`, `goal`, `others`, `others_mask`).
        length_name: what messages call `length` (default: `prefix` + "length").

    Returns:
        The scenes as `jnp` arrays of the default float dtype.

    Raises:
        InputError: a field of the wrong shape, a non-finite value, no scene or no step,
            a mask entry other than 0 or 1, or a `length` that is not a whole number in
            `[1, T]`.
    """
    if not isinstance(scenes, Scene):
        raise InputError(f"scenes must be a bcirl.models.trajectory.Scene, got "
                         f"{type(scenes).__name__}")
    lead = "N, " if batched else ""
    start = v.real_array(f"{prefix}start", scenes.start)
    goal = v.real_array(f"{prefix}goal", scenes.goal)
    others = v.real_array(f"{prefix}others", scenes.others)
    mask = v.real_array(f"{prefix}others_mask", scenes.others_mask)
    b = 1 if batched else 0
    v.check_ndim(f"{prefix}start", start, 1 + b, f"({lead}4)")
    v.check_ndim(f"{prefix}goal", goal, 1 + b, f"({lead}2)")
    v.check_ndim(f"{prefix}others", others, 3 + b, f"({lead}M, T + 1, 2)")
    v.check_ndim(f"{prefix}others_mask", mask, 1 + b, f"({lead}M)")
    n = start.shape[0] if batched else None
    if batched and n == 0:
        raise InputError("scenes is empty: give at least one scene (N >= 1)")
    lead_shape = (n,) if batched else ()
    m, t1 = others.shape[b], others.shape[b + 1]
    expected = {f"{prefix}start": (start, lead_shape + (STATE_DIM,)),
                f"{prefix}goal": (goal, lead_shape + (2,)),
                f"{prefix}others": (others, lead_shape + (m, t1, 2)),
                f"{prefix}others_mask": (mask, lead_shape + (m,))}
    for name, (array, shape) in expected.items():
        if array.shape != shape:
            raise InputError(f"{name} must have shape {shape} (N scenes, M other agents, "
                             f"T + 1 steps), got {array.shape}")
    if t1 < 2:
        raise InputError(f"{prefix}others must hold T + 1 >= 2 steps, got {t1}")
    off = (mask != 0) & (mask != 1)
    if off.any():
        raise InputError(f"{prefix}others_mask must hold 0 or 1, got {mask[off][0]} at index "
                         f"{v.first_index(off)}")
    names = [f"{prefix}{k}" for k in ("start", "goal", "others", "others_mask")]
    fields = [_as_float(k, a) for k, a in zip(names, (start, goal, others, mask), strict=True)]
    length = None
    if scenes.length is not None:
        length = _check_length(length_name or f"{prefix}length", scenes.length, lead_shape,
                               t1 - 1)
    return Scene(*fields, length)


def _check_length(name: str, value, shape: tuple[int, ...], horizon: int) -> jax.Array:
    """Trajectory lengths of `shape`, whole numbers in `[1, horizon]`, as int32."""
    array = v.as_array(name, value)
    v.check_integer_kind(name, array, "whole numbers of steps")
    if array.shape != shape:
        raise InputError(f"{name} must have shape {shape} (one length per scene), got "
                         f"{array.shape}")
    v.check_finite(name, array)
    out = (array < 1) | (array > horizon) | (array != np.floor(array))
    if out.any():
        idx = v.first_index(out)
        raise InputError(f"{name} must hold whole numbers of steps in [1, T] = [1, {horizon}] "
                         f"(the scenes' others hold T + 1 = {horizon + 1} positions), got "
                         f"{v.show(array[idx])} at index {idx}")
    return jax.device_put(array.astype(np.int32))


def _as_float(name: str, array: np.ndarray) -> jax.Array:
    """`array` (finite float64) on the device in the default float dtype, refusing values
    that the cast would turn into infinities (beyond float32's 3.4e38)."""
    dtype = jnp.result_type(float)
    big = np.abs(array) > np.finfo(dtype).max
    if big.any():
        idx = v.first_index(big)
        raise InputError(f"{name} has {array[idx]:.3g} at index {idx}, beyond the {dtype} range "
                         f"({np.finfo(dtype).max:.3g}); rescale the coordinates")
    # `device_put` of NumPy, not `jnp.asarray`, which compiles a small program per new shape.
    return jax.device_put(array.astype(dtype))


def check_controls(name: str, controls, num_scenes: int, horizon: int) -> jax.Array:
    """Validate `(N, T, 2)` control sequences against N scenes of T steps.

    Raises:
        InputError: wrong shape, or a non-finite value (naming its index).
    """
    array = v.real_array(name, controls)
    shape = (num_scenes, horizon, CONTROL_DIM)
    if array.shape != shape:
        raise InputError(f"{name} must have shape (N, T, 2) = {shape} for {num_scenes} "
                         f"scenes of {horizon} steps, got {array.shape}")
    return _as_float(name, array)
