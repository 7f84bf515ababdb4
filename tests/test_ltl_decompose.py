"""Tests for tasks/ltl/decompose.py: reach-avoid sub-tasks and the heuristic prior V0."""

import numpy as np
import pytest

from bcirl import InputError
from bcirl.models import value_iteration
from bcirl.tasks.gridworld import grid_mdp
from bcirl.tasks.ltl import (
    distance_to_acceptance,
    heuristic_values,
    labels_from_regions,
    product_mdp,
    reach_avoid_tasks,
    to_dfa,
)

SPEC = "F(r1 & F(r2 & F r3)) & G !o"
ATOMS = ["o", "r1", "r2", "r3"]
SHAPE = (6, 6)
REGIONS = {"r1": [(0, 5)], "r2": [(5, 5)], "r3": [(5, 0)], "o": [(2, 2, 4, 4)]}


@pytest.fixture(scope="module")
def world():
    dfa = to_dfa(SPEC, atoms=ATOMS)
    labels = labels_from_regions(SHAPE, REGIONS, dfa)
    return dfa, labels


def stages(dfa, labels):
    """Automaton states along the goal sequence: start, after r1, after r2, accepted."""
    width = SHAPE[1]
    out = [dfa.initial]
    for cell in [(0, 5), (5, 5), (5, 0)]:
        out.append(dfa.step(out[-1], int(labels[cell[0] * width + cell[1]])))
    return out


def product_values(mdp, labels, dfa, gamma, success=10.0, penalty=-5.0):
    """Exact optimal values of the product MDP with the same rewards (the reference)."""
    prod = product_mdp(mdp.replace(discount=gamma, horizon=None), labels, dfa)
    reward = np.zeros((dfa.num_states, mdp.num_states))
    reward[dfa.accepting] = success
    reward[dfa.sink] = penalty
    v = value_iteration(prod, reward.reshape(-1).astype(np.float32), tol=1e-7).v
    return np.asarray(v).reshape(dfa.num_states, mdp.num_states)


def test_one_sub_task_per_progress_state(world):
    dfa, labels = world
    tasks = reach_avoid_tasks(dfa, labels)
    progress_states = [q for q in range(dfa.num_states)
                       if not dfa.accepting[q] and q != dfa.sink]
    assert sorted(t.state for t in tasks) == progress_states
    assert len(tasks) == 3
    start, after1, after2, done = stages(dfa, labels)
    assert [t.state for t in tasks] == [after2, after1, start]  # solved from the end
    assert [t.distance for t in tasks] == [1, 2, 3]
    bit = {a: 1 << i for i, a in enumerate(dfa.atoms)}
    first = tasks[-1]
    assert first.progress[bit["r1"]] and not first.progress[bit["r2"]]
    assert first.avoid[bit["o"]]
    unseen = bit["o"] | bit["r1"]  # no cell carries both: neither progress nor avoid here
    assert not first.avoid[unseen] and not first.progress[unseen]
    assert reach_avoid_tasks(dfa)[-1].avoid[unseen]
    assert first.stay[0] and first.stay[bit["r2"]]
    assert (first.successor == dfa.delta[start]).all()
    # without labels every label counts: r1 & r2 & r3 at once is one step from acceptance
    assert all(t.distance == 1 for t in reach_avoid_tasks(dfa))
    assert (distance_to_acceptance(dfa)[[dfa.sink, done]] == [-1, 0]).all()


@pytest.mark.parametrize("text, count", [
    ("F a", 1), ("F(a & F b)", 2), ("a U b", 1), ("G a", 0), ("X a", 2),
    ("F a & F b", 3), ("G(a -> F b) & F c", 3),
])
def test_task_count_equals_non_accepting_non_sink_states(text, count):
    dfa = to_dfa(text)
    assert len(reach_avoid_tasks(dfa)) == count == int(
        (~dfa.accepting).sum() - (dfa.sink is not None))


def test_heuristic_values_are_sensible(world):
    dfa, labels = world
    mdp = grid_mdp(*SHAPE, discount=0.95)
    v0 = heuristic_values(mdp, labels, dfa)
    assert v0.shape == (dfa.num_states, 36) and v0.dtype == np.float32
    start, after1, after2, done = stages(dfa, labels)
    assert (v0[done] == 10.0).all() and (v0[dfa.sink] == -5.0).all()
    obstacle = (labels & (1 << dfa.atoms.index("o"))) > 0
    free = ~obstacle
    for q in (start, after1, after2):
        assert (v0[q][obstacle] == -5.0).all()  # obstacle cells low
        assert (v0[q][free] > 0).all() and (v0[q] <= 10).all()
    # higher near the next region: in the first sub-task, values fall with distance to r1
    rows, cols = np.divmod(np.arange(36), 6)
    to_r1 = np.abs(rows - 0) + np.abs(cols - 5)
    near, far = free & (to_r1 <= 2), free & (to_r1 >= 6)
    assert v0[start][near].min() > v0[start][far].max()
    # monotone along the sequence: a goal reached never lowers the value of a free cell
    # (equal where the remaining goals lie on the way anyway) and raises it on average
    for before, after in [(start, after1), (after1, after2), (after2, done)]:
        assert (v0[before][free] <= v0[after][free] + 1e-5).all()
        assert v0[before][free].mean() < v0[after][free].mean()


