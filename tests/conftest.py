import os

import jax
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def x64():
    """Run the test with 64-bit JAX types (arrays must be built inside the test)."""
    with jax.enable_x64(True):
        yield
