"""highway-env as bcirl drives it: a configured `highway-fast-v0` whose observation is a
compact *driver view* of the ego car's surroundings (what a scripted driver and the tabular
abstraction both need), built so gymnasium's vector environments can run it in worker
processes.

highway-env is imported lazily (inside functions), so `import bcirl.tasks` stays cheap and
the simulator is only loaded where it is used.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import numpy as np

__all__ = [
    "META_ACTIONS",
    "VIEW_FIELDS",
    "SimulatorConfig",
    "make_env",
    "driver_view",
]

#: highway-env's `DiscreteMetaAction` ids, in its order.
META_ACTIONS = ("lane_left", "idle", "lane_right", "faster", "slower")
LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)

#: the fields of a driver view, in order. Gaps are bumper to bumper in metres along the
#: lane (capped at `SimulatorConfig.view_range`); a missing neighbour reads as the cap with
#: the ego's own speed, so "nobody there" and "far away at my speed" are the same thing.
#: `lane` and `speed_index` are the ego's *targets* (the lane it is in or moving to, the
#: index of the speed it tracks), which the meta-actions set deterministically.
VIEW_FIELDS = (
    "lane", "speed", "speed_index",
    "front_gap", "front_speed", "rear_gap", "rear_speed",
    "left_exists", "left_front_gap", "left_front_speed", "left_rear_gap", "left_rear_speed",
    "right_exists", "right_front_gap", "right_front_speed", "right_rear_gap", "right_rear_speed",
    "crashed", "x", "y",
)
FIELD = {name: i for i, name in enumerate(VIEW_FIELDS)}


@dataclasses.dataclass(frozen=True)
class SimulatorConfig:
    """The highway-env set-up (headless `highway-fast-v0`, one ego car, meta-actions).

    Attributes:
        lanes: number of lanes (lane 0 is the left-most, as in highway-env).
        vehicles: other vehicles on the road (IDM drivers with MOBIL lane changes).
        duration: episode length in policy steps (one step = 1 s of driving).
        target_speeds: the ego's trackable speeds in m/s (uniformly spaced, as highway-env's
            `speed_to_index` assumes); FASTER / SLOWER move one index.
        density: highway-env's `vehicles_density`.
        view_range: gaps beyond this many metres read as "free".
    """

    lanes: int = 3
    vehicles: int = 15
    duration: int = 20
    target_speeds: tuple[float, ...] = (15.0, 20.0, 25.0, 30.0, 35.0)
    density: float = 1.0
    view_range: float = 100.0

    def __post_init__(self):
        # imported here: workers unpickle configs without running this
        from bcirl.models import InputError
        from bcirl.models._validation import integer_in

        for name, low, high in (("lanes", 2, 6), ("vehicles", 0, 200), ("duration", 1, 1000)):
            integer_in(name, getattr(self, name), low, high)
        for name in ("density", "view_range"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not (
                    np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a finite number > 0, got {value!r}")
        try:
            speeds = np.asarray(self.target_speeds, float)
        except (TypeError, ValueError):
            speeds = np.zeros(0)
        steps = np.diff(speeds) if speeds.ndim == 1 else np.zeros(0)
        if (speeds.ndim != 1 or speeds.size < 2 or not np.isfinite(speeds).all()
                or speeds[0] <= 0 or np.any(steps <= 0) or not np.allclose(steps, steps[0])):
            raise InputError("target_speeds must be at least 2 positive, increasing, uniformly "
                             f"spaced speeds, got {self.target_speeds!r}")

    def env_config(self) -> dict:
        """The highway-env `config` dict this set-up stands for."""
        return {
            "lanes_count": self.lanes,
            "vehicles_count": self.vehicles,
            "duration": self.duration,
            "vehicles_density": self.density,
            "policy_frequency": 1,
            "simulation_frequency": 5,
            "action": {"type": "DiscreteMetaAction",
                       "target_speeds": [float(s) for s in self.target_speeds]},
            # The ego's start lane is random (highway-env's default `initial_lane_id=None`).
        }


def _gap_and_speed(ego, lane_index, other, ahead: bool, cap: float) -> tuple[float, float]:
    """Bumper-to-bumper gap to `other` along the lane `lane_index`, and its speed."""
    if other is None:
        return cap, float(ego.speed)
    lane = ego.road.network.get_lane(lane_index)
    s_ego = lane.local_coordinates(ego.position)[0]
    s_other = lane.local_coordinates(other.position)[0]
    centre = (s_other - s_ego) if ahead else (s_ego - s_other)
    gap = centre - 0.5 * (ego.LENGTH + other.LENGTH)
    return float(np.clip(gap, 0.0, cap)), float(other.speed)


def driver_view(env, cap: float = 100.0) -> np.ndarray:
    """The ego car's driver view (`VIEW_FIELDS`) from a (possibly wrapped) highway env.

    Returns:
        `(len(VIEW_FIELDS),)` float64.
    """
    base = env.unwrapped
    ego = base.vehicle
    road = base.road
    origin, target, lane_id = ego.target_lane_index
    num_lanes = len(road.network.graph[origin][target])
    view = np.zeros(len(VIEW_FIELDS))
    view[FIELD["lane"]] = lane_id
    view[FIELD["speed"]] = ego.speed
    view[FIELD["speed_index"]] = ego.speed_index
    for side, offset in (("", 0), ("left_", -1), ("right_", 1)):
        lane = lane_id + offset
        if offset and not 0 <= lane < num_lanes:
            continue  # the `*_exists` flag stays 0 and so do the gaps (never read)
        index = (origin, target, lane)
        front, rear = road.neighbour_vehicles(ego, index)
        if offset:
            view[FIELD[f"{side}exists"]] = 1.0
        view[FIELD[f"{side}front_gap"]], view[FIELD[f"{side}front_speed"]] = (
            _gap_and_speed(ego, index, front, True, cap))
        view[FIELD[f"{side}rear_gap"]], view[FIELD[f"{side}rear_speed"]] = (
            _gap_and_speed(ego, index, rear, False, cap))
    view[FIELD["crashed"]] = float(ego.crashed)
    view[FIELD["x"]], view[FIELD["y"]] = ego.position
    return view


def _view_wrapper_class():
    import gymnasium as gym

    class DriverViewObservation(gym.ObservationWrapper):
        """Replaces highway-env's observation by the driver view (`VIEW_FIELDS`)."""

        def __init__(self, env, cap: float):
            super().__init__(env)
            self.cap = cap
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (len(VIEW_FIELDS),),
                                                    np.float64)

        def observation(self, observation):
            return driver_view(self.env, self.cap)

    return DriverViewObservation


def make_env(config: SimulatorConfig, render: bool = False):
    """A headless highway-env environment whose observations are driver views.

    Top-level (picklable with `functools.partial`) so `gymnasium.vector.AsyncVectorEnv` can
    build it in a worker process.

    Args:
        config: the set-up.
        render: build it with `render_mode="rgb_array"` (for pictures of a frame).
    """
    if render:
        # SDL's "dummy" video driver draws black rgb_array frames (pygame 2.5, SDL 2);
        # "offscreen" draws them, headless too. It must be chosen before pygame's display
        # starts, so the first environment a process renders decides.
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    else:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # no display here or in CI
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the environments)

    env = gym.make("highway-fast-v0", config=config.env_config(),
                   render_mode="rgb_array" if render else None)
    return _view_wrapper_class()(env, config.view_range)


def env_factory(config: SimulatorConfig):
    """`make_env` bound to `config`, for vector environments."""
    return functools.partial(make_env, config)
