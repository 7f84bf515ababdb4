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
step of the target in the 1 s between decisions; measured: 0 of the 2,622 transitions of the
embedded run went elsewhere, `report["outside_neighbourhood"]`); the traffic part of the next state
(headway, free sides, crashing) is what the simulator decides. It is estimated from
observed transitions as the posterior mean of a Dirichlet over the *neighbourhood* of
`(s, a)`: the nominal lane and speed with every traffic outcome, and the crash; the base
measure is pooled (below) or uniform over it (`pooled=False`), the total pseudo-count
`smoothing`. Anything observed outside
the neighbourhood is kept as an extra successor and counted in the estimate's report.
Stored sparse: K = 21 (5 headway bins x 4 side flags + the crash) plus any extras.

No-op actions (`estimate_mdp(no_ops=...)`). SLOWER at the lowest target
speed, FASTER at the top one, LANE_LEFT in the left-most lane and LANE_RIGHT in the right-most
change nothing in highway-env (`MDPVehicle.act` clips the speed index, the one nearest the
current speed plus or minus one, and the target lane), so they are IDLE there: their
transitions are one estimate, from the pooled counts of all of them, and with IDLE's features
(`features`) they are exact duplicates, between which no reward can prefer. Estimated apart,
the duplicates differed by sampling noise, and a reward could exploit that noise: the
evasive drivers brake (SLOWER at the lowest speed: IDLE in effect) when held up, and on
development seeds 1 and 2 EM split them into two clusters by how often they did (ARI over
aggressive vs evasive 0.807 and 0.869). With each duplicate given IDLE's estimate (a probe on
the stored data sets, without re-pooling the counts), seed 2 gave 1.000 and seed 1 kept the
evasive drivers together but put 6 aggressive ones with the *neither* drivers (0.783);
seeds 0 and 3 stayed at 1.000.

Tied (`no_ops="tie"`), the duplicates are still separate actions, so the soft value of a
state counts IDLE once per copy: an entropy bonus of log 2 at an edge and log 3 at a corner
that no reward asked for, and that the rewards' lane and speed weights then absorb.
Masked (`no_ops="mask"`, the default), the MDP's `action_mask` makes them unavailable
(`available_actions`; in the crashed state only IDLE is left), the recorded demonstrations
take IDLE instead (`to_available`: the same move), and every state's policy is over its
distinct moves. `"separate"` estimates every action from its own counts.

Pooling (`estimate_mdp(pooled=True)`, the default). Most `(s, a)` pairs are seen a few
times or never, so a uniform base measure makes every untried action as likely to crash as
any other (1/21): a lane change into a blocked side then looks no worse than one into a free
side, and waiting for a gap is not rational. The pooled estimate is a two-level Dirichlet
(a back-off): the base measure of `(s, a)` is the posterior mean of its *class*, the pairs
that share the action, the headway bin, both side flags and whether the lane change moves
(pooled over lanes and speeds), over the 21 relative outcomes, masked to the outcomes the
pair can have. Measured in the rollouts of development seeds 1-3 (2,600 transitions each):
a lane change into a blocked side crashed on 14 of 65, 13 of 57 and 16 of 64 tries, into a
free side on 1 of 252, 2 of 309 and 0 of 316, IDLE in the shortest headway bin on 13 of 75.
Estimated on one seed and scored on another (6 ordered pairs), the pooled estimate (pseudo-
count 3) predicts the held-out transitions at -1.242 nats each against the uniform one's
-1.380 (at its best pseudo-count, 1), and their crashes at -0.046 against -0.058 nats; its
mean P(crash) over the blocked changes is 0.155 (uniform: 0.089), over the free ones 0.040
(0.063).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bcirl.models import Features, InputError, TabularMDP
from bcirl.models._validation import one_of, real_scalar

from .drivers import side_is_safe
from .simulator import FASTER, FIELD, IDLE, LANE_LEFT, LANE_RIGHT, SLOWER, SimulatorConfig

__all__ = [
    "HEADWAY_EDGES",
    "FEATURE_NAMES",
    "Abstraction",
    "TransitionCounts",
]

#: headway bins (s): < 0.75, 0.75-1.5, 1.5-2.5, 2.5-4, >= 4 or free.
HEADWAY_EDGES = (0.75, 1.5, 2.5, 4.0)
FEATURE_NAMES = ("speed", "speed_squared", "headway", "lane_change", "right_lane", "collision")


NO_OPS = ("mask", "tie", "separate")


