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


def outcome(s: int, t: int) -> tuple:
    """The relative outcome of a transition s -> t: the crash, or t's traffic flags."""
    return ("crash",) if t == AB.crashed else tuple(int(x) for x in AB.decode(t)[2:])


def pooled_priors(table: dict, smoothing: float) -> dict:
    """`{(s, a): {t: base mass}}` of the pooled estimate, by loops: each pair's class is
    (action, headway, left_free, right_free, lane changes), the class's counts are pooled
    per relative outcome, smoothed uniformly over the 21 outcomes, masked and renormalised."""
    succ, base = AB.neighbourhood()

    def key(s, a):
        lane, _, h, left, right = (int(x) for x in AB.decode(s))
        return a, h, left, right, int(AB.nominal(s, a)[0]) != lane

    slots = {(s, a): {int(t) for t, b in zip(succ[s, a], base[s, a], strict=True) if b > 0}
             for s, a in itertools.product(range(AB.num_states - 1), range(5))}
    pooled = {}
    for (s, a, t), c in table.items():
        if t in slots[s, a]:
            counter = pooled.setdefault(key(s, a), {})
            counter[outcome(s, t)] = counter.get(outcome(s, t), 0) + c
    priors = {}
    for (s, a), live in slots.items():
        counter = pooled.get(key(s, a), {})
        total = sum(counter.values())
        mass = {t: (counter.get(outcome(s, t), 0) + smoothing / 21) / (total + smoothing)
                for t in live}
        norm = sum(mass.values())
        priors[s, a] = {t: m / norm for t, m in mass.items()}
    return priors


def is_no_op(s: int, a: int) -> bool:
    """Whether action `a` is IDLE in effect in non-crashed state `s` (by the action's meaning:
    no slower than the lowest speed, no faster than the top, no lane beyond the road)."""
    lane, speed, *_ = (int(x) for x in AB.decode(s))
    return ((a == SLOWER and speed == 0) or (a == FASTER and speed == AB.speeds - 1)
            or (a == LANE_LEFT and lane == 0) or (a == LANE_RIGHT and lane == AB.lanes - 1))


def dense_reference(counts: TransitionCounts, smoothing: float, pooled: bool,
                    tied: bool = True) -> np.ndarray:
    """`(S, A, S)` Dirichlet posterior means, by loops over dictionaries; `tied`: a no-op's
    transitions are counted as IDLE's and it takes IDLE's estimate."""
    succ, base = AB.neighbourhood()
    S = AB.num_states
    table = {}
    for s, a, t in zip(counts.states, counts.actions, counts.next_states, strict=True):
        if s != AB.crashed:
            a = IDLE if tied and is_no_op(s, a) else a
            table[s, a, t] = table.get((s, a, t), 0) + 1
    priors = pooled_priors(table, smoothing) if pooled else {}
    out = np.zeros((S, 5, S))
    for s, a in itertools.product(range(S), range(5)):
        prior = priors.get((s, a)) or {
            int(t): float(b) for t, b in zip(succ[s, a], base[s, a], strict=True) if b > 0}
        if s == AB.crashed:
            out[s, a, AB.crashed] = 1.0
            continue
        n = sum(c for (s2, a2, _), c in table.items() if (s2, a2) == (s, a))
        for t in range(S):
            out[s, a, t] = (table.get((s, a, t), 0) + smoothing * prior.get(t, 0.0)) / (
                n + smoothing)
    if tied:
        for s, a in itertools.product(range(S - 1), range(5)):
            if is_no_op(s, a):
                out[s, a] = out[s, IDLE]
    return out


@pytest.mark.parametrize("pooled, no_ops", [(False, "tie"), (True, "tie"), (True, "separate"),
                                            (True, "mask")])
