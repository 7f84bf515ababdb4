"""Scripted highway drivers: *aggressive*, *evasive* and a noisy *neither* group.

Each driver reads the driver view of `simulator.VIEW_FIELDS` and picks one of highway-env's
meta-actions. A driver is a `DriverStyle` (drawn per episode from its behaviour's ranges, so
two aggressive drivers differ) plus one shared decision rule, `drive`:

1. **Safety first**, for every style and never overridden by noise: when the gap to the
   car ahead is shorter than the distance needed to match its speed (`safe_distance`),
   brake (an aggressive driver swerves instead when a side lane is safe).
2. Behaviour: keep at least the style's time headway, overtake a slower car ahead when the
   style overtakes and a side lane is safe (a keep-right style moves right instead of braking
   when that lane is safe), track the style's target speed, move right when the style keeps
   right, yield (move right) to a car closing from behind when it yields.
3. Noise: with the style's probability the action is replaced by a random one that rule 1
   allows (FASTER and lane changes only where they are safe).

*aggressive*: the top speed, headway ~0.9 s, overtakes, weaves, 5 % random actions.
*evasive*: the lowest speed, headway ~3.2 s, keeps right and yields, 5 % random speed
actions (no random lane changes: without them EM's aggressive-vs-evasive ARI on development
seeds 1-3 rose from 0.74 / 0.68 / 0.81 to 0.81 / 0.76 / 1.00, at DP concentration 1).
*neither*: a lane-keeper at the traffic's speed (the middle target speed) with a ~2 s headway
and 30 % random speed actions.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bcirl.models import InputError

from .simulator import FASTER, FIELD, IDLE, LANE_LEFT, LANE_RIGHT, SLOWER

__all__ = ["BEHAVIOURS", "DriverStyle", "draw_style", "drive", "safe_distance", "side_is_safe"]

#: the demonstrators' behaviours; a demonstration's label is its index here.
BEHAVIOURS = ("aggressive", "evasive", "neither")

#: rule 1: brake when the gap to the car ahead is below `safe_distance` of the closing
#: speed: a standstill margin, one decision step of reaction, and the braking distance at
#: the deceleration one SLOWER a step gives (5 m/s per 1 s step with the default target
#: speeds; 4 m/s^2 keeps a margin).
SAFE_GAP = 10.0
REACTION = 1.0
BRAKING = 4.0


class DriverStyle(NamedTuple):
    """One driver's parameters (fixed for an episode).

    Attributes:
        target_speed: index into the simulator's target speeds.
        headway: the time headway (s) it keeps to the car ahead.
        overtake: probability of overtaking when held up by a slower car.
        weave: probability per step of a lane change when one is safe, unprompted.
        keep_right: probability per step of moving right when that lane is safe.
        yields: whether it moves right for a car closing from behind.
        noise: probability per step of a random (safe) action instead of the rule's.
        lane_noise: whether those random actions include lane changes.
        speed_step: the spacing of the simulator's target speeds (m/s): what one FASTER adds.
    """

    target_speed: int
    headway: float
    overtake: float
    weave: float
    keep_right: float
    yields: bool
    noise: float
    lane_noise: bool
    speed_step: float


def draw_style(rng: np.random.Generator, behaviour: str, target_speeds) -> DriverStyle:
    """A driver of `behaviour` (one of `BEHAVIOURS`), its parameters drawn with `rng`.

    Args:
        rng: the driver's random stream.
        behaviour: aggressive, evasive or neither.
        target_speeds: the simulator's target speeds (uniformly spaced, increasing).

    The ranges are narrow on purpose: the drivers of one behaviour share one reward (up to
    the noise of their actions), so a clustering of them has a right answer.

    Raises:
        InputError: an unknown behaviour.
    """
    speeds = np.asarray(target_speeds, float)
    num_speeds, step = speeds.size, float(speeds[1] - speeds[0])
    top = num_speeds - 1
    if behaviour == "aggressive":
        return DriverStyle(target_speed=top, headway=float(rng.uniform(0.8, 1.0)),
                           overtake=0.9, weave=0.1, keep_right=0.0, yields=False,
                           noise=0.05, lane_noise=True, speed_step=step)
    if behaviour == "evasive":
        return DriverStyle(target_speed=0, headway=float(rng.uniform(3.0, 3.5)), overtake=0.0,
                           weave=0.0, keep_right=0.8, yields=True, noise=0.05,
                           lane_noise=False, speed_step=step)
    if behaviour == "neither":
        return DriverStyle(target_speed=num_speeds // 2, headway=float(rng.uniform(1.8, 2.2)),
                           overtake=0.0, weave=0.0, keep_right=0.0, yields=False, noise=0.3,
                           lane_noise=False, speed_step=step)
    raise InputError(f"unknown behaviour {behaviour!r}; expected one of {BEHAVIOURS}")


def safe_distance(closing_speed: float) -> float:
    """The gap (m) needed to close at `closing_speed` (m/s) without colliding: standstill
    margin + reaction distance + braking distance."""
    closing = max(closing_speed, 0.0)
    return SAFE_GAP + REACTION * closing + closing**2 / (2 * BRAKING)


def _ttc(gap: float, closing_speed: float) -> float:
    """Time to collision (s) at the current speeds; infinite when not closing."""
    return gap / closing_speed if closing_speed > 1e-6 else np.inf


def side_is_safe(view: np.ndarray, side: str) -> bool:
    """Whether moving into the `side` ("left"/"right") lane is safe: the lane exists and
    the gaps to the cars ahead and behind there are at least `safe_distance` of their
    closing speeds (and 15 m ahead, 10 m behind, or 0.6 s of the ego's speed ahead)."""
    if view[FIELD[f"{side}_exists"]] < 0.5:
        return False
    speed = view[FIELD["speed"]]
    front_gap, front_speed = view[FIELD[f"{side}_front_gap"]], view[FIELD[f"{side}_front_speed"]]
    rear_gap, rear_speed = view[FIELD[f"{side}_rear_gap"]], view[FIELD[f"{side}_rear_speed"]]
    return bool(front_gap >= max(15.0, 0.6 * speed, safe_distance(speed - front_speed))
                and rear_gap >= max(10.0, safe_distance(rear_speed - speed)))


def _may_accelerate(view: np.ndarray, style: DriverStyle) -> bool:
    """Whether one more speed step keeps the style's headway and a safe gap."""
    speed = max(view[FIELD["speed"]], 1.0)
    gap = view[FIELD["front_gap"]]
    faster = speed + style.speed_step
    return bool(gap / faster > style.headway
                and gap >= safe_distance(faster - view[FIELD["front_speed"]]))


def _safe_actions(view: np.ndarray, style: DriverStyle) -> list[int]:
    """The actions rule 1 allows for the noise step."""
    allowed = [IDLE, SLOWER]
    if _may_accelerate(view, style):
        allowed.append(FASTER)
    if style.lane_noise:
        allowed += [a for a, side in ((LANE_LEFT, "left"), (LANE_RIGHT, "right"))
                    if side_is_safe(view, side)]
    return allowed


def drive(rng: np.random.Generator, view: np.ndarray, style: DriverStyle) -> int:
    """The meta-action of a driver of `style` in the situation `view` (`(len(VIEW_FIELDS),)`),
    its noise drawn from `rng`.

    Returns:
        an action index of `simulator.META_ACTIONS`.
    """
    speed = view[FIELD["speed"]]
    gap = view[FIELD["front_gap"]]
    left, right = side_is_safe(view, "left"), side_is_safe(view, "right")
    if gap < safe_distance(speed - view[FIELD["front_speed"]]):
        if style.overtake > 0.5 and (left or right):
            return LANE_LEFT if left else LANE_RIGHT
        return SLOWER
    if rng.random() < style.noise:
        allowed = _safe_actions(view, style)
        return int(allowed[rng.integers(len(allowed))])
    index = int(view[FIELD["speed_index"]])
    headway = gap / max(speed, 1.0)
    held_up = headway < style.headway
    if held_up and rng.random() < style.overtake and (left or right):
        return LANE_LEFT if left else LANE_RIGHT  # overtake on the left where one can
    if held_up and right and rng.random() < style.keep_right:
        return LANE_RIGHT  # a keep-right driver gets out of the way rather than brake
    if held_up:
        return SLOWER
    closing_behind = _ttc(view[FIELD["rear_gap"]], view[FIELD["rear_speed"]] - speed) < 4.0
    if style.yields and closing_behind and right:
        return LANE_RIGHT
    if right and rng.random() < style.keep_right:
        return LANE_RIGHT
    if (left or right) and rng.random() < style.weave:
        return LANE_LEFT if left and (not right or rng.random() < 0.5) else LANE_RIGHT
    if index < style.target_speed and _may_accelerate(view, style):
        return FASTER
    if index > style.target_speed:
        return SLOWER
    return IDLE
