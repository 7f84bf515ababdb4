"""Regenerate the embedded datasets: `python -m bcirl.data.generate` (deterministic)."""

from __future__ import annotations

import os

import jax

from bcirl.models import save_demos, save_mdp
from bcirl.models.jsonio import write_json
from bcirl.tasks import colour_gridworld

HERE = os.path.dirname(__file__)


def colour_gridworld_data(directory: str = HERE, num_demos: int = 200, seed: int = 0) -> None:
    """The 8x8 colour gridworld (red +5, yellow -1) and soft-optimal demonstrations."""
    task = colour_gridworld()
    demos = task.demonstrations(jax.random.key(seed), num_demos)
    save_mdp(os.path.join(directory, "colour_gridworld_mdp.npz"), task.mdp, task.features)
    save_demos(os.path.join(directory, "colour_gridworld_demos.npz"), demos)
    write_json(os.path.join(directory, "colour_gridworld.json"),
               {"true_weights": dict(zip(task.features.names, task.true_weights.tolist(),
                                         strict=True)),
                "shape": list(task.shape), "num_demos": num_demos, "seed": seed})


if __name__ == "__main__":
    colour_gridworld_data()
