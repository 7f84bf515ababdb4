"""Where data comes from: gridworlds, highway-env, temporal-logic specifications."""

from . import (
    crossing,
    highway,
    ltl,
    ltl_experiment,
    ltl_gridworld,
    ltl_layout,
    ltl_rm,
    office_world,
)
from .choi_kim_highway import ChoiKimTask, choi_kim_mdp, choi_kim_task
from .crossing import CrossingTask, crossing_scenes, crossing_task
from .gridworld import (
    ACTIONS,
    GridTask,
    block_gridworld,
    colour_gridworld,
    expert_demonstrations,
    grid_mdp,
    objectworld,
)

__all__ = [
    "crossing",
    "highway",
    "ltl",
    "ltl_gridworld",
    "ltl_layout",
    "ltl_experiment",
    "ltl_rm",
    "office_world",
    "ACTIONS",
    "GridTask",
    "grid_mdp",
    "colour_gridworld",
    "objectworld",
    "block_gridworld",
    "expert_demonstrations",
    "ChoiKimTask",
    "choi_kim_task",
    "choi_kim_mdp",
    "CrossingTask",
    "crossing_scenes",
    "crossing_task",
]
