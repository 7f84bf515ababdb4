"""The synthetic highway of Choi & Kim (2012, DPM-BIRL), after Abbeel & Ng (2004).

A tabular MDP: the ego car drives on 3 lanes at one of 2 speeds; each lane holds at most one
other car, on an 8-cell grid. The rules below are the facts of the public MATLAB generator
`MDP/Generators/highway3.m` (with `sid2info.m` / `info2sid.m`) of the GitHub repository
`yl-1993/SpectralMEIRL`, re-stated 0-based; no code is taken from it.

State `s = (((speed * 3 + lane) * 8 + y0) * 8 + y1) * 8 + y2` (S = 2 * 3 * 8^3 = 3072):
`speed` 0 slow / 1 fast, `lane` 0 left .. 2 right, `y_j` the other car's cell in lane j,
where 0 means "no car". Actions (5): 0 no-op, 1 left, 2 right, 3 faster, 4 slower.

Dynamics of one step from `(speed, lane, y)` (all from highway3.m):
- Other cars move relative to the ego by `speed + 1` cells (1 when slow, 2 when fast), with
  the *current* speed; a car that passes cell 7 leaves its lane (`y = 0`).
- At most one new car appears per step, at cell 1 of a lane that was empty: lane j with
  probability `APPEAR[j] * prod_{k empty, k != j} (1 - APPEAR[k])`, `APPEAR = (0.4, 0.6,
  0.8)`; otherwise (the remaining mass, which in the source also absorbs the probability of
  two or more simultaneous arrivals) no car appears. A new car does not move in its first step.
- The ego's action changes `(speed, lane)`, clipped at the edges, and succeeds with a
  probability that depends on the current speed: lane changes 1.0 slow / 0.4 fast, speed
  changes 1.0 slow / 0.8 fast (the source's `succProb(i, spd) ^ (spd - 1)`); on failure the
  ego keeps its speed and lane. The other cars move the same way either way.
- Features (of the state, broadcast over actions): `collision` iff the other car in the
  ego's lane is in cells 4..6 (the source's `nGrids - 2 * carSize < y < nGrids`, carSize 2),
  `lane0..lane2` and `slow`/`fast` one-hot.
- Start: slow, middle lane, no other cars (deterministic, as in the source).

Drivers (the source's weight vectors, over `(collision, lane0, lane1, lane2, slow, fast)`):
`fast` (-1, 0, 0, 0, 0, 0.1) avoids collisions and likes speed; `safe` (-1, 0, 0, 0.1, 0, 0)
avoids collisions and keeps the right-most lane; `demolition` (1, 0, 0, 0, 0, 0.1) seeks
collisions (and speed). They are multiplied by `reward_scale`.

Assumed here (not in the source): the source is discounted and its experts are optimal
(policy iteration); here the horizon is finite (`horizon`, default 40) and demonstrators are
Boltzmann-rational (soft-optimal, temperature 1) as everywhere in bcirl, so the weights are
scaled by `reward_scale` (default 10) to make the behaviours distinct at temperature 1.
Successor lists have K = 8 entries: 4 arrival outcomes (none, lane 0, 1, 2) times the
action's success / failure; impossible entries carry probability 0.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from bcirl.models import Demonstrations, Features, InputError, TabularMDP
from bcirl.models import _validation as v

from .gridworld import expert_demonstrations

__all__ = [
    "HIGHWAY_ACTIONS",
    "HIGHWAY_FEATURES",
    "DRIVERS",
    "ChoiKimTask",
    "highway_state",
    "choi_kim_mdp",
    "choi_kim_task",
    "highway_state_features",
]

HIGHWAY_ACTIONS = ("noop", "left", "right", "faster", "slower")
HIGHWAY_FEATURES = ("collision", "lane0", "lane1", "lane2", "slow", "fast")
DRIVERS = ("fast", "safe", "demolition")

NUM_SPEEDS, NUM_LANES, NUM_CELLS = 2, 3, 8
NUM_STATES = NUM_SPEEDS * NUM_LANES * NUM_CELLS**NUM_LANES  # 3072
APPEAR = np.array([0.4, 0.6, 0.8])        # P(a car appears) per empty lane
LANE_SUCCESS = np.array([1.0, 0.4])       # P(lane change succeeds) by current speed
SPEED_SUCCESS = np.array([1.0, 0.8])      # P(speed change succeeds) by current speed
COLLISION_CELLS = (4, 5, 6)
_DRIVER_WEIGHTS = np.array([[-1.0, 0, 0, 0, 0, 0.1],    # fast
                            [-1.0, 0, 0, 0.1, 0, 0],    # safe
                            [1.0, 0, 0, 0, 0, 0.1]])    # demolition
_START = (0, 1, (0, 0, 0))


def highway_state(speed, lane, y0, y1, y2):
    """State index of `(speed, lane, y0, y1, y2)` (arrays broadcast)."""
    return (((np.asarray(speed) * NUM_LANES + lane) * NUM_CELLS + y0) * NUM_CELLS
            + y1) * NUM_CELLS + y2


def _decode(states: np.ndarray):
    """`(speed (S,), lane (S,), cars (S, 3))` of state indices `(S,)`."""
    rest, y2 = np.divmod(states, NUM_CELLS)
    rest, y1 = np.divmod(rest, NUM_CELLS)
    rest, y0 = np.divmod(rest, NUM_CELLS)
    speed, lane = np.divmod(rest, NUM_LANES)
    return speed, lane, np.stack([y0, y1, y2], axis=1)


def _arrivals(cars: np.ndarray, speed: np.ndarray):
    """The 4 traffic outcomes of each state: `cars' (S, 4, 3)` and their probabilities `(S, 4)`.

    Outcome 0: no new car; outcome 1 + j: a new car at cell 1 of lane j (probability 0 unless
    lane j is empty).
    """
    empty = cars == 0                                             # (S, 3)
    moved = np.where(empty, 0, cars + (speed[:, None] + 1))       # cars move by speed + 1
    moved = np.where(moved >= NUM_CELLS, 0, moved)                # and leave past the end
    stay_empty = np.where(empty, 1.0 - APPEAR, 1.0)               # (S, 3)
    others = np.prod(stay_empty, axis=1, keepdims=True) / stay_empty
    single = np.where(empty, APPEAR * others, 0.0)                # (S, 3): only lane j arrives
    probs = np.concatenate([1.0 - single.sum(axis=1, keepdims=True), single], axis=1)
    outcomes = np.repeat(moved[:, None, :], 4, axis=1)            # (S, 4, 3)
    lanes = np.arange(NUM_LANES)
    outcomes[:, 1 + lanes, lanes] = np.where(empty, 1, outcomes[:, 1 + lanes, lanes])
    return outcomes, probs


def _ego_moves(speed: np.ndarray, lane: np.ndarray):
    """Intended `(speed', lane') (S, 5)` per action and the success probability `(S, 5)`."""
    top_speed, top_lane = NUM_SPEEDS - 1, NUM_LANES - 1
    new_speed = np.stack([speed, speed, speed, np.minimum(speed + 1, top_speed),
                          np.maximum(speed - 1, 0)], axis=1)
    new_lane = np.stack([lane, np.maximum(lane - 1, 0), np.minimum(lane + 1, top_lane),
                         lane, lane], axis=1)
    lane_ok, speed_ok = LANE_SUCCESS[speed], SPEED_SUCCESS[speed]
    success = np.stack([np.ones_like(lane_ok), lane_ok, lane_ok, speed_ok, speed_ok], axis=1)
    return new_speed, new_lane, success


def choi_kim_mdp(horizon: int = 40) -> TabularMDP:
    """The 3072-state highway as a finite-horizon `TabularMDP` with `(S, 5, 8)` successors.

    Successor `k = 2 * outcome + failed`: traffic outcome (none, arrival in lane 0, 1, 2),
    then whether the ego's action failed (ego keeps its speed and lane).

    Raises:
        InputError: `horizon` not a positive integer.
    """
    horizon = v.positive_int("horizon", horizon, cap=v.MAX_HORIZON)
    states = np.arange(NUM_STATES)
    speed, lane, cars = _decode(states)
    outcomes, out_probs = _arrivals(cars, speed)                  # (S, 4, 3), (S, 4)
    new_speed, new_lane, success = _ego_moves(speed, lane)        # (S, 5) each
    ok = highway_state(new_speed[:, :, None], new_lane[:, :, None], outcomes[:, None, :, 0],
                       outcomes[:, None, :, 1], outcomes[:, None, :, 2])   # (S, 5, 4)
    failed = highway_state(speed[:, None, None], lane[:, None, None], outcomes[:, None, :, 0],
                           outcomes[:, None, :, 1], outcomes[:, None, :, 2])  # (S, 1, 4)
    failed = np.broadcast_to(failed, ok.shape)
    next_states = np.stack([ok, failed], axis=-1).reshape(NUM_STATES, 5, 8)
    p_ok = out_probs[:, None, :] * success[:, :, None]            # (S, 5, 4)
    p_fail = out_probs[:, None, :] * (1.0 - success[:, :, None])
    next_probs = np.stack([p_ok, p_fail], axis=-1).reshape(NUM_STATES, 5, 8)
    initial = np.zeros(NUM_STATES)
    initial[highway_state(_START[0], _START[1], *_START[2])] = 1.0
    return TabularMDP(next_states.astype(np.int32), next_probs, initial,
                      np.zeros(NUM_STATES, bool), horizon)


def highway_state_features() -> np.ndarray:
    """`(S, 6)` state features: collision, lane one-hot, speed one-hot."""
    speed, lane, cars = _decode(np.arange(NUM_STATES))
    ahead = cars[np.arange(NUM_STATES), lane]                     # the car in the ego's lane
    collision = np.isin(ahead, COLLISION_CELLS).astype(float)
    return np.concatenate([collision[:, None], np.eye(NUM_LANES)[lane],
                           np.eye(NUM_SPEEDS)[speed]], axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class ChoiKimTask:
    """The Choi & Kim highway with its three drivers.

    Attributes:
        mdp: the 3072-state MDP.
        features: `(S, 5, 6)` features (`HIGHWAY_FEATURES`).
        true_weights: `(3, 6)` driver weights, rows in `driver_names` order.
        driver_names: `("fast", "safe", "demolition")`.
    """

    mdp: TabularMDP
    features: Features
    true_weights: np.ndarray
    driver_names: tuple[str, ...] = DRIVERS

    def demonstrations(self, key: jax.Array, num_demos: int, driver: int,
                       temperature: float = 1.0, length: int | None = None) -> Demonstrations:
        """`num_demos` soft-optimal demonstrations of driver `driver` (an index)."""
        if not isinstance(driver, (int, np.integer)) or not 0 <= driver < len(self.driver_names):
            raise InputError(f"driver must be an index in 0..{len(self.driver_names) - 1} "
                             f"({', '.join(self.driver_names)}), got {driver!r}")
        reward = np.asarray(self.features.values) @ self.true_weights[driver]   # (S, A)
        return expert_demonstrations(key, self.mdp, reward, num_demos, temperature, length)

    def labelled_demonstrations(self, key: jax.Array, per_driver: int,
                                temperature: float = 1.0,
                                length: int | None = None) -> tuple[Demonstrations, np.ndarray]:
        """`per_driver` demonstrations of every driver, concatenated, with their labels.

        Driver d's demonstrations come from `fold_in(key, d)`, as in
        `GridTask.labelled_demonstrations`.

        Returns:
            `(demos, labels)`: `3 * per_driver` demonstrations, driver by driver, and
            `labels (3 * per_driver,)` the driver index of each.

        Raises:
            InputError: `per_driver` not a positive integer.
        """
        per_driver = v.positive_int("per_driver", per_driver)
        parts = [self.demonstrations(jax.random.fold_in(key, d), per_driver, d,
                                     temperature, length)
                 for d in range(len(self.driver_names))]
        labels = np.repeat(np.arange(len(self.driver_names)), per_driver)
        return Demonstrations.concatenate(parts), labels


def choi_kim_task(horizon: int = 40, reward_scale: float = 10.0) -> ChoiKimTask:
    """The Choi & Kim (2012) highway benchmark: MDP, features and the three drivers.

    Args:
        horizon: finite horizon T of the MDP (and the default demonstration length).
        reward_scale: multiplies the source's driver weights (collision +-1, preference 0.1).

    Returns:
        `ChoiKimTask` with `true_weights (3, 6) = reward_scale * source weights`.

    Raises:
        InputError: `horizon` not a positive integer, `reward_scale` not a positive number.
    """
    reward_scale = v.real_scalar("reward_scale", reward_scale, low=0.0,
                                 expected="be a positive finite number")
    mdp = choi_kim_mdp(horizon)
    features = Features.from_state(highway_state_features(), mdp.num_actions, HIGHWAY_FEATURES)
    return ChoiKimTask(mdp, features, reward_scale * _DRIVER_WEIGHTS)
