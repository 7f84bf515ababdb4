"""Reading and writing `trajectories.npz`, the file contract of continuous demonstrations.

One file holds N scenes with one demonstration each, of up to T steps, and what is needed to
rebuild the features and the dynamics (`TrajectoryModel`):

- scenes: `start (N, 4)` the ego's initial state, `goal (N, 2)`, `others (N, M, T + 1, 2)`
  the other agents' positions at steps 0..T, `others_mask (N, M)` (1 an agent, 0 padding);
- demonstrations: `controls (N, T, 2)`; optional `lengths (N,)`, whole numbers in `[1, T]`:
  scene i's trajectory has `lengths[i]` steps, T is the longest, and the shorter ones are
  padded (controls past the length: any finite values, read as 0; `others` past step
  `lengths[i]`: any finite positions, which no feature reads); absent, every trajectory has T;
  optional `states (N, T + 1, 4)` (the rollout of the controls from `start`, written for other
  tools and checked against the rollout when read, up to each trajectory's length);
- the model: `feature_names (D,)` (names from `bcirl.models.trajectory.FEATURES`), scalar
  `dynamics` (`"unicycle"` or `"double_integrator"`), scalar `dt` (s) and `radius` (m);
- optional ground truth for evaluation, never read by a fit: `true_weights (D,)`,
  `labels (N,)` and `label_names (L,)`.

Reading goes through the same guarded `.npz` reader as `mdp.npz` / `demos.npz`
(`models.io`): every failure is one `InputError` naming the file and the member.
"""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import jax
import numpy as np

from . import _validation as v
from .errors import InputError
from .io import _array, _in_file, _names, _open_npz, _require, _scalar, load_label_names
from .trajectory import Scene, TrajectoryModel, check_controls, check_scenes, rollout

__all__ = ["TrajectoryData", "save_trajectories", "load_trajectories"]

_SCENE_KEYS = ("start", "goal", "others", "others_mask")
_REQUIRED = _SCENE_KEYS + ("controls", "feature_names", "dynamics", "dt", "radius")
#: relative tolerance of the check that `states` is the rollout of `controls`
_STATES_RTOL = 1e-3


class TrajectoryData(NamedTuple):
    """The contents of a `trajectories.npz`.

    Attributes:
        model: `TrajectoryModel` (features, dynamics, dt, radius).
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` demonstrated controls.
        true_weights: `(D,)` the demonstrator's weights when known, else None.
        labels: `(N,)` int labels when present, else None.
        label_names: `(L,)` names the labels index (empty when absent).
    """

    model: TrajectoryModel
    scenes: Scene
    controls: jax.Array
    true_weights: np.ndarray | None = None
    labels: np.ndarray | None = None
    label_names: tuple[str, ...] = ()

    @property
    def num_demos(self) -> int:
        return int(self.controls.shape[0])


@functools.partial(jax.jit, static_argnames="model")
def _rollouts(scenes: Scene, controls: jax.Array, *, model: TrajectoryModel) -> jax.Array:
    """`(N, T + 1, 4)` states of `controls (N, T, 2)` from `scenes.start (N, 4)`."""
    return jax.vmap(functools.partial(rollout, model))(scenes.start, controls)


def save_trajectories(path: str | os.PathLike, model: TrajectoryModel, scenes: Scene,
                      controls, *, true_weights=None, labels=None,
                      label_names=None) -> None:
    """Write `trajectories.npz` (validated first; the states are the controls' rollout).

    Args:
        path: the file.
        model: features and dynamics.
        scenes: `Scene` batch, leading axis N.
        controls: `(N, T, 2)` one demonstration per scene.
        true_weights: optional `(D,)` ground truth (for evaluation only).
        labels, label_names: optional `(N,)` integers indexing `(L,)` names.

    Raises:
        InputError: inputs that `load_trajectories` would refuse.
    """
    scenes = check_scenes(scenes)
    n, t = scenes.start.shape[0], scenes.horizon
    controls = _zero_padding(check_controls("controls", controls, n, t), scenes.length)
    arrays = {k: np.asarray(getattr(scenes, k)) for k in _SCENE_KEYS}
    lengths = np.full(n, t, np.int32) if scenes.length is None else np.asarray(scenes.length)
    arrays.update(controls=np.asarray(controls),
                  states=np.asarray(_rollouts(scenes, controls, model=model)),
                  lengths=lengths,
                  feature_names=np.asarray(model.features, dtype=str),
                  dynamics=np.asarray(model.dynamics), dt=np.asarray(model.dt),
                  radius=np.asarray(model.radius))
    if true_weights is not None:
        arrays["true_weights"] = _true_weights(true_weights, model)
    names = None if label_names is None else v.label_names(label_names)
    if names is not None and labels is None:
        raise InputError("label_names need labels to name")
    if labels is not None:
        arrays["labels"] = _labels(labels, n, None if names is None else len(names))
    if names is not None:
        arrays["label_names"] = np.asarray(names, dtype=str)
    np.savez(path, **arrays)


