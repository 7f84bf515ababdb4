"""Crossing scenes: an ego agent drives to its goal while 1-3 other agents cross its path.

Pure JAX and `vmap`pable over scenes. The ego starts at `(-L, 0)` heading east at the speed
that reaches its goal `(L, 0)` in the scene's duration; each other agent moves at constant
velocity on a straight line that crosses the ego's path at a random point and time, so its
trajectory is known in advance (`Scene.others`). Default: 50 steps of 0.1 s, unicycle ego.

The demonstrator is soft-optimal for a known weight vector: `demonstrate` finds the locally
optimal controls of `w . Phi` by damped Newton ascent and draws one control sequence from the
Laplace approximation `N(u*, (-H)^-1)` of the MaxEnt distribution `p(u) ∝ exp(w . Phi(u))`
(exact for linear dynamics and quadratic features; near the mode otherwise).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models import InputError
from bcirl.models import _validation as v
from bcirl.models.trajectory import Scene, TrajectoryModel, check_scenes
from bcirl.models.trajectory_likelihood import SCENES_AXIS, sample_laplace

__all__ = ["CrossingTask", "crossing_scene", "crossing_scenes", "demonstrate", "crossing_task",
           "chunk_size", "CHUNK_BYTES", "TRUE_WEIGHTS"]

#: The weights of the default crossing demonstrator, for the default model's features
#: (goal, effort, proximity, predicted_proximity).
TRUE_WEIGHTS = (1.0, 2.0, 6.0, 6.0)


class CrossingTask(NamedTuple):
    """Scenes and demonstrations drawn from a known reward.

    Attributes:
        model: the `TrajectoryModel` (features, dynamics, dt).
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` demonstrated controls.
        weights: `(D,)` the demonstrator's weights.
    """

    model: TrajectoryModel
    scenes: Scene
    controls: jax.Array
    weights: jax.Array


def crossing_scene(key: jax.Array, *, num_agents: int = 2, max_agents: int | None = None,
                   horizon: int = 50, dt: float = 0.1, half_width: float = 5.0,
                   dynamics: str = "unicycle") -> Scene:
    """One random crossing scene (pure; `vmap` over keys with `crossing_scenes`).

    Args:
        key: PRNG key.
        num_agents: agents in the scene, the ego included (2-4; static).
        max_agents: pad the other agents to `max_agents - 1` (masked), so scenes of different
            sizes stack; default `num_agents`.
        horizon: T steps (static).
        dt: seconds per step.
        half_width: L, the ego goes from `(-L, 0)` to `(L, 0)`.
        dynamics: `"unicycle"` (start state `(x, y, heading, speed)`) or
            `"double_integrator"` (`(x, y, vx, vy)`).

    Returns:
        `Scene` with `others (M, T + 1, 2)`, `M = max_agents - 1`.
    """
    others_count = num_agents - 1
    m = (max_agents or num_agents) - 1
    duration = horizon * dt
    k_point, k_time, k_speed, k_angle, k_side = jax.random.split(key, 5)
    cross_x = jax.random.uniform(k_point, (m,), minval=-0.4, maxval=0.4) * half_width
    cross_t = jax.random.uniform(k_time, (m,), minval=0.3, maxval=0.6) * duration
    speed = jax.random.uniform(k_speed, (m,), minval=0.6, maxval=1.2) * half_width / duration * 2
    angle = jax.random.uniform(k_angle, (m,), minval=math.pi / 3, maxval=2 * math.pi / 3)
    side = jnp.where(jax.random.bernoulli(k_side, 0.5, (m,)), 1.0, -1.0)
    direction = side[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)  # (M, 2)
    times = jnp.arange(horizon + 1) * dt
    crossing = jnp.stack([cross_x, jnp.zeros(m)], -1)
    others = (crossing[:, None] + (speed[:, None, None] * direction[:, None])
              * (times[None, :, None] - cross_t[:, None, None]))
    mask = (jnp.arange(m) < others_count).astype(others.dtype)
    # Padding agents sit far away (and are masked out anyway).
    others = jnp.where(mask[:, None, None] > 0, others, 1e3)
    cruise = 2 * half_width / duration
    if dynamics == "unicycle":
        start = jnp.array([-half_width, 0.0, 0.0, cruise])
    else:
        start = jnp.array([-half_width, 0.0, cruise, 0.0])
    return Scene(start, jnp.array([half_width, 0.0]), others, mask)


@functools.partial(jax.jit, static_argnames=("num_scenes", "num_agents", "max_agents",
                                             "horizon", "dt", "half_width", "dynamics"))
def _scenes(key, *, num_scenes, num_agents, max_agents, horizon, dt, half_width, dynamics):
    keys = jax.random.split(key, num_scenes)
    return jax.vmap(functools.partial(crossing_scene, num_agents=num_agents,
                                      max_agents=max_agents, horizon=horizon, dt=dt,
                                      half_width=half_width, dynamics=dynamics))(keys)


def crossing_scenes(key: jax.Array, num_scenes: int, *, num_agents: int = 2,
                    max_agents: int | None = None, horizon: int = 50, dt: float = 0.1,
                    half_width: float = 5.0, dynamics: str = "unicycle") -> Scene:
    """N random crossing scenes (a `Scene` batch, leading axis N); arguments as
    `crossing_scene`.

    Raises:
        InputError: `num_scenes < 1`, `num_agents` outside [2, 4], `max_agents` below
            `num_agents` or above 4, `horizon < 2`, or a non-positive `dt` / `half_width`.
    """
    num_scenes = v.integer_in("num_scenes", num_scenes, 1)
    num_agents = v.integer_in("num_agents", num_agents, 2, 4)
    max_agents = num_agents if max_agents is None else v.integer_in("max_agents", max_agents,
                                                                    num_agents, 4)
    horizon = v.integer_in("horizon", horizon, 2, 10_000)
    dt = v.real_scalar("dt", dt, low=0.0, expected="be a positive number of seconds")
    half_width = v.real_scalar("half_width", half_width, low=0.0,
                               expected="be a positive length")
    TrajectoryModel(dynamics=dynamics)  # names a bad dynamics
    return _scenes(key, num_scenes=num_scenes, num_agents=num_agents, max_agents=max_agents,
                   horizon=horizon, dt=dt, half_width=half_width, dynamics=dynamics)


#: XLA scratch memory of demonstrating one scene is about this many bytes times T^2: the
#: Newton search holds (2T, 2T) Hessians and their eigendecompositions (measured with
#: `memory_analysis()`: 22.7 MiB at T = 200, 0.55 GiB at T = 1000; 22 GiB for 1000 scenes at
#: T = 200 in one program)
_BYTES_PER_SQUARED_STEP = 640
#: `demonstrate` maps scenes in chunks whose scratch memory stays about under this
CHUNK_BYTES = 1 << 30


def chunk_size(horizon: int) -> int:
    """Scenes per `demonstrate` chunk at T = `horizon` (at least 1; 41 at T = 200)."""
    return max(1, CHUNK_BYTES // (_BYTES_PER_SQUARED_STEP * int(horizon) ** 2))


@functools.partial(jax.jit, static_argnames=("model", "iterations"))
def _demonstrate(keys, scenes, weights, *, model, iterations):
    t = scenes.others.shape[-2] - 1
    init = jnp.zeros((t, 2), weights.dtype)

    def one(k, scene):
        return sample_laplace(k, model, scene, weights, init, 1, iterations=iterations)[0]

    return jax.vmap(one, axis_name=SCENES_AXIS)(keys, scenes)


def check_weights(weights, model: TrajectoryModel) -> jax.Array:
    """`(D,)` finite weights for `model`, as a float array.

    Raises:
        InputError: wrong shape or a non-finite value.
    """
    w = v.real_array("weights", weights)
    if w.shape != (model.num_features,):
        raise InputError(f"weights must have shape ({model.num_features},), one per feature "
                         f"{model.features}, got {w.shape}")
    return jnp.asarray(w, jnp.result_type(float))


def demonstrate(key: jax.Array, model: TrajectoryModel, scenes: Scene, weights, *,
                iterations: int = 30, chunk: int | None = None) -> jax.Array:
    """One soft-optimal demonstration per scene: a draw from the Laplace approximation of
    `p(u) ∝ exp(w . Phi(u))` around the locally optimal controls (approximate unless the
    reward is quadratic in the controls).

    Args:
        key: PRNG key.
        model: features and dynamics.
        scenes: `Scene` batch, leading axis N.
        weights: `(D,)` the demonstrator's weights.
        iterations: Newton steps of the search for the optimal controls.
        chunk: scenes demonstrated side by side (`vmap`); default `chunk_size(T)`, which keeps
            the scratch memory near 1 GiB (all N at once took 22 GiB at N = 1000, T = 200).
            Scene i always uses the i-th key of `split(key, N)`, so the data do not depend
            on the chunking.

    Returns:
        `(N, T, 2)` controls.

    Raises:
        InputError: bad scenes or weights, or weights whose reward has no finite normaliser
            at the optimum of some scene (`-H` not positive definite).
    """
    scenes = check_scenes(scenes)
    w = check_weights(weights, model)
    iterations = v.integer_in("iterations", iterations, 1)
    n = int(scenes.start.shape[0])
    size = min(n, chunk_size(scenes.horizon) if chunk is None else
               v.integer_in("chunk", chunk, 1))
    keys = jax.random.split(key, n)
    parts = []
    for lo in range(0, n, size):  # chunks bound the memory; one program serves them all
        # the last chunk repeats the final scene up to the chunk's size (same shapes)
        idx = np.minimum(np.arange(lo, lo + size), n - 1)
        part = _demonstrate(keys[idx], jax.tree.map(lambda x, i=idx: x[i], scenes), w,
                            model=model, iterations=iterations)
        parts.append(np.asarray(part)[:n - lo])
    controls = jax.device_put(np.concatenate(parts))
    bad = ~np.isfinite(np.asarray(controls)).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"the reward with weights {np.asarray(w).tolist()} has no finite "
                         f"normaliser at the optimum of scene {int(np.argmax(bad))} (its "
                         f"Hessian in the controls is not negative definite); give the "
                         f"effort feature a positive weight")
    return controls


def crossing_task(key: jax.Array, num_scenes: int, *, weights=TRUE_WEIGHTS,
                  model: TrajectoryModel | None = None, num_agents: int = 2,
                  max_agents: int | None = None, horizon: int = 50,
                  half_width: float = 5.0, lengths=None) -> CrossingTask:
    """Random crossing scenes and one demonstration per scene from `weights`.

    Args:
        key: PRNG key (split into the scenes' and the demonstrations').
        num_scenes: N.
        weights: `(D,)` demonstrator weights (default `TRUE_WEIGHTS` for the default model).
        model: default `TrajectoryModel()` (the study's four features, unicycle, 0.1 s).
        num_agents, max_agents, horizon, half_width: as `crossing_scene`.
        lengths: optional `(N,)` whole numbers in `[1, horizon]`, the steps of each scene's
            trajectory (`Scene.length`): the scenes are those of the full-length task, cut,
            and each demonstration is soft-optimal for its own length (0 past it).

    Returns:
        `CrossingTask`.
    """
    model = TrajectoryModel() if model is None else model
    k_scenes, k_demo = jax.random.split(key)
    scenes = crossing_scenes(k_scenes, num_scenes, num_agents=num_agents,
                             max_agents=max_agents, horizon=horizon, dt=model.dt,
                             half_width=half_width, dynamics=model.dynamics)
    if lengths is not None:
        scenes = check_scenes(scenes._replace(length=lengths), length_name="lengths")
    w = check_weights(weights, model)
    return CrossingTask(model, scenes, demonstrate(k_demo, model, scenes, w), w)
