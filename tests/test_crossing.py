"""Crossing scenes (tasks/crossing.py): shapes, vmap, the others' known motion, padding, the
soft-optimal demonstrator and bad input."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models import InputError
from bcirl.models.trajectory import Scene, TrajectoryModel, trajectory_features
from bcirl.models.trajectory_likelihood import optimal_controls
from bcirl.tasks.crossing import (
    TRUE_WEIGHTS,
    crossing_scene,
    crossing_scenes,
    crossing_task,
    demonstrate,
)


def test_scenes_are_a_vmap_of_one_scene():
    key = jax.random.key(3)
    batch = crossing_scenes(key, 5, num_agents=3)
    one = jax.vmap(functools.partial(crossing_scene, num_agents=3))(jax.random.split(key, 5))
    for got, want in zip(jax.tree.leaves(batch), jax.tree.leaves(one), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert batch.start.shape == (5, 4) and batch.goal.shape == (5, 2)
    assert batch.others.shape == (5, 2, 51, 2) and batch.horizon == 50


def test_others_move_at_constant_velocity_across_the_egos_path():
    scenes = crossing_scenes(jax.random.key(0), 20, num_agents=4)
    others = np.asarray(scenes.others)
    np.testing.assert_allclose(np.diff(others, 2, axis=2), 0.0, atol=1e-4)
    # Each crosses the ego's line y = 0 during the scene, between the start and the goal.
    y = others[..., 1]
    assert np.all(y.min(axis=2) < 0) and np.all(y.max(axis=2) > 0)
    crossing = np.abs(y).argmin(axis=2)
    x_cross = np.take_along_axis(others[..., 0], crossing[..., None], 2)[..., 0]
    assert np.all(np.abs(x_cross) < 5.0)


def test_padding_agents_change_no_feature():
    model = TrajectoryModel()
    padded = crossing_scenes(jax.random.key(1), 3, num_agents=2, max_agents=4)
    np.testing.assert_array_equal(padded.others_mask, np.tile([1.0, 0.0, 0.0], (3, 1)))
    trimmed = Scene(padded.start, padded.goal, padded.others[:, :1], padded.others_mask[:, :1])
    controls = jax.random.normal(jax.random.key(2), (3, 50, 2))
    phi = jax.vmap(functools.partial(trajectory_features, model))
    np.testing.assert_allclose(phi(padded, controls), phi(trimmed, controls), rtol=1e-6)


def test_demonstrations_are_soft_optimal_around_the_optimum():
    """Draws for one scene (repeated) centre on the Newton optimum of w . Phi and reach near
    the goal; their spread is set by the weights (doubling w shrinks the std by sqrt 2)."""
    model = TrajectoryModel()
    scene = jax.tree.map(lambda x: x[0], crossing_scenes(jax.random.key(4), 1, num_agents=3,
                                                         horizon=10))
    many = jax.tree.map(lambda x: jnp.repeat(x[None], 300, axis=0), scene)
    w = jnp.asarray(TRUE_WEIGHTS)
    demos = np.asarray(demonstrate(jax.random.key(5), model, many, w))
    u_star = np.asarray(optimal_controls(model, scene, w, jnp.zeros((10, 2))))
    se = demos.std(0) / np.sqrt(len(demos))
    assert np.mean(np.abs(demos.mean(0) - u_star) < 4 * se) > 0.95
    sharper = np.asarray(demonstrate(jax.random.key(5), model, many, 2 * w))
    np.testing.assert_allclose(sharper.std(0).mean() / demos.std(0).mean(), 2**-0.5, rtol=0.1)


def test_task_is_deterministic_and_finite():
    a = crossing_task(jax.random.key(7), 4, num_agents=2, horizon=10)
    b = crossing_task(jax.random.key(7), 4, num_agents=2, horizon=10)
    np.testing.assert_array_equal(a.controls, b.controls)
    assert a.controls.shape == (4, 10, 2) and np.all(np.isfinite(a.controls))


def test_bad_input_is_refused():
    key = jax.random.key(0)
    with pytest.raises(InputError, match=r"num_agents must be an integer in \[2, 4\]"):
        crossing_scenes(key, 2, num_agents=5)
    with pytest.raises(InputError, match="num_scenes must be an integer >= 1"):
        crossing_scenes(key, 0)
    with pytest.raises(InputError, match=r"max_agents must be an integer in \[3, 4\]"):
        crossing_scenes(key, 2, num_agents=3, max_agents=2)
    with pytest.raises(InputError, match="dt must be a positive"):
        crossing_scenes(key, 2, dt=-0.1)
    scenes = crossing_scenes(key, 2, horizon=10)
    model = TrajectoryModel()
    with pytest.raises(InputError, match=r"weights must have shape \(4,\)"):
        demonstrate(key, model, scenes, [1.0, 2.0])
    with pytest.raises(InputError, match="non-finite"):
        demonstrate(key, model, scenes, [1.0, np.nan, 1.0, 1.0])
    with pytest.raises(InputError, match="no finite normaliser"):
        demonstrate(key, model, scenes, [1.0, -2.0, 1.0, 1.0])
