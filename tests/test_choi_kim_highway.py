"""Tests for tasks/choi_kim_highway.py: the Choi & Kim (2012) synthetic highway."""

import itertools

import jax
import numpy as np
import pytest

from bcirl.models import InputError
from bcirl.tasks import choi_kim_mdp, choi_kim_task
from bcirl.tasks.choi_kim_highway import highway_state

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("choi_kim_highway")

HORIZON, PER_DRIVER = 30, 8


@pytest.fixture(scope="module")
def task():
    return choi_kim_task(horizon=HORIZON)


@pytest.fixture(scope="module")
def sampled(task):
    return task.labelled_demonstrations(jax.random.key(0), PER_DRIVER)


def reference_row(speed, lane, cars, action):
    """P(. | s, a) as a dict, re-stated from the rules in plain Python (1-based like the
    MATLAB source: speed 1..2, lane 1..3, cells 1..8 with 1 = no car)."""
    appear = [0.4, 0.6, 0.8]
    empty = [j for j in range(3) if cars[j] == 1]
    rows = []
    for j in empty:                       # exactly one car arrives, in lane j
        p = 1.0
        for k in empty:
            p *= appear[k] if k == j else 1 - appear[k]
        y = list(cars)
        y[j] = 2
        rows.append((y, p))
    rows.append((list(cars), 1.0 - sum(p for _, p in rows)))   # no arrival
    for y, _ in rows:
        for k in range(3):
            if cars[k] > 1:
                y[k] += speed
                if y[k] > 8:
                    y[k] = 1
    target = {0: (speed, lane), 1: (speed, max(1, lane - 1)), 2: (speed, min(3, lane + 1)),
              3: (min(2, speed + 1), lane), 4: (max(1, speed - 1), lane)}[action]
    if action in (1, 2):
        success = [0.8, 0.4][speed - 1] ** (speed - 1)
    elif action in (3, 4):
        success = [1.0, 0.8][speed - 1] ** (speed - 1)
    else:
        success = 1.0
    out = {}
    for y, p in rows:
        for (spd, ln), q in ((target, success), ((speed, lane), 1 - success)):
            s = ((((spd - 1) * 3 + ln - 1) * 8 + y[0] - 1) * 8 + y[1] - 1) * 8 + y[2] - 1
            out[s] = out.get(s, 0.0) + p * q
    return {s: p for s, p in out.items() if p > 0}


def test_mdp_shapes_and_rows(task):
    mdp = task.mdp
    assert (mdp.num_states, mdp.num_actions, mdp.num_successors) == (3072, 5, 8)
    assert task.features.values.shape == (3072, 5, 6) and task.true_weights.shape == (3, 6)
    np.testing.assert_allclose(np.asarray(mdp.next_probs).sum(-1), 1.0, atol=1e-6)
    assert mdp.horizon == HORIZON and float(mdp.initial[highway_state(0, 1, 0, 0, 0)]) == 1.0
    assert task.driver_names == ("fast", "safe", "demolition")


@pytest.mark.parametrize("speed,lane,cars", [
    (1, 2, (1, 1, 1)), (2, 1, (1, 5, 8)), (1, 3, (7, 1, 2)), (2, 3, (8, 7, 1)),
    (2, 2, (3, 4, 6)), (1, 1, (8, 8, 8)), (2, 1, (1, 1, 6))])
def test_transitions_match_reference(task, speed, lane, cars):
    s = ((((speed - 1) * 3 + lane - 1) * 8 + cars[0] - 1) * 8 + cars[1] - 1) * 8 + cars[2] - 1
    ns, npr = np.asarray(task.mdp.next_states[s]), np.asarray(task.mdp.next_probs[s])
    for a in range(5):
        got = {}
        for k in range(8):
            if npr[a, k] > 0:
                got[int(ns[a, k])] = got.get(int(ns[a, k]), 0.0) + float(npr[a, k])
        want = reference_row(speed, lane, cars, a)
        assert got.keys() == want.keys(), (a, got, want)
        for t in want:
            assert got[t] == pytest.approx(want[t], abs=1e-6)


def test_features_are_what_they_say(task):
    f = np.asarray(task.features.values)
    np.testing.assert_array_equal(f, np.broadcast_to(f[:, :1], f.shape))  # state features
    f = f[:, 0]
    assert set(np.unique(f)) <= {0.0, 1.0}
    np.testing.assert_array_equal(f[:, 1:4].sum(1), 1)
    np.testing.assert_array_equal(f[:, 4:6].sum(1), 1)
    for speed, lane, *cars in itertools.product(range(2), range(3), *[range(8)] * 3):
        s = highway_state(speed, lane, *cars)
        assert f[s, 0] == (cars[lane] in (4, 5, 6)), (speed, lane, cars)
        assert f[s, 1 + lane] == 1 and f[s, 4 + speed] == 1


def test_drivers_behave_as_named(task, sampled):
    demos, labels = sampled
    f = np.asarray(task.features.values)[np.asarray(demos.states), 0]   # (N, T, 6)
    mean = {name: f[labels == d].mean(axis=(0, 1)) for d, name in enumerate(task.driver_names)}
    fast, safe, demolition = mean["fast"], mean["safe"], mean["demolition"]
    assert fast[5] > 0.6 and fast[5] > safe[5] + 0.3          # fast drives fast
    assert safe[0] < 0.08 and fast[0] < 0.15                   # both avoid collisions
    assert demolition[0] > 0.4 and demolition[0] > safe[0] + 0.3   # demolition seeks them
    assert safe[3] > 0.4 and safe[3] > fast[3] + 0.2           # safe keeps right


def test_deterministic_per_key(task, sampled):
    demos, labels = sampled
    again, labels2 = task.labelled_demonstrations(jax.random.key(0), PER_DRIVER)
    np.testing.assert_array_equal(np.asarray(demos.states), np.asarray(again.states))
    np.testing.assert_array_equal(np.asarray(demos.actions), np.asarray(again.actions))
    np.testing.assert_array_equal(labels, labels2)
    other, _ = task.labelled_demonstrations(jax.random.key(1), PER_DRIVER)
    assert not np.array_equal(np.asarray(demos.states), np.asarray(other.states))
    assert labels.tolist() == [0] * PER_DRIVER + [1] * PER_DRIVER + [2] * PER_DRIVER


@pytest.mark.parametrize("call,match", [
    (lambda: choi_kim_mdp(0), "horizon"),
    (lambda: choi_kim_mdp(2.5), "horizon"),
    (lambda: choi_kim_task(reward_scale=0.0), "reward_scale"),
    (lambda: choi_kim_task(reward_scale=float("nan")), "reward_scale"),
])
def test_bad_arguments(call, match):
    with pytest.raises(InputError, match=match):
        call()


@pytest.mark.parametrize("per_driver", [0, -1, 1.5])
def test_bad_per_driver(task, per_driver):
    with pytest.raises(InputError, match="per_driver"):
        task.labelled_demonstrations(jax.random.key(0), per_driver)


def test_bad_driver(task):
    with pytest.raises(InputError, match="driver"):
        task.demonstrations(jax.random.key(0), 2, driver=3)
