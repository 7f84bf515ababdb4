"""Tests for tasks/ltl/product.py: product of a labelled MDP with a DFA, grid labels."""

import numpy as np
import pytest

from bcirl import InputError
from bcirl.tasks.gridworld import grid_mdp
from bcirl.tasks.ltl import labels_from_regions, product_mdp, product_state, to_dfa

SPEC = "F(r1 & F(r2 & F r3)) & G !o"
ATOMS = ["o", "r1", "r2", "r3"]
RIGHT, DOWN, LEFT, UP = 4, 2, 3, 1


@pytest.fixture(scope="module")
def world():
    dfa = to_dfa(SPEC, atoms=ATOMS)
    labels = labels_from_regions((4, 5), {"r1": [(0, 4)], "r2": [(3, 4)], "r3": (3, 0),
                                          "o": [(1, 1, 3, 3)]}, dfa)
    start = np.zeros(20)
    start[0] = 1.0
    mdp = grid_mdp(4, 5, discount=0.9, initial=start)
    return dfa, labels, mdp


def test_labels_from_regions():
    dfa = to_dfa(SPEC, atoms=ATOMS)
    mask = np.zeros((3, 3), bool)
    mask[2, 2] = True
    labels = labels_from_regions((3, 3), {"r1": (0, 0), "r2": [(0, 0, 1, 2), (2, 0)],
                                          "o": mask, "r3": ((1, 1), (0, 2, 1, 3))}, dfa)
    bit = {a: 1 << i for i, a in enumerate(dfa.atoms)}
    expected = np.zeros(9, int)
    expected[0] = bit["r1"] | bit["r2"]
    expected[[1, 6]] = bit["r2"]
    expected[8] = bit["o"]
    expected[[2, 4]] = bit["r3"]
    assert labels.dtype == np.int32 and (labels == expected).all()
    assert (labels_from_regions((3, 3), {"r1": [(0, 0)]}, ATOMS) == labels_from_regions(
        (3, 3), {"r1": [(0, 0)]}, dfa)).all()


def test_labels_from_regions_errors():
    dfa = to_dfa(SPEC, atoms=ATOMS)
    with pytest.raises(InputError, match="region 'r4' is not an atom"):
        labels_from_regions((3, 3), {"r4": [(0, 0)]}, dfa)
    with pytest.raises(InputError, match="outside"):
        labels_from_regions((3, 3), {"r1": [(3, 0)]}, dfa)
    with pytest.raises(InputError, match="outside"):
        labels_from_regions((3, 3), {"r1": [(0, 0, 4, 1)]}, dfa)
    with pytest.raises(InputError, match="neither a cell"):
        labels_from_regions((3, 3), {"r1": [(0, 0, 1)]}, dfa)


