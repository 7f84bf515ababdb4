"""Tests of `bcirl.models.io`: the `mdp.npz` / `demos.npz` contract, lossless round trips and
the named errors for missing or malformed files."""

from __future__ import annotations

import io
import zipfile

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


# ---------------------------------------------------------------------------------------------
# Reliability (issue 9): every failure of reading an archive is one accurate InputError.
# ---------------------------------------------------------------------------------------------


def valid_files(folder):
    rng, dense = random_dense(7)
    mdp = TabularMDP.from_dense(dense, horizon=6)
    save_mdp(folder / "mdp.npz", mdp, Features(rng.normal(size=(5, 3, 2))))
    save_demos(folder / "demos.npz", Demonstrations(np.zeros((2, 3), int), np.zeros((2, 3), int),
                                                     np.array([1, 1])))
    return folder / "mdp.npz", folder / "demos.npz"


def test_empty_text_and_corrupt_archives(tmp_path):
    """Item 5: no EOFError or BadZipFile traceback, and no message about pickled data."""
    mdp_path, demos_path = valid_files(tmp_path)
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty.npz is not a readable .npz archive: it is empty "
                       r"\(0 bytes\)"):
        load_mdp(tmp_path / "empty.npz")
    (tmp_path / "text.npz").write_text("states,actions\n0,1\n")
    with pytest.raises(InputError, match="it holds text, not a zip archive") as err:
        load_demos(tmp_path / "text.npz")
    assert "pickle" not in str(err.value)
    raw = demos_path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match="cut.npz is not a readable .npz archive: the zip "
                       "archive is corrupt or truncated"):
        load_demos(tmp_path / "cut.npz")
    flipped = bytearray(raw)
    flipped[raw.index(b"NUMPY") + 130] ^= 0xFF  # a data byte of the first member
    (tmp_path / "crc.npz").write_bytes(bytes(flipped))
    with pytest.raises(InputError, match=r"crc.npz: array 'states' is corrupt or truncated "
                       r"\(BadZipFile: Bad CRC-32"):
        load_demos(tmp_path / "crc.npz")
    (tmp_path / "folder.npz").mkdir()
    with pytest.raises(InputError, match="it is a folder"):
        load_mdp(tmp_path / "folder.npz")


def test_truncated_member_is_named_as_truncated_not_pickled(tmp_path):
    """Item 5: a member whose .npy header promises more data than it holds."""
    buf = io.BytesIO()
    np.save(buf, np.zeros((2, 3), np.int64))
    member = buf.getvalue()[:-8]  # one element short
    with zipfile.ZipFile(tmp_path / "d.npz", "w") as z:
        z.writestr("states.npy", member)
        z.writestr("actions.npy", member)
        z.writestr("lengths.npy", member)
        z.writestr("notes.txt", "hello")
    with pytest.raises(InputError, match=r"d.npz: array 'states' is truncated: its header "
                       r"declares shape \(2, 3\).*48 bytes.*only 40") as err:
        load_demos(tmp_path / "d.npz")
    assert "pickle" not in str(err.value)
    # A header promising 8 TB is refused before anything is allocated.
    huge = io.BytesIO()
    np.lib.format.write_array_header_1_0(huge, {"descr": "<f8", "fortran_order": False,
                                                "shape": (10**12,)})
    with zipfile.ZipFile(tmp_path / "huge.npz", "w") as z:
        for name in ("states", "actions", "lengths"):
            z.writestr(f"{name}.npy", huge.getvalue())
    with pytest.raises(InputError, match=r"'states' is truncated.*8,000,000,000,000 bytes"):
        load_demos(tmp_path / "huge.npz")
    with zipfile.ZipFile(tmp_path / "e.npz", "w") as z:
        for name in ("states", "actions"):
            z.writestr(f"{name}.npy", buf.getvalue())
        z.writestr("lengths", b"not an array")
    with pytest.raises(InputError, match=r"array 'lengths' is not a .npy array"):
        load_demos(tmp_path / "e.npz")


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(horizon=np.array(np.nan)), "horizon must be a positive integer, got nan"),
        (dict(horizon=np.array(np.inf)), "horizon must be a positive integer, got inf"),
        (dict(horizon=np.array("six")), "got the string 'six'"),
        (dict(horizon=np.array("6")), r"got the string '6' \(strings are not numbers\)"),
        (dict(horizon=np.array(2**40)), "horizon must be at most 1,000,000"),
        (dict(horizon=None, discount=np.array("high")), "discount must lie in.*string 'high'"),
        (dict(features=np.full((5, 3, 2), "1.0")), "features must hold real numbers, got strings"),
        (dict(features=np.full((5, 3, 2), 1e30)), r"beyond the bound 1e\+06 on \|features\|"),
        (dict(next_probs="str"), "next_probs must hold real numbers, got strings"),
        (dict(next_states="big"), r"next_states has state index 4294967296 at \(0, 0, 0\)"),
        (dict(next_states=np.zeros((5, 0, 1), int), next_probs=np.zeros((5, 0, 1))),
         r"at least one state and one action"),
        (dict(next_states=np.zeros((0, 3, 1), int), next_probs=np.zeros((0, 3, 1)),
              features=np.zeros((0, 3, 2))), "at least one state and one action"),
        (dict(features=np.zeros((5, 3, 0))), r"at least one feature \(D >= 1\)"),
        (dict(transitions=np.full((5, 3, 5), 0.2)), "holds both 'transitions' and"),
        (dict(feature_names=np.array([1, 2])), "feature_names must hold strings"),
    ],
)
def test_bad_scalars_dtypes_and_sizes_in_mdp_files(tmp_path, change, message):
    """Item 6: each refused with a message naming the file, never a traceback."""
    mdp_path, _ = valid_files(tmp_path)
    with np.load(mdp_path) as f:
        arrays = {k: f[k] for k in f.files}
    for key, value in change.items():
        if value is None:
            del arrays[key]
        elif isinstance(value, str) and value == "str":
            arrays[key] = arrays[key].astype(str)
        elif isinstance(value, str) and value == "big":
            arrays[key] = arrays[key].astype(np.int64) + 2**32
        else:
            arrays[key] = value
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputError, match=message) as err:
        load_mdp(tmp_path / "bad.npz")
    assert "bad.npz" in str(err.value)


def test_constructor_errors_name_the_file(tmp_path):
    np.savez(tmp_path / "d.npz", states=np.array([[0, 2**32 + 1]]), actions=np.zeros((1, 2)),
             lengths=np.array([2]))
    with pytest.raises(InputError, match=r"d.npz: states has index 4294967297 at \(0, 1\)"):
        load_demos(tmp_path / "d.npz")
