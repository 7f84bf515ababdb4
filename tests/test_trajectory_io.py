"""The trajectories.npz contract (models/trajectory_io.py): lossless round trip, and every bad
file refused with one InputError naming the file and the array."""

import numpy as np
import pytest

from bcirl.models import InputError, TrajectoryModel, load_trajectories, save_trajectories
from bcirl.models.trajectory import Scene, rollout

MODEL = TrajectoryModel()  # goal, effort, proximity, predicted_proximity; unicycle, 0.1 s
N, T = 3, 6


@pytest.fixture(scope="module")
def data():
    """Random scenes and controls (no demonstrator needed to test a file format)."""
    rng = np.random.default_rng(0)
    start = np.concatenate([rng.normal(size=(N, 2)), np.zeros((N, 1)), np.ones((N, 1))], 1)
    scenes = Scene(*(a.astype(np.float32) for a in (
        start, rng.normal(size=(N, 2)), rng.normal(size=(N, 2, T + 1, 2)),
        np.array([[1, 1], [1, 0], [1, 1]]))))
    return scenes, rng.normal(size=(N, T, 2)).astype(np.float32)


@pytest.fixture
def arrays(data, tmp_path):
    """The members of a valid file, as a dict to break one at a time."""
    scenes, controls = data
    path = tmp_path / "good.npz"
    save_trajectories(path, MODEL, scenes, controls, true_weights=[1.0, 2.0, 6.0, 6.0],
                      labels=[0, 1, 0], label_names=["calm", "hurried"])
    with np.load(path) as f:
        return dict(f)


def test_round_trip_is_lossless(data, arrays, tmp_path):
    scenes, controls = data
    path = tmp_path / "again.npz"
    np.savez(path, **arrays)
    loaded = load_trajectories(path)
    assert loaded.model == MODEL
    for name in ("start", "goal", "others", "others_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded.scenes, name)),
                                      np.asarray(getattr(scenes, name)))
    np.testing.assert_array_equal(np.asarray(loaded.controls), controls)
    np.testing.assert_array_equal(loaded.true_weights, [1.0, 2.0, 6.0, 6.0])
    np.testing.assert_array_equal(loaded.labels, [0, 1, 0])
    assert loaded.label_names == ("calm", "hurried") and loaded.num_demos == N
    # the states written are the rollout of the controls, for other tools
    np.testing.assert_allclose(arrays["states"][1], np.asarray(rollout(
        MODEL, scenes.start[1], controls[1])), rtol=1e-6)
    assert arrays["lengths"].tolist() == [T] * N and str(arrays["dynamics"]) == "unicycle"


def test_optional_members_may_be_left_out(arrays, tmp_path):
    for name in ("states", "lengths", "true_weights", "labels", "label_names"):
        del arrays[name]
    np.savez(tmp_path / "minimal.npz", **arrays)
    loaded = load_trajectories(tmp_path / "minimal.npz")
    assert loaded.true_weights is None and loaded.labels is None and loaded.label_names == ()


def _nan_at(array, index):
    array = array.astype(float).copy()
    array[index] = np.nan
    return array