def test_estimate_matches_a_dense_reference_and_keeps_unpredicted_transitions(pooled, no_ops):
    tied = no_ops != "separate"
    drawn = _random_counts(np.random.default_rng(0), 400)
    s = np.append(drawn.states, [7, 7, AB.crashed])
    a = np.append(drawn.actions, [1, 1, 0])
    pick = np.append(drawn.next_states, [299, 298, 5])  # two no neighbourhood predicts
    counts = TransitionCounts(s, a, np.asarray(pick), np.array([3, 3, 10]))
    mdp, report = AB.estimate_mdp(counts, horizon=20, smoothing=0.5, pooled=pooled,
                                  no_ops=no_ops)
    dense = np.asarray(mdp.to_dense())
    np.testing.assert_allclose(dense, dense_reference(counts, 0.5, pooled, tied), atol=1e-6)
    # each variant differs from the others: the test can tell them apart
    for other_pooled, other_tied in {(False, True), (True, True), (True, False)} - {
            (pooled, tied)}:
        assert not np.allclose(dense, dense_reference(counts, 0.5, other_pooled, other_tied),
                               atol=1e-3)
    no_op = np.array([[is_no_op(i, j) for j in range(5)] for i in range(AB.num_states - 1)])
    np.testing.assert_array_equal(AB.no_ops()[:-1], no_op)
    assert not AB.no_ops()[-1].any() and no_op.sum() == 320  # per lane/speed edge x traffic
    pairs = len({(int(i), IDLE if tied and is_no_op(i, j) else int(j))
                 for i, j in zip(s[:-1], a[:-1], strict=True)})
    assert report == {"transitions": 402, "pooled": pooled, "no_ops": no_ops,
                      "pairs_observed": pairs, "no_op_pairs_as_idle": 320 if tied else 0,
                      "outside_neighbourhood": 2}
    if no_ops == "mask":  # the no-ops unavailable; in the crashed state only IDLE is left
        mask = np.asarray(mdp.action_mask)
        np.testing.assert_array_equal(mask[:-1], ~no_op)
        np.testing.assert_array_equal(mask[AB.crashed], np.arange(5) == IDLE)
    else:
        assert mdp.action_mask is None
    assert mdp.horizon == 20 and bool(mdp.terminal[AB.crashed]) and mdp.terminal.sum() == 1
    assert float(mdp.initial[3]) > float(mdp.initial[4]) > 0 and float(mdp.initial[-1]) == 0


@pytest.mark.parametrize("options, message", [
    (dict(smoothing=0.0), "smoothing must be a finite number > 0, got 0.0"),
    (dict(smoothing=np.inf), "smoothing must be a finite number > 0"),
    (dict(smoothing=np.nan), "smoothing must be a finite number > 0"),
    (dict(smoothing="3"), "smoothing must be a finite number > 0, got the string '3'"),
    (dict(pooled="False"), "pooled must be True or False, got 'False'"),
    (dict(pooled=None), "pooled must be True or False, got None"),
    (dict(no_ops="yes"), "no_ops must be one of 'mask', 'tie', 'separate', got 'yes'"),
    (dict(no_ops=True), "no_ops must be one of 'mask', 'tie', 'separate', got True"),
])
def test_estimate_refuses_bad_options(options, message):
    counts = TransitionCounts(np.array([0]), np.array([0]), np.array([0]), np.array([0]))
    with pytest.raises(InputError, match=message):
        AB.estimate_mdp(counts, 20, **options)


def test_features():
    f = AB.features()
    assert f.names == FEATURE_NAMES and f.values.shape == (301, 5, 6)
    col = {name: i for i, name in enumerate(FEATURE_NAMES)}
    values = np.asarray(f.values)
    assert values.min() == 0 and values.max() == 1
    np.testing.assert_array_equal(values[-1], np.tile([0, 0, 0, 0, 0, 1], (5, 1)))
    assert values[:-1, :, col["collision"]].max() == 0
    left_lane, middle = AB.encode(0, 4, 4, 0, 1), AB.encode(1, 0, 0, 1, 1)
    np.testing.assert_array_equal(values[left_lane, :, col["lane_change"]], [0, 0, 1, 0, 0])
    np.testing.assert_array_equal(values[middle, :, col["lane_change"]], [1, 0, 1, 0, 0])
    some = [col["speed"], col["speed_squared"], col["headway"], col["right_lane"]]
    np.testing.assert_allclose(values[left_lane, 0, some], [1, 1, 1, 0])
    np.testing.assert_allclose(values[middle, 0, some], [0, 0, 0, 0.5])
    half = AB.encode(2, 2, 1, 1, 0)  # the middle speed: speed 0.5, its square 0.25
    np.testing.assert_allclose(values[half, 3, some], [0.5, 0.25, 0.25, 1])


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


