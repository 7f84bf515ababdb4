"""Highway driving on highway-env: scripted aggressive / evasive / neither drivers, their
demonstrations, and a tabular abstraction whose transitions are estimated from rollouts.

    data = generate_highway(seed=0, per_behaviour=(20, 20, 10), exploration=100, workers=2)
    fit_em(key, data.mdp, data.features, data.demos)   # cluster the drivers

Modules: `simulator` (the configured environment and its driver view), `drivers` (the
scripted demonstrators), `rollouts` (running them, vector envs), `abstraction` (states,
features, the Dirichlet transition estimate), `dataset` (all of it together).
"""

from .abstraction import FEATURE_NAMES, HEADWAY_EDGES, NO_OPS, Abstraction, TransitionCounts
from .dataset import (
    HighwayData,
    demonstrations_of,
    episode_states,
    generate_highway,
    transition_counts,
)
from .drivers import BEHAVIOURS, DriverStyle, draw_style, drive, safe_distance, side_is_safe
from .rollouts import EXPLORER, Episodes, run_episodes
from .simulator import META_ACTIONS, VIEW_FIELDS, SimulatorConfig, driver_view, make_env

__all__ = [
    "FEATURE_NAMES", "HEADWAY_EDGES", "NO_OPS", "Abstraction", "TransitionCounts",
    "HighwayData", "demonstrations_of", "episode_states", "generate_highway",
    "transition_counts",
    "BEHAVIOURS", "DriverStyle", "draw_style", "drive", "safe_distance", "side_is_safe",
    "EXPLORER", "Episodes", "run_episodes",
    "META_ACTIONS", "VIEW_FIELDS", "SimulatorConfig", "driver_view", "make_env",
]