BREAKS = [
    ("missing", "controls", None, r"lacks the array\(s\) \['controls'\]"),
    ("missing", "dt", None, r"lacks the array\(s\) \['dt'\]"),
    ("replace", "start", lambda a: a[:, :3], r"start must have shape \(3, 4\)"),
    ("replace", "others", lambda a: a[:, :, :-1], r"controls must have shape \(N, T, 2\) = "
                                                  r"\(3, 5, 2\)"),
    ("replace", "controls", lambda a: a[:2], r"controls must have shape \(N, T, 2\)"),
    ("replace", "controls", lambda a: _nan_at(a, (1, 2, 0)), r"controls has a non-finite "
                                                             r"value \(nan\) at index \(1, 2, 0\)"),
    ("replace", "goal", lambda a: a > 0, "goal must hold real numbers, got booleans"),
    ("replace", "others_mask", lambda a: a.astype(str), "others_mask must hold real numbers, "
                                                        "got strings"),
    ("replace", "others_mask", lambda a: a * 0.5, "others_mask must hold 0 or 1"),
    ("replace", "lengths", lambda a: np.array([T, T + 1, T]), r"lengths must hold whole "
     r"numbers of steps in \[1, T\] = \[1, 6\] .* got 7 at index \(1,\)"),
    ("replace", "lengths", lambda a: np.array([T, 0, T]), r"lengths must hold whole numbers "
     r"of steps in \[1, T\] .* got 0 at index \(1,\)"),
    ("replace", "lengths", lambda a: np.array([T, 2.5, T]), r"lengths .* got 2.5 at index"),
    ("replace", "lengths", lambda a: np.array([True, True, True]), "lengths must hold whole "
     "numbers of steps, not booleans"),
    ("replace", "lengths", lambda a: a[:2], r"lengths must have shape \(3,\)"),
    ("replace", "states", lambda a: a + 0.5, r"states\[0, 0, 0\] is .* but the controls "
                                             "rolled out"),
    ("replace", "states", lambda a: a[:, :-1], r"states must have shape \(N, T \+ 1, 4\)"),
    ("replace", "feature_names", lambda a: np.array(["goal", "speed"]),
     "trajectory model .* unknown trajectory feature 'speed'"),
    ("replace", "feature_names", lambda a: np.array([1, 2]), "feature_names must hold "
                                                             "strings"),
    ("replace", "dynamics", lambda a: np.array("bicycle"), "dynamics must be one of"),
    ("replace", "dt", lambda a: np.array([0.1, 0.2]), "'dt' must be a scalar"),
    ("replace", "dt", lambda a: np.array(-0.1), "dt must be a positive number"),
    ("replace", "true_weights", lambda a: a[:3], r"true_weights must have shape \(D,\) = "
                                                 r"\(4,\)"),
    ("replace", "labels", lambda a: np.array([0, 2, 1]), "labels must be integers in "
                                                         r"\[0, 2\)"),
]


@pytest.mark.parametrize("how, name, change, message", BREAKS,
                         ids=[f"{h}-{n}-{i}" for i, (h, n, _, _) in enumerate(BREAKS)])
def test_a_bad_member_is_refused_naming_it(arrays, tmp_path, how, name, change, message):
    if how == "missing":
        del arrays[name]
    else:
        arrays[name] = change(arrays[name])
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(InputError, match=message) as err:
        load_trajectories(path)
    assert str(path) in str(err.value)


def test_unreadable_files_are_refused(arrays, tmp_path):
    (tmp_path / "text.npz").write_text("start,goal\n1,2\n")
    with pytest.raises(InputError, match="holds text, not a zip archive"):
        load_trajectories(tmp_path / "text.npz")
    with pytest.raises(InputError, match="trajectories file not found"):
        load_trajectories(tmp_path / "nowhere.npz")
    np.savez(tmp_path / "objects.npz", **{**arrays, "controls": np.array([None], dtype=object)})
    with pytest.raises(InputError, match="cannot be read without pickle"):
        load_trajectories(tmp_path / "objects.npz")


def test_save_refuses_what_load_would_refuse(data, tmp_path):
    scenes, controls = data
    with pytest.raises(InputError, match=r"controls must have shape"):
        save_trajectories(tmp_path / "x.npz", MODEL, scenes, controls[:, :2])
    with pytest.raises(InputError, match=r"true_weights must have shape"):
        save_trajectories(tmp_path / "x.npz", MODEL, scenes, controls, true_weights=[1.0])
    assert not (tmp_path / "x.npz").exists()


def test_label_names_are_checked_on_write_as_on_read(data, tmp_path):
    scenes, controls = data
    path = tmp_path / "names.npz"
    # a NumPy array of names is a sequence of strings (it used to fail on `if label_names`)
    save_trajectories(path, MODEL, scenes, controls, labels=[0, 1, 0],
                      label_names=np.array(["calm", "hurried"]))
    assert load_trajectories(path).label_names == ("calm", "hurried")
    for names in ([], ["a", "a"], [1, 2], "calm"):
        with pytest.raises(InputError, match="label_names"):
            save_trajectories(path, MODEL, scenes, controls, labels=[0, 0, 0], label_names=names)
    with pytest.raises(InputError, match="label_names need labels"):
        save_trajectories(path, MODEL, scenes, controls, label_names=["calm"])
