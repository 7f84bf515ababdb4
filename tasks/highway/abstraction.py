"""The tabular abstraction of highway driving: states, reward features and transitions
estimated from simulator rollouts.

A state is `(lane, speed, headway, left_free, right_free)` or the absorbing *crashed*
state (the last index, terminal):

- `lane`: the ego's target lane (0 = left-most), `speed`: its target-speed index; both are
  set by the meta-actions, so their next values are known from the action (`nominal`).
- `headway`: the time gap to the car ahead in that lane, binned by `HEADWAY_EDGES` seconds;
  the last bin also holds "nobody within view".
- `left_free`, `right_free`: whether a lane change that way is safe
  (`drivers.side_is_safe`).

S = lanes * speeds * (len(HEADWAY_EDGES) + 1) * 2 * 2 + 1 (301 for 3 lanes, 5 speeds).

Transitions. The meta-action sets the next (lane, speed) (highway-env's FASTER / SLOWER step
from the index nearest the *current* speed, which its speed controller brings within half a
step of the target in the 1 s between decisions; measured: 0 of the 2,639 transitions of the
embedded run went elsewhere, `report["outside_neighbourhood"]`); the traffic part of the next state
(headway, free sides, crashing) is what the simulator decides. It is estimated from
observed transitions as the posterior mean of a Dirichlet over the *neighbourhood* of
`(s, a)`: the nominal lane and speed with every traffic outcome, and the crash; the base
measure is uniform over it, the total pseudo-count `smoothing`. Anything observed outside
the neighbourhood is kept as an extra successor and counted in the estimate's report.
Stored sparse: K = 21 (5 headway bins x 4 side flags + the crash) plus any extras.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bcirl.models import Features, InputError, TabularMDP

from .drivers import side_is_safe
from .simulator import FASTER, FIELD, LANE_LEFT, LANE_RIGHT, SLOWER, SimulatorConfig

__all__ = [
    "HEADWAY_EDGES",
    "FEATURE_NAMES",
    "Abstraction",
    "TransitionCounts",
]

#: headway bins (s): < 0.75, 0.75-1.5, 1.5-2.5, 2.5-4, >= 4 or free.
HEADWAY_EDGES = (0.75, 1.5, 2.5, 4.0)
FEATURE_NAMES = ("speed", "headway", "lane_change", "right_lane", "collision")


class TransitionCounts(NamedTuple):
    """Observed abstract transitions.

    Attributes:
        states, actions, next_states: `(M,)` int arrays, one entry per observed step.
        starts: `(E,)` the first abstract state of each episode.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    starts: np.ndarray


