"""Running scripted drivers in highway-env, one process or several (gymnasium vector envs).

Episode `e` of a run with seed `seed` always starts from the simulator seed and draws its
driver from the random stream that `(seed, e)` gives, whichever worker runs it, so the same
seed gives the same episodes with 1 or with several workers.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from bcirl.models import InputError
from bcirl.models._validation import integer_in

from .drivers import BEHAVIOURS, draw_style, drive
from .simulator import IDLE, VIEW_FIELDS, SimulatorConfig, env_factory, make_env

__all__ = ["EXPLORER", "Episodes", "run_episodes", "check_seed"]

#: a driver name for exploration: a driver of a random behaviour that takes a uniformly
#: random meta-action, with no safety rule, on `EXPLORATION_RATE` of its steps; so the
#: states the drivers visit are seen under every action, and crashes happen (that is how the
#: abstraction learns where they do).
EXPLORER = "explorer"
EXPLORATION_RATE = 0.5


class Episodes(NamedTuple):
    """Recorded episodes, padded to `T = config.duration` steps.

    Attributes:
        views: `(E, T + 1, len(VIEW_FIELDS))` driver views; row t is seen before action t,
            row `steps[e]` after the last action; rows beyond are zeros.
        actions: `(E, T)` meta-actions (0 beyond `steps`).
        steps: `(E,)` actions taken (an episode ends early on a crash).
        drivers: `(E,)` the driver names.
        seconds: wall time of the run, from the moment the environments exist (worker
            start-up excluded); steps_per_second: sum(steps) / seconds.
    """

    views: np.ndarray
    actions: np.ndarray
    steps: np.ndarray
    drivers: tuple[str, ...]
    seconds: float

    @property
    def steps_per_second(self) -> float:
        return float(self.steps.sum() / max(self.seconds, 1e-9))

    @property
    def crashed(self) -> np.ndarray:
        """`(E,)` whether each episode ended in a crash."""
        last = self.views[np.arange(len(self.steps)), self.steps]
        return last[:, VIEW_FIELDS.index("crashed")] > 0.5


def _episode_streams(seed: int, episode: int) -> tuple[int, np.random.Generator]:
    """The simulator seed and the driver's random stream of one episode."""
    sim, drv = np.random.SeedSequence([seed, episode]).spawn(2)
    return int(sim.generate_state(1)[0]), np.random.default_rng(drv)


class _Slot:
    """One running episode: its driver and what it recorded so far."""

    def __init__(self, episode: int, driver: str, seed: int, config: SimulatorConfig):
        self.episode = episode
        self.driver = driver
        self.sim_seed, self.rng = _episode_streams(seed, episode)
        self.explores = driver == EXPLORER
        behaviour = BEHAVIOURS[self.rng.integers(len(BEHAVIOURS))] if self.explores else driver
        self.style = draw_style(self.rng, behaviour, config.target_speeds)
        self.views: list[np.ndarray] = []
        self.actions: list[int] = []

    def act(self) -> int:
        if self.explores and self.rng.random() < EXPLORATION_RATE:
            action = int(self.rng.integers(5))
        else:
            action = drive(self.rng, self.views[-1], self.style)
        self.actions.append(action)
        return action


def check_seed(seed) -> int:
    """`seed` as an int, if it is an integer in [0, 2^32 - 1]."""
    return integer_in("seed", seed, 0, 2**32 - 1)


def _check(drivers, config, workers) -> None:
    if not isinstance(config, SimulatorConfig):
        raise InputError(f"config must be a SimulatorConfig, got {type(config).__name__}")
    unknown = sorted(set(drivers) - set(BEHAVIOURS) - {EXPLORER})
    if unknown:
        raise InputError(f"unknown driver(s) {unknown}; expected {BEHAVIOURS} or {EXPLORER!r}")
    if not drivers:
        raise InputError("no episodes to run (an empty list of drivers)")
    integer_in("workers", workers, 1, 64)


def run_episodes(drivers, seed: int, config: SimulatorConfig | None = None, *,
                 workers: int = 1, progress: bool = False) -> Episodes:
    """Drive one episode per entry of `drivers` and record it.

    Args:
        drivers: E driver names (`drivers.BEHAVIOURS` or `EXPLORER`).
        seed: the run's seed (>= 0); the same seed gives the same episodes.
        config: the simulator set-up (default `SimulatorConfig()`).
        workers: 1 runs in this process; more run a `gymnasium.vector.AsyncVectorEnv` of
            that many worker processes (spawned: the parent holds JAX's threads).
        progress: show a tqdm progress bar (episodes).

    Returns:
        the recorded `Episodes`.
    """
    config = SimulatorConfig() if config is None else config
    if isinstance(drivers, str):
        raise InputError(f"drivers must be a sequence of driver names, got the string {drivers!r}")
    drivers = tuple(drivers)
    seed = check_seed(seed)
    _check(drivers, config, workers)
    workers = min(int(workers), len(drivers))
    T = config.duration
    if workers == 1:
        envs = _Single(make_env(config))
    else:
        import gymnasium as gym

        envs = gym.vector.AsyncVectorEnv([env_factory(config)] * workers, context="spawn",
                                         autoreset_mode=gym.vector.AutoresetMode.DISABLED)
    from tqdm.auto import tqdm

    start = time.perf_counter()  # after the workers started: steps per second of driving

    bar = tqdm(total=len(drivers), desc="episodes", unit="ep", disable=not progress)
    done: dict[int, _Slot] = {}
    queue = list(range(len(drivers)))
    slots: list[_Slot | None] = [None] * workers
    try:
        def launch(mask):
            seeds = [0] * workers
            for w in np.flatnonzero(mask):
                e = queue.pop(0)
                slots[w] = _Slot(e, drivers[e], seed, config)
                seeds[w] = slots[w].sim_seed
            views, _ = envs.reset(seed=seeds, options={"reset_mask": mask})
            for w in np.flatnonzero(mask):
                slots[w].views.append(np.asarray(views[w], float))

        launch(np.ones(workers, bool))
        while any(slot is not None for slot in slots):
            actions = np.array([slot.act() if slot else IDLE for slot in slots])
            views, _, terminated, truncated, _ = envs.step(actions)
            relaunch = np.zeros(workers, bool)
            for w, slot in enumerate(slots):
                if slot is None:
                    continue
                slot.views.append(np.asarray(views[w], float))
                if terminated[w] or truncated[w] or len(slot.actions) >= T:
                    done[slot.episode] = slot
                    bar.update(1)
                    slots[w] = None
                    relaunch[w] = relaunch.sum() < len(queue)  # an episode is left for it
            if relaunch.any():
                launch(relaunch)
    finally:
        bar.close()
        envs.close()
    seconds = time.perf_counter() - start
    E = len(drivers)
    all_views = np.zeros((E, T + 1, len(VIEW_FIELDS)))
    all_actions = np.zeros((E, T), np.int32)
    steps = np.zeros(E, np.int32)
    for e, slot in done.items():
        n = len(slot.actions)
        steps[e] = n
        all_views[e, :n + 1] = slot.views
        all_actions[e, :n] = slot.actions
    return Episodes(all_views, all_actions, steps, drivers, seconds)


class _Single:
    """One in-process environment behind the slice of the vector-env interface used here."""

    def __init__(self, env):
        self.env = env

    def reset(self, seed, options):
        view, info = self.env.reset(seed=int(seed[0]))
        return view[None], info

    def step(self, actions):
        view, reward, terminated, truncated, info = self.env.step(int(actions[0]))
        return view[None], np.array([reward]), np.array([terminated]), np.array([truncated]), info

    def close(self):
        self.env.close()
