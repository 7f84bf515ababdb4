"""The temporal-logic gridworld against a plain-Python reference; layouts and the grid file."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bcirl.models import InputError
from bcirl.tasks import ltl
from bcirl.tasks import ltl_gridworld as G
from bcirl.tasks import ltl_layout as L
from bcirl.tasks.gridworld import grid_mdp

GOALS = ("r1", "r2", "r3")
MOVES = {0: (0, 0), 1: (-1, 0), 2: (1, 0), 3: (0, -1), 4: (0, 1)}


def layout_labels(layout, atoms):
    """Plain-Python reference: `(S,)` labels, bit i set iff `atoms[i]` holds in the cell
    (atoms without a region never hold)."""
    labels = np.zeros(layout.num_cells, np.int64)
    width = layout.shape[1]
    for i, atom in enumerate(atoms):
        for r, c in layout.regions.get(atom, ()):
            labels[r * width + c] |= 1 << i
    return labels


def sequence_dfa(goals, avoid):
    """The minimal DFA of `F(g1 & F(g2 & ... F gn)) & G !avoid`, built by hand (a reference
    for the library's automaton): state k < n waits for `goals[k]`, state n accepts, state
    n + 1 is the rejecting sink; a label may advance several goals at once."""
    atoms = tuple(sorted({*goals, avoid}))
    bit = {a: 1 << i for i, a in enumerate(atoms)}
    n = len(goals)
    delta = np.zeros((n + 2, 1 << len(atoms)), np.int32)
    for label in range(1 << len(atoms)):
        for k in range(n + 1):
            j = k
            while j < n and label & bit[goals[j]]:
                j += 1
            delta[k, label] = n + 1 if label & bit[avoid] else j
        delta[n + 1, label] = n + 1
    return ltl.DFA(atoms, delta, np.arange(n + 2) == n, initial=0, sink=n + 1)


def _params(layout, dfa, *, slip=0.0, max_steps=None, **kwargs):
    labels = layout_labels(layout, dfa.atoms)
    mdp = grid_mdp(*layout.shape, slip=slip, discount=0.99)
    return G.make_params(mdp, labels, dfa.delta, dfa.accepting, dfa.initial,
                         width=layout.shape[1], start=layout.start_index,
                         max_steps=max_steps or layout.max_steps, **kwargs)


class ReferenceGrid:
    """Plain Python: cells as (row, col), regions as sets, the specification tracked by hand
    (how many goals reached in order; an obstacle violates it)."""

    def __init__(self, layout, max_steps):
        self.layout, self.max_steps = layout, max_steps
        self.regions = {a: set(cells) for a, cells in layout.regions.items()}

    def advance(self, stage, cell):
        if cell in self.regions["o"]:
            return -1
        while stage < len(GOALS) and cell in self.regions[GOALS[stage]]:
            stage += 1
        return stage

    def reset(self):
        return self.layout.start, self.advance(0, self.layout.start), 0

    def step(self, state, action):
        (r, c), stage, t = state
        dr, dc = MOVES[action]
        h, w = self.layout.shape
        cell = (min(max(r + dr, 0), h - 1), min(max(c + dc, 0), w - 1))
        stage, t = self.advance(stage, cell), t + 1
        reward = 10.0 if stage == len(GOALS) else (-5.0 if stage == -1 else 0.0)
        done = stage in (-1, len(GOALS)) or t >= self.max_steps
        return (cell, stage, t), reward, done


@pytest.mark.parametrize("seed", range(6))
def test_step_env_matches_plain_python_reference(seed):
    layout = L.thesis_grid()
    dfa = sequence_dfa(GOALS, "o")
    params = _params(layout, dfa, max_steps=40)
    ref = ReferenceGrid(layout, 40)
    rng = np.random.default_rng(seed)
    step = jax.jit(G.step_env)
    obs, state = G.reset_env(jax.random.key(seed), params)
    ref_state = ref.reset()
    key = jax.random.key(seed)
    for _ in range(40):
        # bias towards down/right/up so that episodes reach the regions
        action = int(rng.choice(5, p=[0.05, 0.3, 0.2, 0.15, 0.3]))
        key, sub = jax.random.split(key)
        obs, state, reward, done, info = step(sub, state, action, params)
        ref_state, ref_reward, ref_done = ref.step(ref_state, action)
        (r, c), stage, t = ref_state
        assert int(state.cell) == r * layout.shape[1] + c
        assert int(state.q) == (dfa.sink if stage == -1 else stage)
        assert int(obs) == int(state.q) * layout.num_cells + int(state.cell)
        assert int(state.time) == t
        assert float(reward) == ref_reward
        assert bool(done) == ref_done
        assert bool(info.success) == (stage == 3) and bool(info.violated) == (stage == -1)
        if ref_done:
            break


_STEP = jax.jit(G.step_env)
_THESIS = _params(L.thesis_grid(), sequence_dfa(GOALS, "o"), max_steps=30)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 4), min_size=1, max_size=30), st.integers(0, 2 ** 31 - 1))
def test_step_env_matches_reference_on_any_action_sequence(actions, seed):
    ref = ReferenceGrid(L.thesis_grid(), 30)
    _, state = G.reset_env(jax.random.key(seed), _THESIS)
    ref_state = ref.reset()
    for action in actions:
        _, state, reward, done, _ = _STEP(jax.random.key(seed), state, action, _THESIS)
        ref_state, ref_reward, ref_done = ref.step(ref_state, action)
        (r, c), stage, _ = ref_state
        assert (int(state.cell), float(reward), bool(done)) == (r * 8 + c, ref_reward, ref_done)
        assert int(state.q) == (4 if stage == -1 else stage)
        if done:
            break


def test_random_sequences_hit_every_outcome_and_match_reference():
    """Many random episodes with the library automaton of the specification."""
    layout = L.thesis_grid()
    dfa = ltl.to_dfa(L.THESIS_SPEC)
    params = _params(layout, dfa, max_steps=60)
    ref = ReferenceGrid(layout, 60)
    rng = np.random.default_rng(0)
    outcomes = set()
    episodes = 300
    actions = rng.choice(5, size=(episodes, 60), p=[0.05, 0.3, 0.2, 0.15, 0.3])

    def episode(key, acts):
        def body(state, action):
            _, nxt, reward, done, _ = G.step_env(key, state, action, params)
            return nxt, (nxt.cell, reward, done)

        return jax.lax.scan(body, G.reset_env(key, params)[1], acts)[1]

    run = jax.jit(jax.vmap(episode))
    cells, rewards, dones = run(jax.random.split(jax.random.key(1), episodes), actions)
    for e in range(episodes):
        state = ref.reset()
        for t in range(60):
            state, reward, done = ref.step(state, int(actions[e, t]))
            assert int(cells[e, t]) == state[0][0] * 8 + state[0][1]
            assert float(rewards[e, t]) == reward and bool(dones[e, t]) == done
            if done:
                outcomes.add(reward)
                break
    assert outcomes == {10.0, -5.0, 0.0}  # successes, violations and timeouts all occurred


def test_auto_reset_step_restarts_after_done():
    layout = L.thesis_grid()
    params = _params(layout, sequence_dfa(GOALS, "o"), max_steps=3)
    _, state = G.reset_env(jax.random.key(0), params)
    for t in range(3):
        obs, state, _, done, info = G.step(jax.random.key(t), state, jnp.int32(4), params)
    assert bool(done) and bool(info.timeout)
    assert int(state.time) == 0 and int(state.cell) == layout.start_index
    assert int(obs) == layout.start_index  # q0 = 0 for the sequence automaton


def test_slip_successors_follow_the_mdp_probabilities():
    layout = L.thesis_grid()
    params = _params(layout, sequence_dfa(GOALS, "o"), slip=0.5)
    state = G.EnvState(jnp.int32(3 * 8 + 3), jnp.int32(0), jnp.int32(0))
    keys = jax.random.split(jax.random.key(0), 20000)
    _, nxt, *_ = jax.vmap(G.step_env, in_axes=(0, None, None, None))(keys, state, 4, params)
    counts = np.bincount(np.asarray(nxt.cell), minlength=64)
    expected = {27: 0.1, 19: 0.1, 35: 0.1, 26: 0.1, 28: 0.6}  # stay up down left right(+0.5)
    for cell, p in expected.items():
        assert abs(counts[cell] / 20000 - p) < 0.015
    assert counts.sum() == sum(counts[c] for c in expected)


def test_params_vmap_over_max_steps():
    layout = L.thesis_grid()
    p1 = _params(layout, sequence_dfa(GOALS, "o"), max_steps=1)
    p5 = _params(layout, sequence_dfa(GOALS, "o"), max_steps=5)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), p1, p5)
    _, state = G.reset_env(jax.random.key(0), p1)
    out = jax.vmap(G.step_env, in_axes=(None, None, None, 0))(jax.random.key(0), state, 0, both)
    np.testing.assert_array_equal(out[3], [True, False])


def test_optimal_values_and_success_probability():
    layout = L.thesis_grid()
    params = _params(layout, sequence_dfa(GOALS, "o"), max_steps=100)
    v = np.asarray(G.optimal_values(params, 0.9))
    # the shortest satisfying path has 14 moves: V = 10 * 0.9 ** 13 at the start
    np.testing.assert_allclose(v[0, layout.start_index], 10 * 0.9 ** 13, rtol=1e-5)
    uniform = jnp.full((G.num_observations(params), 5), 0.2)
    exact = float(G.success_probability(params, uniform))
    run = jax.jit(jax.vmap(lambda k: _uniform_episode(k, params)))
    won = np.asarray(run(jax.random.split(jax.random.key(0), 40000)))
    assert abs(won.mean() - exact) < 4 * np.sqrt(exact * (1 - exact) / won.size) + 1e-4
    greedy = jax.nn.one_hot(jnp.argmax(_optimal_q(params, 0.9), axis=-1), 5)
    assert float(G.success_probability(params, greedy)) == pytest.approx(1.0)
    np.testing.assert_allclose(G.policy_values(params, greedy, 0.9), v, atol=1e-4)
    assert float(G.policy_values(params, uniform, 0.9)[0, layout.start_index]) < 0.5


def test_thesis_grid_at_ten_by_ten():
    layout = L.thesis_grid_10()
    assert layout.shape == (10, 10) and layout.start == (9, 0) and layout.max_steps == 100
    params = _params(layout, sequence_dfa(GOALS, "o"), max_steps=100)
    v = np.asarray(G.optimal_values(params, 0.9))
    # by hand: 3 moves up into R1, 2 down and 8 right into R2, 7 up into R3: 20 moves
    np.testing.assert_allclose(v[0, layout.start_index], 10 * 0.9 ** 19, rtol=1e-5)
    uniform = jnp.full((G.num_observations(params), 5), 0.2)
    small = _params(L.thesis_grid(), sequence_dfa(GOALS, "o"), max_steps=100)
    p10 = float(G.success_probability(params, uniform))
    p8 = float(G.success_probability(small, jnp.full((G.num_observations(small), 5), 0.2)))
    assert 0.0 < p10 < p8  # a random walk finds the larger task less often


def _uniform_episode(key, params):
    _, state = G.reset_env(key, params)

    def body(carry, k):
        state, finished, won = carry
        k_a, k_s = jax.random.split(k)
        _, nxt, _, done, info = G.step_env(k_s, state, jax.random.randint(k_a, (), 0, 5), params)
        won = won | (~finished & info.success)
        return (nxt, finished | done, won), None

    init = (state, jnp.array(False), jnp.array(False))
    (_, _, won), _ = jax.lax.scan(body, init, jax.random.split(key, 100))
    return won


def _optimal_q(params, gamma):
    v = G.optimal_values(params, gamma).reshape(-1)
    nxt, probs, reward, ends = G._product_successors(params)
    return jnp.sum(probs * (reward + gamma * jnp.where(ends, 0.0, v[nxt])), axis=-1)


def test_dead_states_and_observation_features():
    dfa = sequence_dfa(GOALS, "o")
    np.testing.assert_array_equal(G.dead_states(dfa.delta, dfa.accepting),
                                  [False, False, False, False, True])
    params = _params(L.thesis_grid(), dfa)
    feats = np.asarray(G.observation_features(params))
    assert feats.shape == (5 * 64, 64 + 2 + 5)
    obs = 2 * 64 + 9  # q = 2, cell (1, 1)
    assert feats[obs, 9] == 1 and feats[obs, 64 + 2 + 2] == 1 and feats[obs].sum() == 2 + 2 / 7


def test_make_params_rejects_bad_input():
    layout = L.thesis_grid()
    dfa = sequence_dfa(GOALS, "o")
    labels = layout_labels(layout, dfa.atoms)
    mdp = grid_mdp(8, 8, discount=0.99)
    with pytest.raises(InputError, match="start cell"):
        G.make_params(mdp, labels, dfa.delta, dfa.accepting, 0, width=8, start=2 * 8 + 2)
    with pytest.raises(InputError, match="labels"):
        G.make_params(mdp, labels[:10], dfa.delta, dfa.accepting, 0, width=8, start=0)
    with pytest.raises(InputError, match="alphabet"):
        G.make_params(mdp, labels + 16, dfa.delta, dfa.accepting, 0, width=8, start=0)
    with pytest.raises(InputError, match="max_steps"):
        G.make_params(mdp, labels, dfa.delta, dfa.accepting, 0, width=8, start=0, max_steps=0)
    with pytest.raises(InputError, match="alphabet"):  # a table over 12 letters: ids < 12
        G.make_params(mdp, np.full_like(labels, 12), dfa.delta[:, :12], dfa.accepting, 0,
                      width=8, start=0)


def test_environment_bundles_the_task():
    params = _params(L.thesis_grid(), sequence_dfa(GOALS, "o"))
    env = G.environment(params)
    assert (env.num_observations, env.num_actions) == (5 * 64, 5)
    assert env.reset is G.reset_env and env.step is G.step
    np.testing.assert_array_equal(env.features, G.observation_features(params))


def test_thesis_labels_agree_with_the_library():
    layout = L.thesis_grid()
    dfa = ltl.to_dfa(L.THESIS_SPEC)
    np.testing.assert_array_equal(layout_labels(layout, dfa.atoms),
                                  ltl.labels_from_regions(layout.shape, layout.regions, dfa))
    hand = sequence_dfa(GOALS, "o")
    assert hand.atoms == dfa.atoms and hand.num_states == dfa.num_states


def test_load_layout_round_trip_and_errors(tmp_path):
    path = tmp_path / "grid.json"
    path.write_text(json.dumps({"shape": [4, 5], "start": [3, 0], "slip": 0.1, "max_steps": 30,
                                "regions": {"a": [[0, 4]], "o": [[1, 1], [2, 2]]}}))
    layout = L.load_layout(path)
    assert layout.shape == (4, 5) and layout.start_index == 15 and layout.max_steps == 30
    assert layout.regions["o"] == ((1, 1), (2, 2))
    with pytest.raises(InputError, match="does not exist"):
        L.load_layout(tmp_path / "missing.json")
    for bad, match in [({"shape": [4, 5], "start": [9, 0], "regions": {}}, "outside"),
                       ({"shape": [4, 5], "regions": {}}, "needs the keys"),
                       ({"shape": [4, 5], "start": [0, 0], "regions": {"A": [[0, 0]]}}, "atom"),
                       ({"shape": [4, 5], "start": [0, 0], "regions": {}, "x": 1}, "unknown")]:
        path.write_text(json.dumps(bad))
        with pytest.raises(InputError, match=match):
            L.load_layout(path)
    path.write_text("{not json")
    with pytest.raises(InputError, match="JSON"):
        L.load_layout(path)


_GOOD = {"shape": [4, 5], "start": [3, 0], "regions": {"a": [[0, 4]]}}


@pytest.mark.parametrize("change, match", [  # issue 9, item 9: refused, never coerced
    ({"shape": ["4", 5]}, "height must be an integer, got '4'"),
    ({"shape": [4.7, 5]}, "height must be an integer, got 4.7"),
    ({"shape": [4, None]}, "width must be an integer, got None"),
    ({"shape": [True, 5]}, "height must be an integer, got True"),
    ({"shape": [0, 5]}, "height must lie in"),
    ({"shape": [100_000, 100_000]}, "10,000,000,000 cells; at most 250,000"),
    ({"shape": "45"}, "shape must be \\[height, width\\]"),
    ({"max_steps": 2.9}, "max_steps must be an integer, got 2.9"),
    ({"max_steps": None}, "max_steps must be an integer"),
    ({"max_steps": 10**12}, "max_steps must lie in \\[1, 1,000,000\\]"),
    ({"slip": "0.1"}, "slip must be a number in \\[0, 1\\]"),
    ({"slip": None}, "slip must be a number"),
    ({"slip": 1.5}, "slip must be a number in \\[0, 1\\], got 1.5"),
    ({"regions": {"a": ["03"]}}, "region a, cell 0: a cell is \\[row, col\\], got '03'"),
    ({"regions": {"a": [[0, 4], [True, 3]]}}, "region a, cell 1: the row must be an integer"),
    ({"regions": {"a": [[0, 4.0]]}}, "the column must be an integer, got 4.0"),
    ({"regions": {"a": [[10**30, 3]]}}, "lies outside the 4 x 5 grid"),
    ({"regions": {"a": "ab"}}, "region a: a region is a list"),
    ({"regions": {"true": [[0, 0]]}}, "region name 'true'"),
    ({"regions": [["a", [0, 0]]]}, "regions must map each atom"),
    ({"start": "30"}, "start: a cell is \\[row, col\\]"),
    ({"start": None}, "start: a cell is"),
])
def test_load_layout_refuses_wrong_types_and_sizes(tmp_path, change, match):
    path = tmp_path / "grid.json"
    path.write_text(json.dumps(_GOOD | change))
    with pytest.raises(InputError, match=match):
        L.load_layout(path)


@pytest.mark.parametrize("raw, match", [
    (b'{"shape": [4, 5], "\xff": 1}', "not UTF-8 text: byte 19"),
    (b"[" * 100_000 + b"]" * 100_000, "nests its JSON too deeply"),
    (b'{"shape": [4, 5], "start": [3, 0], "regions": {}, "slip": NaN}', "NaN is not a JSON"),
    (b"", "not readable JSON"),
])
def test_load_layout_refuses_bad_bytes(tmp_path, raw, match):
    path = tmp_path / "grid.json"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=match):
        L.load_layout(path)
    with pytest.raises(InputError, match="cannot be read"):
        L.load_layout("grid\0.json")


def test_oversized_grid_file_is_refused_before_reading(tmp_path, monkeypatch):
    path = tmp_path / "grid.json"
    path.write_text(json.dumps(_GOOD))
    monkeypatch.setattr(L, "MAX_FILE_BYTES", 10)
    with pytest.raises(InputError, match="bytes; at most 10 are supported"):
        L.load_layout(path)


def test_layout_api_takes_numpy_integers_and_keeps_plain_types():
    layout = L.GridLayout((np.int64(4), np.int32(5)), {"a": [(np.int64(0), 4)]}, (3, 0),
                          slip=np.float32(0.25), max_steps=np.int64(7))
    assert layout.shape == (4, 5) and type(layout.shape[0]) is int and layout.slip == 0.25
    assert type(layout.max_steps) is int and layout.regions == {"a": ((0, 4),)}


def test_large_grid_params_need_no_cells_squared_memory():
    # the start cell used to become a row of np.eye(S): 8 * S^2 bytes (S = 250,000: 500 GB)
    layout = L.GridLayout((500, 500), {"a": [(0, 499)], "o": [(1, 1)]}, (499, 0))
    dfa = ltl.to_dfa("F a & G !o")
    params = _params(layout, dfa)
    assert params.start_cdf.shape == (250_000,) and float(params.start_cdf[-1]) == 1.0