class Abstraction(NamedTuple):
    """The state space for one simulator set-up.

    Attributes:
        lanes, speeds: the simulator's lanes and target speeds.
        view_range: gaps at or beyond this (m) read as a free road.
        headways: headway bins (`len(HEADWAY_EDGES) + 1`).
    """

    lanes: int
    speeds: int
    view_range: float = 100.0
    headways: int = len(HEADWAY_EDGES) + 1

    @classmethod
    def for_config(cls, config: SimulatorConfig) -> Abstraction:
        return cls(config.lanes, len(config.target_speeds), config.view_range)

    @property
    def num_states(self) -> int:
        return self.lanes * self.speeds * self.headways * 4 + 1

    @property
    def crashed(self) -> int:
        """The index of the absorbing crashed state."""
        return self.num_states - 1

    def encode(self, lane, speed, headway, left_free, right_free) -> np.ndarray:
        """State indices of the (broadcast) components."""
        return (((np.asarray(lane) * self.speeds + speed) * self.headways + headway) * 2
                + left_free) * 2 + right_free

    def decode(self, states) -> tuple[np.ndarray, ...]:
        """`(lane, speed, headway, left_free, right_free)` of non-crashed states."""
        s = np.asarray(states)
        right_free, s = s % 2, s // 2
        left_free, s = s % 2, s // 2
        headway, s = s % self.headways, s // self.headways
        speed, lane = s % self.speeds, s // self.speeds
        return lane, speed, headway, left_free, right_free

    def state_of(self, view: np.ndarray) -> int:
        """The abstract state of one driver view (`(len(VIEW_FIELDS),)`)."""
        if view[FIELD["crashed"]] > 0.5:
            return self.crashed
        speed = max(view[FIELD["speed"]], 1.0)
        gap = view[FIELD["front_gap"]]
        free_road = gap >= self.view_range
        headway = self.headways - 1 if free_road else int(np.digitize(gap / speed,
                                                                      HEADWAY_EDGES))
        lane = int(np.clip(view[FIELD["lane"]], 0, self.lanes - 1))
        index = int(np.clip(view[FIELD["speed_index"]], 0, self.speeds - 1))
        return int(self.encode(lane, index, headway, int(side_is_safe(view, "left")),
                               int(side_is_safe(view, "right"))))

    def feasible(self) -> np.ndarray:
        """`(S,)` whether a state can occur: not crashed, and no free side beyond the road's
        edge (left of lane 0, right of the last lane)."""
        lane, _, _, left, right = self.decode(np.arange(self.num_states))
        ok = ((left == 0) | (lane > 0)) & ((right == 0) | (lane < self.lanes - 1))
        ok[self.crashed] = False
        return ok

    def nominal(self, states, actions) -> tuple[np.ndarray, np.ndarray]:
        """The next (lane, speed index) the meta-action sets, for non-crashed states."""
        lane, speed, *_ = self.decode(states)
        actions = np.asarray(actions)
        lane = np.where(actions == LANE_LEFT, np.maximum(lane - 1, 0),
                        np.where(actions == LANE_RIGHT, np.minimum(lane + 1, self.lanes - 1),
                                 lane))
        speed = np.where(actions == FASTER, np.minimum(speed + 1, self.speeds - 1),
                         np.where(actions == SLOWER, np.maximum(speed - 1, 0), speed))
        return lane, speed

    def features(self, num_actions: int = 5) -> Features:
        """Reward features `(S, A, 5)`: `FEATURE_NAMES`, each in [0, 1].

        speed: target-speed index / (speeds - 1); headway: bin / (bins - 1) (1 = free road);
        lane_change: the action moves the target lane; right_lane: lane / (lanes - 1);
        collision: the crashed state. The crashed state has only the collision feature.
        """
        s = np.arange(self.num_states - 1)
        lane, speed, headway, _, _ = self.decode(s)
        values = np.zeros((self.num_states, num_actions, len(FEATURE_NAMES)))
        values[:-1, :, 0] = (speed / (self.speeds - 1))[:, None]
        values[:-1, :, 1] = (headway / (self.headways - 1))[:, None]
        for a in range(num_actions):
            next_lane, _ = self.nominal(s, np.full_like(s, a))
            values[:-1, a, 2] = next_lane != lane
        values[:-1, :, 3] = (lane / (self.lanes - 1))[:, None]
        values[-1, :, 4] = 1.0
        return Features(values, FEATURE_NAMES)

    def neighbourhood(self, num_actions: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Every `(s, a)`'s possible successors and the Dirichlet base measure over them.

        Slots: the nominal (lane, speed) with every `(headway, left_free, right_free)`, then
        the crash; a free side beyond the road's edge cannot occur and has base mass 0; the
        rest share it equally. The crashed state's only successor is itself.

        Returns:
            `(successors (S, A, 4 * headways + 1) int32, base (S, A, same) float)`.
        """
        s = np.arange(self.num_states - 1)[:, None]
        a = np.arange(num_actions)[None, :]
        lane, speed = self.nominal(np.broadcast_to(s, (s.size, num_actions)),
                                   np.broadcast_to(a, (s.size, num_actions)))
        h, left, right = (x.reshape(-1) for x in np.meshgrid(
            np.arange(self.headways), np.arange(2), np.arange(2), indexing="ij"))
        lane, speed = lane[..., None], speed[..., None]
        valid = ((left == 0) | (lane > 0)) & ((right == 0) | (lane < self.lanes - 1))
        succ = np.where(valid, self.encode(lane, speed, h, left, right), self.crashed)
        valid = np.concatenate([valid, np.ones_like(valid[..., :1])], -1)  # the crash
        succ = np.concatenate([succ, np.full_like(succ[..., :1], self.crashed)], -1)
        base = valid / valid.sum(-1, keepdims=True)
        crashed_succ = np.full((1, num_actions, succ.shape[-1]), self.crashed)
        crashed_base = np.zeros((1, num_actions, succ.shape[-1]))
        crashed_base[..., -1] = 1.0
        return (np.concatenate([succ, crashed_succ]).astype(np.int32),
                np.concatenate([base, crashed_base]))

    def estimate_mdp(self, counts: TransitionCounts, horizon: int, *, smoothing: float = 1.0,
                     num_actions: int = 5) -> tuple[TabularMDP, dict]:
        """The MDP whose transitions are the Dirichlet posterior means given `counts`:
        `p(s' | s, a) = (n(s, a, s') + smoothing * base(s')) / (n(s, a) + smoothing)` over the
        neighbourhood (`neighbourhood`), plus any observed successor outside it.

        Args:
            counts: observed transitions (the crashed state's are ignored: absorbing).
            horizon: the episode length in steps.
            smoothing: total Dirichlet pseudo-count per `(s, a)` (> 0).

        Returns:
            (mdp, report): `report` holds `transitions` (M), `pairs_observed` (how many
            `(s, a)` were seen at least once), `outside_neighbourhood` (observed transitions
            the neighbourhood did not predict; they are kept as extra successors).
        """
        if not smoothing > 0:
            raise InputError(f"smoothing must be > 0, got {smoothing}")
        S, A = self.num_states, num_actions
        keep = counts.states != self.crashed
        table = np.zeros((S, A, S))
        np.add.at(table, (counts.states[keep], counts.actions[keep], counts.next_states[keep]),
                  1.0)
        succ, base = self.neighbourhood(num_actions)
        in_slots = np.zeros((S, A, S), bool)
        rows, cols = np.indices(succ.shape[:2])
        np.logical_or.at(in_slots, (rows[..., None], cols[..., None], succ), base > 0)
        extra = table * ~in_slots  # observed where no slot was predicted (kept, reported)
        width = int((extra > 0).sum(-1).max())
        if width:
            order = np.argsort(-extra, axis=-1, kind="stable")[..., :width]
            extra_succ = order.astype(np.int32)
            succ = np.concatenate([succ, extra_succ], -1)
            base = np.concatenate([base, np.zeros(extra_succ.shape)], -1)
        n = np.take_along_axis(table, succ, -1) * (base > 0)
        if width:
            n[..., -width:] = np.take_along_axis(extra, succ[..., -width:], -1)
        total = table.sum(-1, keepdims=True)
        probs = (n + smoothing * base) / (total + smoothing)
        probs[self.crashed] = base[self.crashed]
        initial = np.bincount(counts.starts, minlength=S).astype(float)
        feasible = self.feasible()
        initial[feasible] += 1.0 / feasible.sum()  # every start that can occur stays possible
        initial /= initial.sum()
        terminal = np.zeros(S, bool)
        terminal[self.crashed] = True
        mdp = TabularMDP(succ, probs, initial, terminal, horizon=horizon)
        report = {"transitions": int(keep.sum()),
                  "pairs_observed": int((total[:-1] > 0).sum()),
                  "outside_neighbourhood": int(extra.sum())}
        return mdp, report