def test_a_held_up_keep_right_driver_moves_right_where_it_can_and_brakes_where_not():
    """Evasive drivers behind a slower car (headway 2 s, under their 3-3.5 s, but no danger)
    move right when the right lane is safe (keep-right, 0.8 a step) and brake otherwise."""
    rng = np.random.default_rng(3)
    held_up = dict(speed=20.0, speed_index=1, front_gap=40.0, front_speed=20.0)

    def frequencies(**fields):
        acts = [drive(rng, view(**held_up, **fields), draw_style(rng, "evasive", SPEEDS))
                for _ in range(400)]
        return np.bincount(acts, minlength=5) / len(acts)

    free_right, no_right = frequencies(), frequencies(right_exists=0)
    assert 0.65 < free_right[LANE_RIGHT] < 0.9 and free_right[SLOWER] > 0.1
    assert no_right[LANE_RIGHT] == 0 and no_right[SLOWER] > 0.85


def _random_counts(rng, n: int) -> TransitionCounts:
    """`n` transitions from uniformly random live (s, a), successors drawn from the nominal
    neighbourhood's base measure, one episode start (state 3)."""
    succ, base = AB.neighbourhood()
    s = rng.integers(0, 300, n)
    a = rng.integers(0, 5, n)
    pick = [rng.choice(succ[i, j], p=base[i, j]) for i, j in zip(s, a, strict=True)]
    return TransitionCounts(s, a, np.asarray(pick), np.array([3]))


@pytest.mark.parametrize("tied", [True, False])
def test_tied_no_ops_are_duplicates_no_reward_can_tell_from_idle(tied):
    """Tied, a demonstration scores the same under every reward when its no-op steps are
    replaced by IDLE (same features, same transitions); estimated apart they differ."""
    import jax

    from bcirl.models import Demonstrations, log_likelihood

    rng = np.random.default_rng(1)
    counts = _random_counts(rng, 3000)
    mdp, _ = AB.estimate_mdp(counts, horizon=20, no_ops="tie" if tied else "separate")
    features = AB.features()
    no_op = AB.no_ops()
    states, actions = np.nonzero(no_op[:-1])
    np.testing.assert_array_equal(np.asarray(features.values)[states, actions],
                                  np.asarray(features.values)[states, IDLE])
    demos = Demonstrations(states[:, None], actions[:, None], np.ones(len(states), int))
    idle = Demonstrations(states[:, None], np.full((len(states), 1), IDLE), demos.lengths)
    gaps = []
    for w in rng.normal(size=(3, len(FEATURE_NAMES))) * 3:
        reward = features.reward(jax.numpy.asarray(w, jax.numpy.float32))
        gaps.append(np.abs(np.asarray(log_likelihood(mdp, reward, demos))
                           - np.asarray(log_likelihood(mdp, reward, idle))).max())
    if tied:
        assert max(gaps) < 1e-5, gaps
    else:
        assert min(gaps) > 1e-3, gaps


def test_masked_no_ops_leave_each_state_a_policy_over_its_distinct_moves():
    """Masked, a no-op is unavailable and `to_available` records it as IDLE; at the last step
    with a zero reward the policy is uniform over a state's distinct moves (1 / A(s)), where
    tied it gives IDLE's move `copies / 5`: the duplicates' weight the mask removes."""
    import jax.numpy as jnp

    from bcirl.models import soft_value_iteration

    counts = _random_counts(np.random.default_rng(2), 2000)
    s, a = counts.states, counts.actions
    masked, _ = AB.estimate_mdp(counts, horizon=1, no_ops="mask")
    tied, _ = AB.estimate_mdp(counts, horizon=1, no_ops="tie")
    np.testing.assert_allclose(np.asarray(masked.to_dense()), np.asarray(tied.to_dense()))
    no_op = AB.no_ops()
    remapped = AB.to_available(s, a)
    np.testing.assert_array_equal(remapped, np.where(no_op[s, a], IDLE, a))
    assert remapped.dtype == a.dtype and (remapped != a).any()
    zero = jnp.zeros((AB.num_states, 5))
    pi_masked = np.exp(np.asarray(soft_value_iteration(masked, zero).log_policy[0]))
    pi_tied = np.exp(np.asarray(soft_value_iteration(tied, zero).log_policy[0]))
    available = np.asarray(masked.num_available_actions)
    copies = 1 + no_op.sum(1)  # IDLE and its duplicates
    live = np.arange(AB.num_states) != AB.crashed
    np.testing.assert_allclose(pi_masked[live, IDLE], 1 / available[live], rtol=1e-5)
    np.testing.assert_allclose(pi_masked[no_op], 0.0)
    move_tied = pi_tied[live, IDLE] + (pi_tied * no_op)[live].sum(1)  # IDLE's move, all copies
    np.testing.assert_allclose(move_tied, copies[live] / 5, rtol=1e-5)
    assert set(available[live]) == {3, 4, 5} and available[AB.crashed] == 1
