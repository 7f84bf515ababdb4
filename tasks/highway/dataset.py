"""Highway data sets: demonstrations of scripted drivers in highway-env and the tabular MDP
of the abstraction, estimated from the same run's transitions (demonstrations and
exploration episodes together)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models._validation import integer_in

from .abstraction import Abstraction, TransitionCounts, check_estimate_options
from .drivers import BEHAVIOURS
from .rollouts import EXPLORER, Episodes, check_seed, run_episodes
from .simulator import IDLE, VIEW_FIELDS, SimulatorConfig

__all__ = ["HighwayData", "episode_states", "transition_counts", "demonstrations_of",
           "generate_highway"]


def episode_states(abstraction: Abstraction, episodes: Episodes) -> np.ndarray:
    """`(E, T + 1)` abstract states of the recorded views (-1 beyond each episode)."""
    E, T1, _ = episodes.views.shape
    states = np.full((E, T1), -1, np.int64)
    for e in range(E):
        n = int(episodes.steps[e])
        states[e, :n + 1] = [abstraction.state_of(view) for view in episodes.views[e, :n + 1]]
    return states


def transition_counts(states: np.ndarray, episodes: Episodes) -> TransitionCounts:
    """Every observed `(s, a, s')` of the episodes, and their start states."""
    steps = episodes.steps
    valid = np.arange(episodes.actions.shape[1])[None, :] < steps[:, None]
    return TransitionCounts(states[:, :-1][valid], episodes.actions[valid],
                            states[:, 1:][valid], states[:, 0])


def demonstrations_of(states: np.ndarray, episodes: Episodes,
                      abstraction: Abstraction) -> Demonstrations:
    """The episodes as `Demonstrations` of `T = duration` steps.

    A crash after action t-1 (t < T) is recorded as step t in the crashed state (with the
    no-op action; the state is terminal, so the demonstration ends there); a crash on the
    last action falls beyond the horizon and is not recorded.
    """
    E, T = episodes.actions.shape
    demo_states = np.zeros((E, T), np.int32)
    demo_actions = np.zeros((E, T), np.int32)
    lengths = np.zeros(E, np.int32)
    for e in range(E):
        n = int(episodes.steps[e])
        length = min(n + 1, T) if states[e, n] == abstraction.crashed else n
        demo_states[e, :length] = states[e, :length]
        demo_actions[e, :min(n, length)] = episodes.actions[e, :min(n, length)]
        demo_actions[e, n:length] = IDLE
        lengths[e] = length
    return Demonstrations(*(jax.device_put(x) for x in (demo_states, demo_actions, lengths)))


@dataclasses.dataclass(frozen=True)
class HighwayData:
    """A generated highway data set.

    Attributes:
        mdp, features: the abstraction's MDP (transitions estimated from this run) and its
            reward features (`abstraction.FEATURE_NAMES`).
        demos: the demonstrators' episodes, `(N, T)`.
        labels: `(N,)` index of each demonstration's behaviour in `label_names`.
        label_names: the behaviours (`drivers.BEHAVIOURS`).
        episodes: the demonstrations' raw episodes (driver views, for pictures).
        abstraction: the state space.
        report: how it was made: counts, crashes, throughput, the estimate's coverage.
    """

    mdp: TabularMDP
    features: Features
    demos: Demonstrations
    labels: np.ndarray
    label_names: tuple[str, ...]
    episodes: Episodes
    abstraction: Abstraction
    report: dict

    def tracks(self) -> dict[str, np.ndarray]:
        """The demonstrations' `x`, `y` (m) and `speed` (m/s), `(N, T + 1)` each, and
        `points (N,)` (recorded positions per demonstration), for pictures."""
        views = self.episodes.views
        return {name: views[..., VIEW_FIELDS.index(name)] for name in ("x", "y", "speed")} | {
            "points": self.episodes.steps + 1}


def generate_highway(seed: int, per_behaviour=(20, 20, 10), exploration: int = 100,
                     config: SimulatorConfig | None = None, *, workers: int = 1,
                     smoothing: float = 3.0, pooled: bool = True, no_ops: str = "mask",
                     progress: bool = False) -> HighwayData:
    """Record labelled demonstrations of the scripted drivers and estimate the abstraction's
    MDP from them and from `exploration` exploring episodes.

    Args:
        seed: an integer >= 0; the same seed (and arguments) gives the same data, with any
            number of workers.
        per_behaviour: demonstrations of each of `drivers.BEHAVIOURS` (aggressive, evasive,
            neither), shuffled together.
        exploration: exploring episodes (`rollouts.EXPLORER`), used for the transitions only.
        config: the simulator set-up (default `SimulatorConfig()`); the horizon is its
            `duration`.
        workers: simulator processes (see `run_episodes`).
        smoothing, pooled: the transition estimate's Dirichlet pseudo-count (per `(s, a)` and
            per pooling class) and whether the base measure is pooled (see
            `Abstraction.estimate_mdp`). Pooled, the pseudo-count 3 predicted held-out
            crashes best among {0.3, 1, 3, 10} on development seeds 1-3 (-0.046 nats per
            transition) and held-out transitions at -1.242 nats (10: -1.209, its crashes
            -0.049); the uniform base's best, at 1, gave -1.380 (measured before the no-ops
            were tied).
        no_ops: the actions that are IDLE in effect: "mask" (default: unavailable in the MDP,
            and the demonstrations record IDLE for them, `Abstraction.to_available`), "tie"
            (duplicates of IDLE) or "separate" (see `Abstraction.estimate_mdp`).
        progress: progress bars.

    Raises:
        InputError: a bad seed, count, smoothing, `pooled` or `no_ops` (before any
            simulation).
    """
    config = SimulatorConfig() if config is None else config
    seed = check_seed(seed)
    if isinstance(per_behaviour, str) or not np.iterable(per_behaviour):
        raise InputError(f"per_behaviour must be {len(BEHAVIOURS)} counts, got {per_behaviour!r}")
    per_behaviour = tuple(per_behaviour)
    if len(per_behaviour) != len(BEHAVIOURS) or any(
            isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0
            for n in per_behaviour):
        raise InputError(f"per_behaviour must be {len(BEHAVIOURS)} counts >= 0 "
                         f"({', '.join(BEHAVIOURS)}), got {per_behaviour!r}")
    if sum(per_behaviour) == 0:
        raise InputError("per_behaviour asks for no demonstrations")
    integer_in("exploration", exploration, 0)
    check_estimate_options(smoothing, pooled, no_ops)  # before the rollouts
    order = np.random.default_rng(np.random.SeedSequence([seed, 2**31])).permutation(
        sum(per_behaviour))
    labels = np.repeat(np.arange(len(BEHAVIOURS)), per_behaviour)[order]
    drivers = [BEHAVIOURS[i] for i in labels] + [EXPLORER] * int(exploration)
    episodes = run_episodes(drivers, int(seed), config, workers=workers, progress=progress)
    abstraction = Abstraction.for_config(config)
    states = episode_states(abstraction, episodes)
    mdp, estimate = abstraction.estimate_mdp(transition_counts(states, episodes),
                                             config.duration, smoothing=smoothing,
                                             pooled=pooled, no_ops=no_ops)
    N = len(labels)
    demo_episodes = Episodes(episodes.views[:N], episodes.actions[:N], episodes.steps[:N],
                             episodes.drivers[:N], episodes.seconds)
    demos = demonstrations_of(states[:N], demo_episodes, abstraction)
    if no_ops == "mask":
        demos = Demonstrations(demos.states, jax.device_put(abstraction.to_available(
            demos.states, demos.actions)), demos.lengths)
    crashed = episodes.crashed
    report = dict(estimate, seed=int(seed), demonstrations=N, exploration=int(exploration),
                  steps=int(episodes.steps.sum()), seconds=round(episodes.seconds, 2),
                  steps_per_second=round(episodes.steps_per_second, 1), workers=workers,
                  demonstration_crashes=int(crashed[:N].sum()),
                  exploration_crashes=int(crashed[N:].sum()), states=abstraction.num_states)
    return HighwayData(mdp, abstraction.features(), demos, labels, BEHAVIOURS, demo_episodes,
                       abstraction, report)
