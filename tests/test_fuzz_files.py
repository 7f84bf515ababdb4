"""Fuzz test of the `mdp.npz` / `demos.npz` file contract (hypothesis).

Archives are made by mutating one small valid pair, so valid cases keep its shapes: wrong
shapes and dtypes (strings, bools, objects, complex), NaN/inf, huge and negative values
(2^31, 2^32 + 8, -1), missing and extra members, bad scalars, and corrupt bytes (truncated,
flipped, empty, text). Loading must either succeed with exactly the data in the files (an
int32 wrap that reads 2^32 + 8 as 8 fails here) or raise `InputError`, and nothing else; the
CLI must exit 2 with one line on stderr for every broken pair. Example counts come from the
hypothesis profile (tests/conftest.py: "ci" by default, HYPOTHESIS_PROFILE=long for more).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from bcirl import cli
from bcirl.models import InputError, load_demos, load_mdp

S, A, HORIZON = 4, 2, 6


def base_mdp() -> dict[str, np.ndarray]:
    """A valid sparse MDP: action a moves a step right with probability 0.8, else stays."""
    s = np.arange(S)[:, None]
    a = np.arange(A)[None, :]
    next_states = np.stack(np.broadcast_arrays(np.minimum(s + a, S - 1), s), -1)
    return dict(next_states=next_states.astype(np.int64),
                next_probs=np.broadcast_to([0.8, 0.2], (S, A, 2)).copy(),
                initial=np.full(S, 1.0 / S), terminal=np.zeros(S, bool),
                features=np.linspace(-1.0, 1.0, S * A * 2).reshape(S, A, 2),
                feature_names=np.array(["speed", "lane"]), horizon=np.array(HORIZON))


def base_demos() -> dict[str, np.ndarray]:
    """Three demonstrations the MDP can produce (padding after each length)."""
    return dict(states=np.array([[0, 1, 2, 3, 3], [1, 1, 2, 2, 3], [3, 3, 0, 0, 0]]),
                actions=np.array([[1, 1, 1, 0, 0], [0, 1, 0, 1, 1], [0, 1, 1, 0, 0]]),
                lengths=np.array([5, 4, 2]), labels=np.array([0, 1, 0]))


def dense(arrays):
    out = np.zeros((S, A, S))
    for k in range(arrays["next_states"].shape[-1]):
        np.add.at(out, (np.arange(S)[:, None], np.arange(A)[None, :],
                        np.asarray(arrays["next_states"][..., k]).astype(int)),
              arrays["next_probs"][..., k])
    return out


VALUES = [np.nan, np.inf, -np.inf, 2**31, 2**32 + 8, 2**32 + 1, -1, -(2**31), 2**63 - 1,
          1e30, 1e300, 0.5, 1.0e6 + 1, 0, 1, 3, 4]
DTYPES = [str, bool, object, complex, "S", np.float32, np.float64, np.int8, np.uint8,
          np.int32, np.uint64]
INDEX_MEMBERS = ("next_states", "states", "actions", "lengths", "horizon")
SCALARS = [np.nan, np.inf, -1, 0, 2.5, 6.0, 2**40, 1e300, "six", "6", b"6", True,
           np.array([6, 6]), np.array([])]


def set_value(array: np.ndarray, flat: int, value) -> np.ndarray:
    """`array` with one element set to `value`, in a dtype that holds it exactly."""
    if array.size == 0:
        return array
    if array.dtype.kind not in "biuf":  # names: a number among strings makes an object array
        target = object
    elif isinstance(value, float) or array.dtype.kind not in "iu":
        target = np.float64
    else:
        target = np.int64
    out = array.astype(target).copy()
    out.flat[flat % out.size] = value
    return out


def recast(arrays: dict, how: str) -> None:
    """Change the dtype of every member of `arrays` of the kind `how` names, in place: "int32"
    (64-bit integers to int32), "float_indices" (integers to float64), "float32" (floats)."""
    for name, x in list(arrays.items()):
        x = np.asarray(x)
        if how == "int32" and x.dtype.kind == "i":
            arrays[name] = x.astype(np.int32)
        elif how == "float_indices" and x.dtype.kind == "i":
            arrays[name] = x.astype(np.float64)
        elif how == "float32" and x.dtype.kind == "f":
            arrays[name] = x.astype(np.float32)


@st.composite
def mutation(draw, members: list[str]):
    """One change to a dict of arrays: `(description, function)`."""
    kind = draw(st.sampled_from(["value", "value", "wrap", "wrap", "dtype", "shape", "drop",
                                 "extra", "scalar", "valid"]))
    member = draw(st.sampled_from(members))
    if kind == "wrap":
        indices = [m for m in members if m in INDEX_MEMBERS]
        member = draw(st.sampled_from(indices or members))
        # Plus 2^32: the same number after a wrapping int32 cast, so only a check in the
        # file's own dtype (or this test's comparison with the file) can tell.
        flat = draw(st.integers(0, 63))

        def change(d):
            x = np.asarray(d[member])
            if x.dtype.kind in "iu" and x.size:
                x = x.astype(np.int64).copy()
                x.flat[flat % x.size] += 2**32
                d[member] = x
    elif kind == "value":
        flat, value = draw(st.integers(0, 63)), draw(st.sampled_from(VALUES))

        def change(d):
            d[member] = set_value(np.asarray(d[member]), flat, value)
    elif kind == "dtype":
        dtype = draw(st.sampled_from(DTYPES))

        def change(d):
            x = np.asarray(d[member])
            # A writer's cast: NaN or 2^31 to int8 wraps silently (NumPy warns), and a string
            # that is no number stays as it is.
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore")
                with contextlib.suppress(ValueError, TypeError, OverflowError):
                    d[member] = x.astype(dtype)
    elif kind == "shape":
        how = draw(st.sampled_from(["empty", "extra_axis", "flat", "fewer", "more", "T",
                                    "scalar"]))

        def change(d):
            x = np.atleast_1d(d[member])
            d[member] = {"empty": lambda: x[..., :0], "extra_axis": lambda: x[None],
                         "flat": lambda: x.reshape(-1), "fewer": lambda: x[:1],
                         "more": lambda: np.concatenate([x, x]), "T": lambda: x.T,
                         "scalar": lambda: np.asarray(x.flat[0])}[how]()
    elif kind == "drop":
        def change(d):
            d.pop(member, None)
    elif kind == "extra":
        name = draw(st.sampled_from(["extra", "transitions", "discount", "labels", "initial"]))
        value = draw(st.sampled_from([np.zeros(3), np.array("x"), np.array(0.9),
                                      np.full((S, A, S), 1.0 / S)]))

        def change(d):
            d[name] = value
    elif kind == "scalar":
        name, value = draw(st.sampled_from(["horizon", "discount"])), draw(
            st.sampled_from(SCALARS + [0.9, 1.0, "high"]))

        def change(d):
            d.pop("horizon", None)
            d[name] = np.asarray(value)
    else:  # changes that keep the data valid (and its shapes)
        how = draw(st.sampled_from(["int32", "float_indices", "float32", "dense",
                                    "state_features", "no_optional"]))

        def change(d):
            if how == "dense" and all(  # only of the base dynamics (dense() needs them valid)
                    name in d and d[name].shape == x.shape and np.array_equal(d[name], x)
                    for name, x in base_mdp().items() if name in ("next_states", "next_probs")):
                d["transitions"] = dense(d)
                del d["next_states"], d["next_probs"]
            elif how == "state_features" and np.ndim(d.get("features")) == 3:
                d["features"] = np.asarray(d["features"])[:, 0]
            elif how == "no_optional":
                for name in ("initial", "terminal", "feature_names", "labels"):
                    d.pop(name, None)
            else:
                recast(d, how)
    return f"{kind}:{member}", change


@st.composite
def corruption(draw):
    """A change to a file's bytes: `(description, function)`."""
    how = draw(st.sampled_from(["truncate", "flip", "flip", "empty", "text", "single_array",
                                "append", "prepend"]))
    cut, flip, mask = draw(st.integers(0, 4000)), draw(st.integers(0, 4000)), draw(
        st.integers(1, 255))

    def change(raw: bytes) -> bytes:
        if how == "truncate":
            return raw[:cut % len(raw)]
        if how == "flip":
            b = bytearray(raw)
            b[flip % len(b)] ^= mask
            return bytes(b)
        if how == "empty":
            return b""
        if how == "text":
            return b"states,actions\n0,1\n"
        if how == "single_array":
            buf = io.BytesIO()
            np.save(buf, np.zeros(3))
            return buf.getvalue()
        if how == "append":
            return raw + b"\x00garbage" * 5
        return b"garbage" + raw  # prepend

    return how, change


