"""Output folders (bcirl.outputs): checked first, written atomically, replaced whole."""

import os

import pytest

from bcirl import outputs
from bcirl.models import InputError
from bcirl.outputs import check_output, staged_output


def _tree(root):
    return sorted(os.path.relpath(os.path.join(d, n), root)
                  for d, dirs, files in os.walk(root) for n in dirs + files)


def test_new_folder_with_missing_parents_is_created_on_commit(tmp_path):
    out = tmp_path / "a" / "b" / "fit"
    assert check_output(out, "fit") == str(out)
    assert not (tmp_path / "a").exists()  # the check creates nothing
    with staged_output(out, "fit") as folder:
        (open(os.path.join(folder, "summary.json"), "w")).write("{}")
        assert not out.exists()  # nothing is visible before the commit
    assert _tree(out) == ["summary.json"]
    assert _tree(tmp_path / "a" / "b") == ["fit", "fit/summary.json"]  # no temporary folder


def test_previous_output_is_replaced_whole(tmp_path):
    out = tmp_path / "fit"
    out.mkdir()
    for name in ("summary.json", "mdp.npz", "posterior.nc"):
        (out / name).write_text("old")
    with staged_output(out, "fit") as folder:
        open(os.path.join(folder, "summary.json"), "w").write("new")
    assert _tree(out) == ["summary.json"] and (out / "summary.json").read_text() == "new"
    assert _tree(tmp_path) == ["fit", "fit/summary.json"]


def test_a_failure_while_writing_leaves_the_previous_output(tmp_path):
    out = tmp_path / "fit"
    out.mkdir()
    (out / "summary.json").write_text("old")
    with pytest.raises(RuntimeError), staged_output(out, "fit") as folder:
        open(os.path.join(folder, "summary.json"), "w").write("half")
        raise RuntimeError("disk full")
    assert _tree(tmp_path) == ["fit", "fit/summary.json"]
    assert (out / "summary.json").read_text() == "old"


@pytest.mark.parametrize("setup, command, message", [
    (lambda p: p.write_text("x"), "fit", "is a file, not a folder"),
    (lambda p: (p.mkdir(), (p / "notes.txt").write_text("x")), "fit", "holds 'notes.txt'"),
    (lambda p: (p.mkdir(), (p / "mdp.npz").write_text("x")), "fit", "holds no previous"),
    (lambda p: (p.mkdir(), (p / "summary.json").write_text("x")), "predict",
     "holds 'summary.json', which `bcirl predict` does not write"),
    (lambda p: (p.mkdir(), (p / "maxent").mkdir(), (p / "extra").mkdir()), "demo",
     "holds 'extra'"),
])
def test_unusable_folders_are_refused(tmp_path, setup, command, message):
    out = tmp_path / "out"
    setup(out)
    before = _tree(tmp_path)
    with pytest.raises(InputError, match=message):
        check_output(out, command)
    assert _tree(tmp_path) == before


def test_under_a_file_the_current_folder_and_unwritable_parents_are_refused(tmp_path,
                                                                           monkeypatch):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="lies under .*file, which is a file"):
        check_output(tmp_path / "file" / "sub" / "out", "fit")
    monkeypatch.chdir(tmp_path)
    for out in (".", str(tmp_path), "/"):
        with pytest.raises(InputError, match="current folder"):
            check_output(out, "fit")
    for out in ("", "a\0b"):
        with pytest.raises(InputError, match="not a folder name"):
            check_output(out, "fit")
    # os.access, not chmod: the tests may run as root, for whom every folder is writable
    monkeypatch.setattr(outputs.os, "access", lambda path, mode: False)
    with pytest.raises(InputError, match="permission denied"):
        check_output(tmp_path / "new", "fit")


def test_demo_layout_is_a_previous_output(tmp_path):
    out = tmp_path / "demo"
    for name in ("maxent", "margin"):
        (out / name).mkdir(parents=True)
        (out / name / "summary.json").write_text("{}")
    check_output(out, "demo")
    with staged_output(out, "demo") as folder:
        os.mkdir(os.path.join(folder, "maxent"))
        open(os.path.join(folder, "maxent", "summary.json"), "w").write("{}")
    assert _tree(out) == ["maxent", "maxent/summary.json"]
