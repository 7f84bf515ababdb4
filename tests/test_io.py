"""Tests of `bcirl.models.io`: the `mdp.npz` / `demos.npz` contract, lossless round trips and
the named errors for missing or malformed files."""

from __future__ import annotations

import numpy as np
import pytest

from bcirl.models import (
    Demonstrations,
    Features,
    InputError,
    TabularMDP,
    load_demos,
    load_mdp,
    save_demos,
    save_mdp,
)


def random_dense(seed, num_states=5, num_actions=3):
    rng = np.random.default_rng(seed)
    dense = rng.random((num_states, num_actions, num_states)) * (
        rng.random((num_states, num_actions, num_states)) < 0.5)
    dense[..., 0] += 0.05
    dense /= dense.sum(-1, keepdims=True)
    return rng, dense


def assert_same_mdp(a: TabularMDP, b: TabularMDP) -> None:
    for name in ("next_states", "next_probs", "initial", "terminal"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.dtype == y.dtype, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert (a.horizon, a.discount) == (b.horizon, b.discount)


@pytest.mark.parametrize("kwargs", [dict(horizon=7), dict(discount=0.93)])
def test_sparse_round_trip_is_lossless(tmp_path, kwargs):
    rng, dense = random_dense(0)
    mdp = TabularMDP.from_dense(dense, rng.dirichlet(np.ones(5)), rng.random(5) < 0.4, **kwargs)
    features = Features(rng.normal(size=(5, 3, 2)), ("speed", "lane"))
    save_mdp(tmp_path / "mdp.npz", mdp, features)
    mdp2, features2 = load_mdp(tmp_path / "mdp.npz")
    assert_same_mdp(mdp, mdp2)
    np.testing.assert_array_equal(features.values, features2.values)
    assert features2.names == ("speed", "lane")
    # Saving what was loaded gives the same file contents.
    save_mdp(tmp_path / "again.npz", mdp2, features2)
    with np.load(tmp_path / "mdp.npz") as a, np.load(tmp_path / "again.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])


def test_dense_transitions_and_state_features(tmp_path):
    """The dense `transitions (S, A, S)` form with `(S, D)` features broadcast over actions."""
    rng, dense = random_dense(1)
    state_features = rng.normal(size=(5, 4))
    initial = rng.dirichlet(np.ones(5))
    terminal = np.array([0, 1, 0, 0, 1], bool)
    np.savez(tmp_path / "mdp.npz", transitions=dense, features=state_features,
             initial=initial, terminal=terminal, feature_names=np.array(list("abcd")),
             horizon=np.array(12))
    mdp, features = load_mdp(tmp_path / "mdp.npz")
    assert mdp.horizon == 12 and mdp.discount is None
    np.testing.assert_allclose(mdp.to_dense(), dense, rtol=1e-6)
    np.testing.assert_allclose(mdp.initial, initial, rtol=1e-6)
    np.testing.assert_array_equal(mdp.terminal, terminal)
    assert features.values.shape == (5, 3, 4) and features.names == tuple("abcd")
    for a in range(3):
        np.testing.assert_allclose(features.values[:, a], state_features, rtol=1e-6)


def test_optional_arrays_default(tmp_path):
    _, dense = random_dense(2)
    np.savez(tmp_path / "mdp.npz", transitions=dense, features=np.ones((5, 3, 1)),
             discount=0.5)
    mdp, features = load_mdp(tmp_path / "mdp.npz")
    np.testing.assert_allclose(mdp.initial, np.full(5, 0.2))
    assert not np.asarray(mdp.terminal).any() and mdp.discount == 0.5
    assert features.names == ("f0",)
    sparse = TabularMDP.from_dense(dense, horizon=3)
    np.savez(tmp_path / "sparse.npz", next_states=sparse.next_states,
             next_probs=sparse.next_probs, features=np.ones((5, 1)), horizon=3)
    mdp, _ = load_mdp(tmp_path / "sparse.npz")
    np.testing.assert_allclose(mdp.initial, np.full(5, 0.2))
    assert not np.asarray(mdp.terminal).any()


def test_demos_round_trip_with_and_without_labels(tmp_path):
    rng = np.random.default_rng(3)
    demos = Demonstrations(rng.integers(0, 5, (4, 6)), rng.integers(0, 3, (4, 6)),
                           np.array([6, 1, 3, 6]))
    save_demos(tmp_path / "d.npz", demos)
    loaded, labels = load_demos(tmp_path / "d.npz")
    assert labels is None
    for name in ("states", "actions", "lengths"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(demos, name))
        assert getattr(loaded, name).dtype == getattr(demos, name).dtype
    save_demos(tmp_path / "l.npz", demos, labels=np.array([0, 1, 1, 0]))
    _, labels = load_demos(tmp_path / "l.npz")
    np.testing.assert_array_equal(labels, [0, 1, 1, 0])
    with pytest.raises(InputError, match=r"labels must have shape \(4,\)"):
        save_demos(tmp_path / "bad.npz", demos, labels=np.zeros(3))


def test_missing_files(tmp_path):
    with pytest.raises(InputError, match="MDP file not found: .*nowhere.npz"):
        load_mdp(tmp_path / "nowhere.npz")
    with pytest.raises(InputError, match="demonstrations file not found"):
        load_demos(tmp_path / "nowhere.npz")


def test_unreadable_files(tmp_path):
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(InputError, match=r"MDP file .*text.npz is not a readable .npz"):
        load_mdp(tmp_path / "text.npz")
    with open(tmp_path / "single.npz", "wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(InputError, match="holds a single array, not an .npz archive"):
        load_demos(tmp_path / "single.npz")
    _, dense = random_dense(4)
    np.savez(tmp_path / "objects.npz", transitions=dense, features=np.ones((5, 1)),
             horizon=3, feature_names=np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError, match="array 'feature_names' cannot be read without pickle"):
        load_mdp(tmp_path / "objects.npz")


@pytest.mark.parametrize(
    "arrays, message",
    [
        (dict(transitions=True, horizon=3), r"lacks the array\(s\) \['features'\]"),
        (dict(features=True, horizon=3), r"lacks the array\(s\) \['next_states', 'next_probs'\]"),
        (dict(transitions=True, features=True), "exactly one scalar 'horizon' or 'discount'"),
        (dict(transitions=True, features=True, horizon=3, discount=0.9), "exactly one scalar"),
        (dict(transitions=True, features=True, horizon=2.5), "horizon must be a positive integer"),
        (dict(transitions=True, features=True, horizon=np.array([3, 4])),
         r"'horizon' must be a scalar, got shape \(2,\)"),
        (dict(transitions=True, features=True, discount=1.5), r"discount must lie in \(0, 1\)"),
    ],
)
def test_malformed_mdp_files(tmp_path, arrays, message):
    _, dense = random_dense(5)
    fill = dict(transitions=dense, features=np.ones((5, 2)))
    arrays = {k: (fill[k] if v is True else v) for k, v in arrays.items()}
    np.savez(tmp_path / "mdp.npz", **arrays)
    with pytest.raises(InputError, match=message):
        load_mdp(tmp_path / "mdp.npz")


def test_invalid_arrays_in_files_name_the_array(tmp_path):
    _, dense = random_dense(6)
    bad = dense.copy()
    bad[2, 1, 0] += 0.5
    np.savez(tmp_path / "p.npz", transitions=bad, features=np.ones((5, 2)), horizon=3)
    with pytest.raises(InputError, match=r"transitions must sum to 1.*\(2, 1\)"):
        load_mdp(tmp_path / "p.npz")
    np.savez(tmp_path / "f.npz", transitions=dense, features=np.ones((4, 2)), horizon=3)
    with pytest.raises(InputError, match=r"features have shape \(4, 3, 2\) but the MDP has 5"):
        load_mdp(tmp_path / "f.npz")
    np.savez(tmp_path / "d.npz", states=np.zeros((2, 3)), actions=np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"lacks the array\(s\) \['lengths'\]"):
        load_demos(tmp_path / "d.npz")
    np.savez(tmp_path / "e.npz", states=np.zeros((2, 3)), actions=np.zeros((2, 3)),
             lengths=np.array([3, 5]))
    with pytest.raises(InputError, match=r"lengths\[1\] = 5 must lie in \[1, T=3\]"):
        load_demos(tmp_path / "e.npz")
    np.savez(tmp_path / "g.npz", states=np.zeros((2, 3)), actions=np.zeros((2, 3)),
             lengths=np.array([3, 3]), labels=np.zeros(5))
    with pytest.raises(InputError, match=r"labels must have shape \(2,\)"):
        load_demos(tmp_path / "g.npz")