@st.composite
def archive_pair(draw, min_mutations: int = 0):
    """`(mdp arrays, demos arrays, mdp corruption, demos corruption, description)`."""
    mdp, demos = base_mdp(), base_demos()
    described = []
    for _ in range(draw(st.integers(min_mutations, 3))):
        on_mdp = draw(st.booleans())
        target = mdp if on_mdp else demos
        label, change = draw(mutation(sorted(target) or ["states"]))
        change(target)
        described.append(("mdp " if on_mdp else "demos ") + label)
    # At most one file's bytes corrupted, and most cases left to the array mutations (the
    # MDP file is read first, so a corrupt one hides everything in the demonstrations).
    intact = (None, bytes)
    bad_file = draw(st.sampled_from([None, None, None, "mdp", "demos"]))
    bad = draw(corruption()) if bad_file else intact
    return (mdp, demos, bad if bad_file == "mdp" else intact,
            bad if bad_file == "demos" else intact, described)


def write(folder: str, case) -> tuple[str, str]:
    mdp, demos, (_, corrupt_mdp), (_, corrupt_demos), _ = case
    paths = []
    for name, arrays, corrupt in (("mdp.npz", mdp, corrupt_mdp),
                                  ("demos.npz", demos, corrupt_demos)):
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        path = os.path.join(folder, name)
        with open(path, "wb") as f:
            f.write(corrupt(buf.getvalue()))
        paths.append(path)
    return paths[0], paths[1]