def check_estimate_options(smoothing, pooled, no_ops="mask") -> None:
    """Refuse a smoothing that is not a finite number > 0, a `pooled` that is not a bool
    (a string such as "False" would read as true) and a `no_ops` not in `NO_OPS`."""
    real_scalar("smoothing", smoothing, low=0.0, expected="be a finite number > 0")
    if not isinstance(pooled, (bool, np.bool_)):
        raise InputError(f"pooled must be True or False, got {pooled!r}")
    one_of("no_ops", no_ops, NO_OPS)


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
        """Reward features `(S, A, 6)`: `FEATURE_NAMES`, each in [0, 1].

        speed: target-speed index / (speeds - 1); speed_squared: its square (with both, a
        reward can peak at a middle speed, as the *neither* drivers' does); headway: bin /
        (bins - 1) (1 = free road);
        lane_change: the action moves the target lane; right_lane: lane / (lanes - 1);
        collision: the crashed state. The crashed state has only the collision feature.
        """
        s = np.arange(self.num_states - 1)
        lane, speed, headway, _, _ = self.decode(s)
        values = np.zeros((self.num_states, num_actions, len(FEATURE_NAMES)))
        column = {name: i for i, name in enumerate(FEATURE_NAMES)}
        normalised_speed = (speed / (self.speeds - 1))[:, None]
        values[:-1, :, column["speed"]] = normalised_speed
        values[:-1, :, column["speed_squared"]] = normalised_speed ** 2
        values[:-1, :, column["headway"]] = (headway / (self.headways - 1))[:, None]
        for a in range(num_actions):
            next_lane, _ = self.nominal(s, np.full_like(s, a))
            values[:-1, a, column["lane_change"]] = next_lane != lane
        values[:-1, :, column["right_lane"]] = (lane / (self.lanes - 1))[:, None]
        values[-1, :, column["collision"]] = 1.0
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

    def pooling_classes(self, num_actions: int = 5) -> np.ndarray:
        """`(S - 1, A)` the pooling class of every non-crashed `(s, a)`: one id per
        (action, headway, left_free, right_free, whether the target lane changes)."""
        s = np.arange(self.num_states - 1)[:, None]
        a = np.arange(num_actions)[None, :]
        lane, _, headway, left, right = self.decode(s)
        moved = self.nominal(np.broadcast_to(s, (s.size, num_actions)),
                             np.broadcast_to(a, (s.size, num_actions)))[0] != lane
        return (((a * self.headways + headway) * 2 + left) * 2 + right) * 2 + moved

    def no_ops(self, num_actions: int = 5) -> np.ndarray:
        """`(S, A)` bool: the actions other than IDLE that change neither the target lane nor
        the target speed of a non-crashed state (module docstring): IDLE in effect."""
        s = np.arange(self.num_states - 1)[:, None]
        a = np.broadcast_to(np.arange(num_actions)[None, :], (s.size, num_actions))
        lane, speed = self.nominal(np.broadcast_to(s, a.shape), a)
        idle_lane, idle_speed = self.nominal(s, np.full_like(s, IDLE))
        out = np.zeros((self.num_states, num_actions), bool)
        out[:-1] = (lane == idle_lane) & (speed == idle_speed) & (a != IDLE)
        return out

    def available_actions(self, num_actions: int = 5) -> np.ndarray:
        """`(S, A)` bool: the actions that are not no-ops (`no_ops`); in the crashed state,
        where every action is the same (absorbing), IDLE alone."""
        out = ~self.no_ops(num_actions)
        out[self.crashed] = np.arange(num_actions) == IDLE
        return out

    def to_available(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """`actions` with each no-op replaced by IDLE (the same move; `states` and `actions`
        of one shape, states in range)."""
        available = self.available_actions()
        states, actions = np.asarray(states), np.asarray(actions)
        return np.where(available[states, actions], actions, IDLE).astype(actions.dtype)

    def estimate_mdp(self, counts: TransitionCounts, horizon: int, *, smoothing: float = 3.0,
                     pooled: bool = True, no_ops: str = "mask",
                     num_actions: int = 5) -> tuple[TabularMDP, dict]:
        """The MDP whose transitions are the Dirichlet posterior means given `counts`:
        `p(s' | s, a) = (n(s, a, s') + smoothing * base(s')) / (n(s, a) + smoothing)` over the
        neighbourhood (`neighbourhood`), plus any observed successor outside it.

        The base measure is uniform over the neighbourhood (`pooled=False`) or, pooled, the
        class posterior mean `q_g(o) = (m_g(o) + smoothing / K) / (m_g + smoothing)` of the
        pair's class `g` (`pooling_classes`) over the K = 21 relative outcomes `o`, `m_g` the
        class's counts in the neighbourhood's slots, restricted to the pair's possible
        outcomes and renormalised (see the module docstring). An approximation: the class
        estimate is plugged in (empirical Bayes), not integrated over, and a pair's own
        counts are in its class's too (as in a back-off estimate).

        Args:
            counts: observed transitions (the crashed state's are ignored: absorbing).
            horizon: the episode length in steps.
            smoothing: total Dirichlet pseudo-count per `(s, a)`, and per class (finite,
                > 0; the default 3 is `generate_highway`'s, see there).
            pooled: the class base measure (default) or the uniform one.
            no_ops: "mask" (default): estimate each state's no-op actions (`no_ops`) and IDLE
                as one action from their pooled counts and make the no-ops unavailable
                (`available_actions`, the MDP's `action_mask`); "tie": the same estimate, the
                no-ops kept as exact duplicates of IDLE; "separate": each from its own counts
                (module docstring).

        Returns:
            (mdp, report): `report` holds `transitions` (M), `pooled`, `no_ops`,
            `no_op_pairs_as_idle` (the no-ops given IDLE's estimate, masked or tied;
            0 when estimated apart), `pairs_observed` (how many
            `(s, a)` were seen at least once; tied or masked, a no-op's transitions count as
            IDLE's, so the no-ops read as unseen), `outside_neighbourhood` (observed
            transitions the neighbourhood did not predict; they are kept as extra successors).

        Raises:
            InputError: a smoothing that is not a finite number > 0, `pooled` not a bool,
                `no_ops` not one of the three.
        """
        check_estimate_options(smoothing, pooled, no_ops)
        S, A = self.num_states, num_actions
        keep = counts.states != self.crashed
        table = np.zeros((S, A, S))
        np.add.at(table, (counts.states[keep], counts.actions[keep], counts.next_states[keep]),
                  1.0)
        no_op = self.no_ops(A) if no_ops != "separate" else np.zeros((S, A), bool)
        # A no-op's transitions count as IDLE's (once, so that the pooling classes count each
        # transition once); the duplicates copy IDLE's estimate below.
        table[:, IDLE] += (table * no_op[..., None]).sum(1)
        table[no_op] = 0.0
        succ, base = self.neighbourhood(num_actions)
        slots = succ.shape[-1]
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
        if pooled:
            base = self._pooled_base(n[..., :slots], base[..., :slots] > 0, smoothing)
            base = np.concatenate([base, np.zeros((S, A, width))], -1)
        total = table.sum(-1, keepdims=True)
        probs = (n + smoothing * base) / (total + smoothing)
        probs[self.crashed] = base[self.crashed]
        states, actions = np.nonzero(no_op)
        succ[states, actions] = succ[states, IDLE]
        probs[states, actions] = probs[states, IDLE]
        initial = np.bincount(counts.starts, minlength=S).astype(float)
        feasible = self.feasible()
        initial[feasible] += 1.0 / feasible.sum()  # every start that can occur stays possible
        initial /= initial.sum()
        terminal = np.zeros(S, bool)
        terminal[self.crashed] = True
        mdp = TabularMDP(succ, probs, initial, terminal, horizon=horizon,
                         action_mask=self.available_actions(A) if no_ops == "mask" else None)
        report = {"transitions": int(keep.sum()), "pooled": bool(pooled), "no_ops": no_ops,
                  "no_op_pairs_as_idle": int(no_op.sum()),
                  "pairs_observed": int((total[:-1] > 0).sum()),
                  "outside_neighbourhood": int(extra.sum())}
        return mdp, report

    def _pooled_base(self, slot_counts: np.ndarray, possible: np.ndarray,
                     smoothing: float) -> np.ndarray:
        """`(S, A, K)` each pair's class posterior mean over its possible slots.

        Args:
            slot_counts: `(S, A, K)` observed counts in the neighbourhood's slots.
            possible: `(S, A, K)` the slots each pair can reach (base mass > 0).
        """
        S, A, K = slot_counts.shape
        classes = self.pooling_classes(A)
        pooled = np.zeros((int(classes.max()) + 1, K))
        np.add.at(pooled, classes, slot_counts[:-1])
        class_mean = (pooled + smoothing / K) / (pooled.sum(-1, keepdims=True) + smoothing)
        base = np.zeros((S, A, K))
        base[:-1] = class_mean[classes] * possible[:-1]
        base[:-1] /= base[:-1].sum(-1, keepdims=True)
        base[-1] = possible[-1]  # the crashed state's only successor: itself
        return base