def test_values_increase_along_the_greedy_path(world):
    dfa, labels = world
    mdp = grid_mdp(*SHAPE, discount=0.9)
    v0 = heuristic_values(mdp, labels, dfa).reshape(-1)
    prod = product_mdp(mdp, labels, dfa)
    nxt = np.asarray(prod.next_states)[..., 0]
    terminal = np.asarray(prod.terminal)
    p = 0 * 36 + 0  # start state (automaton initial, cell (0, 0): no label)
    values = [v0[p]]
    for _ in range(40):
        if terminal[p]:
            break
        p = int(nxt[p, np.argmax(v0[nxt[p]])])
        values.append(v0[p])
    assert dfa.accepting[p // 36]
    assert np.all(np.diff(values) > 0)


@pytest.mark.parametrize("slip", [0.0, 0.2])
def test_exact_on_the_visitable_product_states_of_a_goal_sequence(world, slip):
    dfa, labels = world
    mdp = grid_mdp(*SHAPE, slip=slip, discount=0.9)
    v0 = heuristic_values(mdp, labels, dfa)
    exact = product_values(mdp, labels, dfa, 0.9)
    visitable = np.zeros_like(v0, bool)
    visitable[dfa.delta[:, labels], np.arange(36)[None, :]] = True
    assert np.allclose(v0[visitable], exact[visitable], atol=1e-3)


def test_cyclic_specification_is_bounded_and_finite():
    dfa = to_dfa("G(a -> F b) & F c & G !o")
    labels = labels_from_regions((5, 5), {"a": [(0, 0)], "b": [(4, 4)], "c": [(0, 4)],
                                          "o": [(2, 2)]}, dfa)
    mdp = grid_mdp(5, 5, discount=0.9)
    v0 = heuristic_values(mdp, labels, dfa, success_reward=1.0, obstacle_penalty=-1.0)
    assert np.isfinite(v0).all() and v0.min() >= -1.0 and v0.max() <= 1.0
    exact = product_values(mdp, labels, dfa, 0.9, 1.0, -1.0)
    # a heuristic: close to, never above, the optimal value where the product can be
    visitable = np.zeros_like(v0, bool)
    visitable[dfa.delta[:, labels], np.arange(25)[None, :]] = True
    assert (v0[visitable] <= exact[visitable] + 1e-4).all()


def test_options_and_errors(world):
    dfa, labels = world
    mdp = grid_mdp(*SHAPE, horizon=20)  # finite horizon: discount 0.95 by default
    v_default = heuristic_values(mdp, labels, dfa)
    v_low = heuristic_values(mdp, labels, dfa, discount=0.5, obstacle_penalty=-1.0)
    start = dfa.initial
    assert v_low[start].max() < v_default[start].max()
    assert (v_low[dfa.sink] == -1.0).all()
    with pytest.raises(InputError, match="discount"):
        heuristic_values(mdp, labels, dfa, discount=1.0)
    with pytest.raises(InputError, match="shape"):
        heuristic_values(mdp, labels[:5], dfa)
    with pytest.raises(InputError, match="unsatisfiable"):
        heuristic_values(mdp, labels, to_dfa("F r1 & G !r1 & G !o", atoms=ATOMS))
    with pytest.raises(InputError, match="unsatisfiable"):
        reach_avoid_tasks(to_dfa("a & !a"))


def test_prior_over_thirty_atoms_equals_the_prior_over_the_atoms_used():
    """Atoms the formula ignores change the alphabet (2 ** 30 labels, only the shown ones
    tabulated), not the prior."""
    spec = "F(r1 & F(r2 & F r3)) & G !o"
    wide_atoms = ATOMS + [f"x{i}" for i in range(26)]
    wide = to_dfa(spec, atoms=wide_atoms)
    narrow = to_dfa(spec, atoms=ATOMS)
    regions = dict(REGIONS, x3=[(1, 1)], x25=[(0, 0, 2, 6)])
    mdp = grid_mdp(*SHAPE, discount=0.95)
    v_wide = heuristic_values(mdp, labels_from_regions(SHAPE, regions, wide), wide)
    v_narrow = heuristic_values(mdp, labels_from_regions(SHAPE, REGIONS, narrow), narrow)
    order = [narrow.residuals.index(r) for r in wide.residuals]
    np.testing.assert_allclose(v_wide, v_narrow[order], atol=1e-5)
    wide_labels = labels_from_regions(SHAPE, regions, wide)
    tasks = reach_avoid_tasks(wide, wide_labels)
    shown = np.unique(wide_labels)
    assert len(tasks) == 3 and (tasks[0].letters == shown).all() and len(shown) == 7
    with pytest.raises(InputError, match="pass the MDP's labels"):
        reach_avoid_tasks(wide)


def test_a_masked_mdp_gets_the_values_of_its_available_actions():
    """With an action mask the heuristic plans over the available actions only: still exact
    on the visitable states of a goal sequence (against the masked product's optimal values)
    and different from the unmasked heuristic."""
    dfa = to_dfa(SPEC, atoms=ATOMS)
    labels = labels_from_regions(SHAPE, REGIONS, dfa)
    base = grid_mdp(*SHAPE, slip=0.1, discount=0.9)
    rng = np.random.default_rng(4)
    mask = rng.random((base.num_states, base.num_actions)) < 0.5
    mask[np.arange(base.num_states), rng.integers(0, base.num_actions, base.num_states)] = True
    mdp = base.replace(action_mask=mask)
    v0 = heuristic_values(mdp, labels, dfa)
    exact = product_values(mdp, labels, dfa, 0.9)
    visitable = np.zeros_like(v0, bool)
    visitable[dfa.delta[:, labels], np.arange(36)[None, :]] = True
    assert np.allclose(v0[visitable], exact[visitable], atol=1e-3)
    assert not np.allclose(v0, heuristic_values(base, labels, dfa), atol=1e-2)
