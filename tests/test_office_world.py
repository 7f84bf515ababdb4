"""Tests for tasks/office_world.py and tasks/ltl_rm.py: the map, counterfactual experience
against the automaton stepped by hand, and exact greedy evaluation against NumPy value
iteration on the product."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl import InputError
from bcirl.tasks import ltl, ltl_rm
from bcirl.tasks import ltl_gridworld as G
from bcirl.tasks import office_world as O
from bcirl.tasks.gridworld import grid_mdp


@pytest.fixture(scope="module")
def coffee():
    return O.office_task("coffee")


def cell(x, y):
    return y * O.WIDTH + x


def test_map_walls_doors_and_labels(coffee):
    nxt = np.asarray(O.office_mdp().next_states)[:, :, 0]
    assert nxt.shape == (108, 4)
    assert nxt[cell(2, 1), O.RIGHT] == cell(3, 1)  # door at y = 1
    assert nxt[cell(2, 2), O.RIGHT] == cell(2, 2)  # wall
    assert nxt[cell(1, 2), O.UP] == cell(1, 3)  # door between y = 2 and 3 at x = 1
    assert nxt[cell(4, 2), O.UP] == cell(4, 2)  # wall
    assert nxt[cell(4, 5), O.UP] == cell(4, 6)  # door between y = 5 and 6
    assert nxt[cell(5, 4), O.RIGHT] == cell(5, 4)  # middle-row rooms do not connect sideways
    assert nxt[cell(0, 0), O.DOWN] == cell(0, 0) and nxt[cell(11, 8), O.UP] == cell(11, 8)
    assert len(np.unique(coffee.labels)) == 9  # empty + one letter per proposition
    assert coffee.dfa.label({"f"}) == coffee.labels[cell(3, 6)] == coffee.labels[cell(8, 2)]
    # Shortest coffee delivery, counted by hand: (2,1) (1,1) (1,2) (1,3) (0,3) (0,4) (0,5)
    # (1,5) (1,6) (1,7) (2,7) (3,7) coffee (3,6) (4,6) (4,5) office (4,4): 15 moves.
    assert coffee.optimal_return == pytest.approx(0.9 ** 14, rel=1e-5)
    with pytest.raises(InputError, match="unknown atom 'z'"):
        O.office_task("F z")
    # a misspelt task name is read as a formula: the message names the tasks
    with pytest.raises(InputError, match=r"the Office tasks are \['abcd', 'adcb', 'coffee'"):
        O.office_task("cofee")
    for bad in (dict(max_steps=2.5), dict(max_steps=10**12), dict(discount=float("nan"))):
        with pytest.raises(InputError, match="max_steps|discount"):
            O.office_task("coffee", **bad)


def test_counterfactual_matches_the_automaton_stepped_by_hand(coffee):
    params, dfa, s = coffee.params, coffee.dfa, 108
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, c = int(rng.integers(dfa.num_states)), int(rng.integers(s))
        c_next = int(rng.integers(s))
        info = G.StepInfo(*(jnp.bool_(False),) * 3, jnp.int32(c_next))
        cf = ltl_rm.counterfactual(params, jnp.int32(q * s + c), info)
        for k in range(dfa.num_states):
            k_next = dfa.step(k, int(coffee.labels[c_next]))
            done = bool(dfa.accepting[k_next] or k_next == dfa.sink)
            assert int(cf.obs[k]) == k * s + c and int(cf.next_obs[k]) == k_next * s + c_next
            assert float(cf.reward[k]) == float(dfa.accepting[k_next])
            assert bool(cf.terminal[k]) == done
            assert bool(cf.valid[k]) == (not dfa.accepting[k] and k != dfa.sink)


def slippery_grid():
    """A 4 x 4 grid with slip 0.2 (K = 5 successors): F(r1 & F r2) & G !o."""
    dfa = ltl.to_dfa("F(r1 & F r2) & G !o")
    labels = ltl.labels_from_regions((4, 4), {"r1": (0, 3), "r2": (3, 3), "o": (1, 1)}, dfa)
    letters, ids = ltl.alphabet(labels)
    mdp = grid_mdp(4, 4, slip=0.2, discount=0.9)
    return G.make_params(mdp, ids, dfa.table(letters), dfa.accepting, dfa.initial, width=4,
                         start=12, success_reward=1.0, sink_penalty=-1.0, max_steps=50)


@pytest.mark.parametrize("world", ["office", "slippery"])
def test_greedy_return_equals_policy_evaluation(world, coffee):
    if world == "office":
        params, discount, horizon = coffee.params, 0.9, 400
    else:
        params, discount, horizon = slippery_grid(), 0.9, 400
    num_obs, num_actions = G.num_observations(params), int(params.next_states.shape[1])
    for seed in range(2):
        actions = jax.random.randint(jax.random.key(seed), (num_obs,), 0, num_actions)
        policy = jax.nn.one_hot(actions, num_actions)
        reference = np.asarray(G.policy_values(params, policy, discount, tol=1e-9)).reshape(-1)
        start = np.diff(np.asarray(params.start_cdf), prepend=0.0)
        q0 = np.asarray(params.delta)[int(params.initial_q), np.asarray(params.labels)]
        expected = float(np.sum(start * reference[q0 * len(start) + np.arange(len(start))]))
        got = float(ltl_rm.greedy_return(params, actions, discount, horizon))
        assert got == pytest.approx(expected, abs=1e-5)
