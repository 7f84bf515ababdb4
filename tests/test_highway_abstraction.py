"""Tests for tasks/highway/abstraction.py and drivers.py: no simulator needed."""

import itertools

import numpy as np
import pytest

from bcirl.models import InputError
from bcirl.tasks.highway import (
    FEATURE_NAMES,
    Abstraction,
    SimulatorConfig,
    TransitionCounts,
    draw_style,
    drive,
    safe_distance,
    side_is_safe,
)
from bcirl.tasks.highway.simulator import (
    FASTER,
    FIELD,
    IDLE,
    LANE_LEFT,
    LANE_RIGHT,
    SLOWER,
    VIEW_FIELDS,
)

AB = Abstraction.for_config(SimulatorConfig())
SPEEDS = SimulatorConfig().target_speeds


def view(**fields):
    """A driver view on a free road at 25 m/s in the middle lane, with `fields` changed."""
    v = np.zeros(len(VIEW_FIELDS))
    base = dict(lane=1, speed=25.0, speed_index=2, front_gap=100.0, front_speed=25.0,
                rear_gap=100.0, rear_speed=25.0, left_exists=1, left_front_gap=100.0,
                left_front_speed=25.0, left_rear_gap=100.0, left_rear_speed=25.0,
                right_exists=1, right_front_gap=100.0, right_front_speed=25.0,
                right_rear_gap=100.0, right_rear_speed=25.0)
    base.update(fields)
    for name, value in base.items():
        v[FIELD[name]] = value
    return v


def test_state_space_size_and_round_trip():
    assert AB.num_states == 3 * 5 * 5 * 4 + 1 == 301
    components = np.array(list(itertools.product(range(3), range(5), range(5), range(2),
                                                 range(2))))
    states = AB.encode(*components.T)
    assert sorted(states.tolist()) == list(range(300))  # a bijection onto the non-crashed
    np.testing.assert_array_equal(np.stack(AB.decode(states), 1), components)


def test_nominal_moves_follow_the_meta_actions():
    s = AB.encode(0, 0, 2, 0, 1)  # left lane, slowest
    assert [tuple(int(x) for x in AB.nominal(s, a)) for a in range(5)] == [
        (0, 0), (0, 0), (1, 0), (0, 1), (0, 0)]
    s = AB.encode(2, 4, 2, 1, 0)  # right lane, fastest
    assert [tuple(int(x) for x in AB.nominal(s, a)) for a in range(5)] == [
        (1, 4), (2, 4), (2, 4), (2, 4), (2, 3)]


def test_neighbourhood_is_a_distribution_over_distinct_reachable_states():
    succ, base = AB.neighbourhood()
    assert succ.shape == base.shape == (301, 5, 21)
    np.testing.assert_allclose(base.sum(-1), 1.0)
    for s, a in itertools.product(range(300), range(5)):
        live = succ[s, a][base[s, a] > 0]
        assert len(set(live.tolist())) == live.size
        lane, speed = (int(x) for x in AB.nominal(s, a))
        for t in live[live != AB.crashed]:
            l2, v2, _, left, right = (int(x) for x in AB.decode(t))
            assert (l2, v2) == (lane, speed)
            assert not (left and lane == 0) and not (right and lane == 2)
    assert (succ[AB.crashed] == AB.crashed).all() and (base[AB.crashed, :, -1] == 1).all()


def dense_reference(counts: TransitionCounts, smoothing: float) -> np.ndarray:
    """`(S, A, S)` Dirichlet posterior means, by loops over dictionaries."""
    succ, base = AB.neighbourhood()
    S = AB.num_states
    table = {}
    for s, a, t in zip(counts.states, counts.actions, counts.next_states, strict=True):
        if s != AB.crashed:
            table[s, a, t] = table.get((s, a, t), 0) + 1
    out = np.zeros((S, 5, S))
    for s, a in itertools.product(range(S), range(5)):
        prior = {int(t): float(b) for t, b in zip(succ[s, a], base[s, a], strict=True) if b > 0}
        if s == AB.crashed:
            out[s, a, AB.crashed] = 1.0
            continue
        n = sum(c for (s2, a2, _), c in table.items() if (s2, a2) == (s, a))
        for t in range(S):
            out[s, a, t] = (table.get((s, a, t), 0) + smoothing * prior.get(t, 0.0)) / (
                n + smoothing)
    return out