def load(mdp_path: str, demos_path: str):
    """The loaders and check a fit runs; an `InputError` must name the file it came from."""
    for path, loader in ((mdp_path, load_mdp), (demos_path, load_demos)):
        try:
            loaded = loader(path)
        except InputError as err:
            assert path in str(err), str(err)
            raise
        if loader is load_mdp:
            mdp, features = loaded
        else:
            demos, _ = loaded
    demos.check_mdp(mdp)
    return mdp, features, demos


def same_values(loaded, raw) -> bool:
    """Exact equality as Python numbers (no cast that could wrap or round on either side)."""
    loaded, raw = np.asarray(loaded), np.asarray(raw)
    return loaded.shape == raw.shape and bool(np.all(loaded.astype(object) == raw.astype(object)))


def assert_faithful(mdp_path: str, demos_path: str, mdp, features, demos) -> None:
    """What was loaded is what the files hold (read with NumPy's own reader), and valid."""
    with np.load(mdp_path, allow_pickle=True) as f:
        raw = {k: f[k] for k in f.files}
    if "transitions" in raw:
        np.testing.assert_allclose(mdp.to_dense(), raw["transitions"], rtol=1e-6, atol=1e-7)
    else:
        assert same_values(mdp.next_states, raw["next_states"])
        np.testing.assert_allclose(mdp.next_probs, raw["next_probs"], rtol=1e-6)
    for name in ("initial", "terminal"):
        if name in raw:
            np.testing.assert_allclose(getattr(mdp, name), raw[name], rtol=1e-6)
    assert mdp.horizon == raw["horizon"].item() if "horizon" in raw else \
        mdp.discount == pytest.approx(float(raw["discount"]))
    values = raw["features"]
    if values.ndim == 2:
        values = np.broadcast_to(values[:, None], features.values.shape)
    np.testing.assert_allclose(features.values, values, rtol=1e-6)
    with np.load(demos_path, allow_pickle=True) as f:
        raw = {k: f[k] for k in f.files}
    lengths = np.asarray(demos.lengths)
    assert same_values(lengths, raw["lengths"])
    mask = np.arange(demos.max_length)[None, :] < lengths[:, None]
    for name in ("states", "actions"):
        assert same_values(np.asarray(getattr(demos, name))[mask], raw[name][mask]), name
    # Independent (loop) check of what check_mdp promises.
    ns, npr = np.asarray(mdp.next_states), np.asarray(mdp.next_probs)
    states, actions = np.asarray(demos.states), np.asarray(demos.actions)
    for n, length in enumerate(lengths):
        assert mdp.horizon is None or length <= mdp.horizon
        for t in range(length):
            assert 0 <= states[n, t] < mdp.num_states and 0 <= actions[n, t] < mdp.num_actions
            if t + 1 < length:
                s, a = states[n, t], actions[n, t]
                assert not mdp.terminal[s]
                assert any(ns[s, a, k] == states[n, t + 1] and npr[s, a, k] > 0
                           for k in range(mdp.num_successors))


