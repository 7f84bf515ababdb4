"""`crossing.demonstrate` in chunks of scenes (tasks/crossing.py): the same key gives the same
demonstrations however the scenes are chunked, and a chunk's XLA scratch memory stays near
`CHUNK_BYTES` where all scenes at once needed 22 GiB (1000 scenes of 200 steps, the CLI's
range)."""

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.models.trajectory import TrajectoryModel
from bcirl.tasks import crossing


def test_chunked_equals_unchunked():
    model = TrajectoryModel()
    scenes = crossing.crossing_scenes(jax.random.key(8), 5, num_agents=3, horizon=6)
    key = jax.random.key(9)
    whole = np.asarray(crossing.demonstrate(key, model, scenes, crossing.TRUE_WEIGHTS, chunk=5))
    assert whole.shape == (5, 6, 2) and np.isfinite(whole).all()
    # chunks of 2: the last holds one scene (padded to 2, then cut)
    parts = np.asarray(crossing.demonstrate(key, model, scenes, crossing.TRUE_WEIGHTS, chunk=2))
    np.testing.assert_allclose(parts, whole, rtol=1e-5, atol=1e-5)
    default = crossing.demonstrate(key, model, scenes, crossing.TRUE_WEIGHTS)
    np.testing.assert_allclose(np.asarray(default), whole, rtol=1e-5, atol=1e-5)


def test_a_chunk_at_two_hundred_steps_needs_about_one_gib():
    horizon = 200
    size = crossing.chunk_size(horizon)
    assert 1 <= size < 1000 and crossing.chunk_size(1000) == 1
    scenes = crossing.crossing_scenes(jax.random.key(0), size, num_agents=3, horizon=horizon)
    keys = jax.random.split(jax.random.key(1), size)
    compiled = crossing._demonstrate.lower(keys, scenes, jnp.asarray(crossing.TRUE_WEIGHTS),
                                           model=TrajectoryModel(), iterations=30).compile()
    temp = compiled.memory_analysis().temp_size_in_bytes
    assert temp <= 1.25 * crossing.CHUNK_BYTES, temp / 2**30  # 0.9 GiB measured (41 scenes)