def test_estimate_matches_a_dense_reference_and_keeps_unpredicted_transitions():
    rng = np.random.default_rng(0)
    succ, base = AB.neighbourhood()
    s = rng.integers(0, 300, 400)
    a = rng.integers(0, 5, 400)
    pick = [rng.choice(succ[i, j], p=base[i, j]) for i, j in zip(s, a, strict=True)]
    s = np.append(s, [7, 7, AB.crashed])
    a = np.append(a, [1, 1, 0])
    pick = np.append(pick, [299, 298, 5])  # two transitions no neighbourhood predicts
    counts = TransitionCounts(s, a, np.asarray(pick), np.array([3, 3, 10]))
    mdp, report = AB.estimate_mdp(counts, horizon=20, smoothing=0.5)
    np.testing.assert_allclose(np.asarray(mdp.to_dense()), dense_reference(counts, 0.5),
                               atol=1e-6)
    pairs = len(set(zip(s[:-1], a[:-1], strict=True)))
    assert report == {"transitions": 402, "pairs_observed": pairs, "outside_neighbourhood": 2}
    assert mdp.horizon == 20 and bool(mdp.terminal[AB.crashed]) and mdp.terminal.sum() == 1
    assert float(mdp.initial[3]) > float(mdp.initial[4]) > 0 and float(mdp.initial[-1]) == 0


def test_estimate_refuses_a_non_positive_smoothing():
    counts = TransitionCounts(np.array([0]), np.array([0]), np.array([0]), np.array([0]))
    with pytest.raises(InputError, match="smoothing"):
        AB.estimate_mdp(counts, 20, smoothing=0.0)


def test_features():
    f = AB.features()
    assert f.names == FEATURE_NAMES and f.values.shape == (301, 5, 5)
    values = np.asarray(f.values)
    assert values.min() == 0 and values.max() == 1
    np.testing.assert_array_equal(values[-1], np.tile([0, 0, 0, 0, 1], (5, 1)))
    assert values[:-1, :, 4].max() == 0
    left_lane, middle = AB.encode(0, 4, 4, 0, 1), AB.encode(1, 0, 0, 1, 1)
    np.testing.assert_array_equal(values[left_lane, :, 2], [0, 0, 1, 0, 0])  # no lane 0-1
    np.testing.assert_array_equal(values[middle, :, 2], [1, 0, 1, 0, 0])
    np.testing.assert_allclose(values[left_lane, 0, [0, 1, 3]], [1, 1, 0])
    np.testing.assert_allclose(values[middle, 0, [0, 1, 3]], [0, 0, 0.5])


def test_state_of_a_view():
    assert AB.state_of(view(crashed=1)) == AB.crashed
    assert AB.decode(AB.state_of(view())) == (1, 2, 4, 1, 1)  # free road: the top bin
    close = view(front_gap=20.0, left_exists=0, right_rear_gap=5.0)  # headway 0.8 s
    assert AB.decode(AB.state_of(close)) == (1, 2, 1, 0, 0)


def test_side_safety():
    assert side_is_safe(view(), "left") and side_is_safe(view(), "right")
    assert not side_is_safe(view(left_exists=0), "left")
    assert not side_is_safe(view(right_front_gap=20.0, right_front_speed=15.0), "right")
    assert not side_is_safe(view(left_rear_gap=20.0, left_rear_speed=35.0), "left")
    assert safe_distance(-5.0) == safe_distance(0.0) == 10.0
    assert safe_distance(20.0) == 10.0 + 20.0 + 400.0 / 8.0


@pytest.mark.parametrize("behaviour", ["aggressive", "evasive", "neither"])
def test_every_driver_brakes_or_swerves_before_a_collision(behaviour):
    rng = np.random.default_rng(1)
    danger = view(front_gap=30.0, front_speed=10.0, left_exists=0, right_rear_gap=3.0)
    for _ in range(200):  # noise never overrides the safety rule
        assert drive(rng, danger, draw_style(rng, behaviour, SPEEDS)) == SLOWER
    escape = view(front_gap=30.0, front_speed=10.0, right_exists=0)
    actions = {drive(rng, escape, draw_style(rng, behaviour, SPEEDS)) for _ in range(200)}
    assert actions == ({LANE_LEFT} if behaviour == "aggressive" else {SLOWER})


def test_drivers_differ_on_a_free_road():
    rng = np.random.default_rng(2)
    free = view(speed=20.0, speed_index=1)

    def frequencies(behaviour):
        acts = [drive(rng, free, draw_style(rng, behaviour, SPEEDS)) for _ in range(400)]
        return np.bincount(acts, minlength=5) / len(acts)

    aggressive, evasive, neither = (frequencies(b) for b in ("aggressive", "evasive",
                                                             "neither"))
    assert aggressive[FASTER] > 0.5 and evasive[FASTER] < 0.05
    assert evasive[LANE_RIGHT] > 0.5 and evasive[SLOWER] > 0.05
    assert neither[LANE_LEFT] == neither[LANE_RIGHT] == 0 and neither[IDLE] + neither[FASTER] > 0.8


def test_unknown_behaviour():
    with pytest.raises(InputError, match="unknown behaviour 'calm'"):
        draw_style(np.random.default_rng(0), "calm", SPEEDS)