def test_product_is_a_valid_mdp(world):
    dfa, labels, mdp = world
    prod = product_mdp(mdp, labels, dfa)
    s, q = mdp.num_states, dfa.num_states
    assert prod.num_states == q * s and prod.num_actions == mdp.num_actions
    assert prod.discount == mdp.discount
    probs = np.asarray(prod.next_probs)
    assert np.allclose(probs.sum(-1), 1.0)
    nxt = np.asarray(prod.next_states)
    # the MDP part moves as in the MDP, the automaton part reads the entered cell's label
    q_of, s_of = np.divmod(np.arange(q * s), s)
    assert (nxt % s == np.asarray(mdp.next_states)[s_of]).all()
    assert (nxt // s == dfa.delta[q_of[:, None, None], labels[nxt % s]]).all()
    term = np.asarray(prod.terminal).reshape(q, s)
    assert term[dfa.sink].all() and term[dfa.accepting].all()
    assert not term[~dfa.accepting & (np.arange(q) != dfa.sink)].any()
    init = np.asarray(prod.initial)
    assert init.sum() == pytest.approx(1.0)
    assert init[product_state(dfa.initial, 0, s)] == 1.0  # cell 0 has no label
    assert prod.action_mask is None


def test_product_keeps_the_base_action_mask_in_every_automaton_state(world):
    dfa, labels, mdp = world
    rng = np.random.default_rng(0)
    mask = rng.random((mdp.num_states, mdp.num_actions)) < 0.6
    mask[np.arange(mdp.num_states), rng.integers(0, mdp.num_actions, mdp.num_states)] = True
    prod = product_mdp(mdp.replace(action_mask=mask), labels, dfa)
    q_of, s_of = np.divmod(np.arange(prod.num_states), mdp.num_states)
    np.testing.assert_array_equal(np.asarray(prod.action_mask), mask[s_of])
    assert set(q_of) == set(range(dfa.num_states))


def test_initial_distribution_reads_the_start_label():
    dfa = to_dfa("F(a & F b)")
    labels = labels_from_regions((1, 3), {"a": [(0, 0)], "b": [(0, 2)]}, dfa)
    mdp = grid_mdp(1, 3, discount=0.9)  # uniform start
    init = np.asarray(product_mdp(mdp, labels, dfa).initial).reshape(dfa.num_states, 3)
    after_a = dfa.step(dfa.initial, dfa.label({"a"}))
    after_b = dfa.step(dfa.initial, dfa.label({"b"}))
    assert after_b == dfa.initial
    assert init[after_a, 0] == pytest.approx(1 / 3)
    assert init[dfa.initial, 1] == pytest.approx(1 / 3)
    assert init[dfa.initial, 2] == pytest.approx(1 / 3)
    assert init.sum() == pytest.approx(1.0)


def test_example_path_satisfies_the_specification(world):
    dfa, labels, mdp = world
    prod = product_mdp(mdp, labels, dfa)
    s = mdp.num_states
    nxt = np.asarray(prod.next_states)[..., 0]
    p = int(np.argmax(np.asarray(prod.initial)))
    # right along row 0 to r1, down the last column to r2, left along row 3 to r3
    path = [RIGHT] * 4 + [DOWN] * 3 + [LEFT] * 4
    visited = [p]
    for a in path:
        assert not np.asarray(prod.terminal)[p]
        p = int(nxt[p, a])
        visited.append(p)
    q, cell = divmod(p, s)
    assert cell == 15 and dfa.accepting[q] and np.asarray(prod.terminal)[p]
    assert len({v // s for v in visited}) == 4  # start, after r1, after r2, accepted
    cells = [v % s for v in visited]
    trace = [{a for i, a in enumerate(dfa.atoms) if labels[c] >> i & 1} for c in cells]
    assert dfa.accepts(trace)


def test_entering_an_obstacle_ends_in_the_sink(world):
    dfa, labels, mdp = world
    prod = product_mdp(mdp, labels, dfa)
    s = mdp.num_states
    nxt = np.asarray(prod.next_states)[..., 0]
    p = product_state(dfa.initial, 1, s)  # cell (0, 1), above the obstacle block
    p = int(nxt[p, DOWN])
    assert divmod(p, s) == (dfa.sink, 6)
    assert np.asarray(prod.terminal)[p]


def test_slippery_grid_and_non_terminal_acceptance(world):
    dfa, labels, _ = world
    mdp = grid_mdp(4, 5, slip=0.2, horizon=30)
    prod = product_mdp(mdp, labels, dfa, terminal_on_accept=False)
    assert prod.horizon == 30 and prod.num_successors == 5
    term = np.asarray(prod.terminal).reshape(dfa.num_states, -1)
    assert not term[dfa.accepting].any() and term[dfa.sink].all()


def test_product_errors(world):
    dfa, labels, mdp = world
    with pytest.raises(InputError, match="shape"):
        product_mdp(mdp, labels[:-1], dfa)
    with pytest.raises(InputError, match="outside"):
        product_mdp(mdp, np.full(20, 99), dfa)
    with pytest.raises(InputError, match="integers"):
        product_mdp(mdp, labels.astype(float), dfa)
    with pytest.raises(InputError, match="unsatisfiable"):
        product_mdp(mdp, labels, to_dfa("F r1 & G !r1", atoms=ATOMS))


def test_product_over_thirty_atoms_uses_only_the_letters_the_grid_shows():
    from bcirl.tasks.ltl import alphabet

    atoms = [f"g{i}" for i in range(1, 30)] + ["o"]
    inner = "g5"
    for k in (4, 3, 2, 1):
        inner = f"g{k} & F({inner})"
    dfa = to_dfa(f"F({inner}) & G !o", atoms=atoms)
    regions = {f"g{k}": [(k - 1, 4)] for k in range(1, 6)}
    regions.update({"o": [(1, 1, 3, 3)], "g29": [(4, 0)], "g17": [(0, 0)]})
    labels = labels_from_regions((5, 5), regions, dfa)
    letters, ids = alphabet(labels)
    assert (letters[ids] == labels).all() and len(letters) == 9  # none, 5 goals, o, g17, g29
    mdp = grid_mdp(5, 5, discount=0.9)
    prod = product_mdp(mdp, labels, dfa)
    nxt = np.asarray(prod.next_states)
    q_of = np.repeat(np.arange(dfa.num_states), 25)
    s = nxt % 25
    brute = np.vectorize(lambda q, cell: dfa.step(int(q), int(labels[cell])))
    assert (nxt // 25 == brute(q_of[:, None, None], s)).all()
    assert ((q_of == dfa.sink) | dfa.accepting[q_of] == np.asarray(prod.terminal)).all()
    with pytest.raises(InputError, match="explicit table"):
        _ = dfa.delta