def _true_weights(value, model: TrajectoryModel) -> np.ndarray:
    w = v.real_array("true_weights", value, allow_bool=False)
    if w.shape != (model.num_features,):
        raise InputError(f"true_weights must have shape (D,) = ({model.num_features},), one "
                         f"per feature {model.features}, got {w.shape}")
    return w


def _labels(value, n: int, num_names: int | None) -> np.ndarray:
    labels = v.index_array("labels", value, upper=num_names)
    if labels.shape != (n,):
        raise InputError(f"labels must have shape (N,) = ({n},), got {labels.shape}")
    return labels


def load_trajectories(path: str | os.PathLike) -> TrajectoryData:
    """Read `trajectories.npz` (see the module docstring). Other members are ignored.

    Raises:
        InputError: a missing, unreadable or corrupt file or member, a missing array, a
            wrong shape or dtype (booleans, strings where numbers belong), a non-finite
            value, lengths that are not whole numbers in [1, T], states that are not the
            rollout of the controls, or an unknown feature or dynamics; the message names the
            file and the array.
    """
    with _open_npz(path, "trajectories") as archive, _in_file(path):
        _require(archive, _REQUIRED)
        numbers = {k: v.real_array(k, _array(archive, k), allow_bool=False)
                   for k in _SCENE_KEYS + ("controls",)}
        fields = dict(features=_names(archive), dynamics=_scalar(archive, "dynamics"),
                      dt=_scalar(archive, "dt"), radius=_scalar(archive, "radius"))
        try:
            model = TrajectoryModel(**fields)
        except InputError as err:
            raise InputError(f"the trajectory model (feature_names, dynamics, dt, radius): "
                             f"{err}") from None
        files = set(archive.members)
        scenes = check_scenes(Scene(*(numbers[k] for k in _SCENE_KEYS)), prefix="")
        n, t = scenes.start.shape[0], scenes.horizon
        controls = check_controls("controls", numbers["controls"], n, t)
        if "lengths" in files:  # checked after the shapes they are measured against
            lengths = check_scenes(scenes._replace(length=_array(archive, "lengths")),
                                   prefix="", length_name="lengths").length
            if not bool(np.all(np.asarray(lengths) == t)):  # all T: the unpadded programs
                scenes = scenes._replace(length=lengths)
                controls = _zero_padding(controls, lengths)
        if "states" in files:
            _check_states(v.real_array("states", _array(archive, "states"), allow_bool=False),
                          scenes, controls, model)
        weights = (_true_weights(_array(archive, "true_weights"), model)
                   if "true_weights" in files else None)
        label_names = load_label_names(path) if "label_names" in files else ()
        labels = (_labels(_array(archive, "labels"), n, len(label_names) or None)
                  if "labels" in files else None)
    return TrajectoryData(model, scenes, controls, weights, labels, label_names)


def _zero_padding(controls: jax.Array, length) -> jax.Array:
    """`controls (N, T, 2)` with the steps past each scene's `length (N,)` set to 0."""
    if length is None:
        return controls
    live = np.arange(controls.shape[1])[None] < np.asarray(length)[:, None]
    return jax.device_put(np.where(live[..., None], np.asarray(controls), 0.0)
                          .astype(controls.dtype))


def _check_states(states: np.ndarray, scenes: Scene, controls: jax.Array,
                  model: TrajectoryModel) -> None:
    """`states (N, T + 1, 4)` must be the rollout of the controls under the file's model, up
    to each trajectory's length (step `lengths[i]` included; the padding is not read)."""
    n, t = controls.shape[0], controls.shape[1]
    if states.shape != (n, t + 1, 4):
        raise InputError(f"states must have shape (N, T + 1, 4) = ({n}, {t + 1}, 4), got "
                         f"{states.shape}")
    expected = np.asarray(_rollouts(scenes, controls, model=model), np.float64)
    off = np.abs(states - expected) > _STATES_RTOL * (1.0 + np.abs(expected))
    if scenes.length is not None:
        off &= (np.arange(t + 1)[None] <= np.asarray(scenes.length)[:, None])[..., None]
    if off.any():
        idx = v.first_index(off)
        raise InputError(f"states{list(idx)} is {states[idx]:.6g} but the controls rolled out "
                         f"from start under {model.dynamics} dynamics with dt {model.dt:g} give "
                         f"{expected[idx]:.6g}; the states, controls, dynamics or dt disagree")