def test_the_base_pair_is_valid():
    with tempfile.TemporaryDirectory() as folder:
        case = (base_mdp(), base_demos(), (None, bytes), (None, bytes), [])
        paths = write(folder, case)
        assert_faithful(*paths, *load(*paths))


@given(case=archive_pair())
def test_loading_gives_the_files_data_or_one_input_error(case):
    with tempfile.TemporaryDirectory() as folder:
        paths = write(folder, case)
        try:
            loaded = load(*paths)
        except InputError as err:
            assert str(err) and "\n" not in str(err), str(err)
            event("refused")
            return
        event("loaded")
        assert_faithful(*paths, *loaded)


@given(member=st.sampled_from(INDEX_MEMBERS), flat=st.integers(0, 63),
       shift=st.sampled_from([2**31, 2**32, 3 * 2**32, 2**40]))
def test_every_index_array_refuses_values_a_wrapping_cast_would_hide(member, flat, shift):
    """Each integer member, one element shifted: after a wrapping int32 cast the value would
    be negative (2^31) or unchanged (multiples of 2^32), so only a range check in the file's
    own dtype refuses it. Targeted, so the profile's examples cover every member."""
    mdp, demos = base_mdp(), base_demos()
    arrays = mdp if member in mdp else demos
    x = np.asarray(arrays[member]).astype(np.int64).copy()
    if member in ("states", "actions"):
        n = flat % x.shape[0]
        x[n, flat % demos["lengths"][n]] += shift  # a counted step (padding is never read)
    else:
        x.flat[flat % x.size] += shift
    arrays[member] = x
    with tempfile.TemporaryDirectory() as folder:
        paths = write(folder, (mdp, demos, (None, bytes), (None, bytes), []))
        with pytest.raises(InputError, match=f"{x.max()}|{member}"):
            load(*paths)


def fit_command(paths, out: str) -> list[str]:
    return ["fit", "--mdp", paths[0], "--demos", paths[1], "--method", "maxent",
            "--max-iterations", "2", "--out", out]


@settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=archive_pair(min_mutations=1))
def test_cli_refuses_every_broken_pair_with_exit_2_and_one_line(case, capsys):
    with tempfile.TemporaryDirectory() as folder:
        paths = write(folder, case)
        try:
            load(*paths)
        except InputError:
            pass
        else:
            event("valid (not run: new shapes would compile)")
            return  # valid data: fits (of other shapes) are the valid test's business
        event("refused")
        capsys.readouterr()
        code = cli.main(fit_command(paths, os.path.join(folder, "out")))
        err = capsys.readouterr().err
        assert code == 2, err
        assert err.startswith("bcirl fit: error: ") and err.count("\n") == 1, err
        assert "Traceback" not in err
        assert not os.path.exists(os.path.join(folder, "out"))


VALID_CLI_CASES = {
    "base": [],
    "int32 indices, float32 numbers, an extra member": ["int32", "float32", "extra"],
    "dense transitions, state features, float indices": ["dense", "state_features",
                                                          "float_indices"],
}


@pytest.mark.parametrize("changes", list(VALID_CLI_CASES.values()), ids=list(VALID_CLI_CASES))
def test_cli_fits_valid_pairs_of_one_shape(changes, capsys, tmp_path):
    """Few valid cases, all of the base shapes, so the fit's compiled programs are reused."""
    mdp, demos = base_mdp(), base_demos()
    for how in changes:
        for arrays in (mdp, demos):
            recast(arrays, how)
        if how == "extra":
            demos["notes"] = np.array("collected by hand")
        elif how == "dense":
            mdp["transitions"] = dense(mdp)
            del mdp["next_states"], mdp["next_probs"]
        elif how == "state_features":
            mdp["features"] = mdp["features"][:, 0]
    paths = write(str(tmp_path), (mdp, demos, (None, bytes), (None, bytes), []))
    capsys.readouterr()
    assert cli.main(fit_command(paths, str(tmp_path / "out"))) == 0, capsys.readouterr().err

    def refuse(token):
        raise AssertionError(f"summary.json holds {token}")

    summary = json.loads((tmp_path / "out" / "summary.json").read_text(),
                         parse_constant=refuse)
    assert np.array(summary["weights"]).shape == (1, 2)
    assert np.all(np.isfinite(summary["per_demo_log_likelihood"]))
