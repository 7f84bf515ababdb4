"""Errors raised while a nested command runs name the command as typed: `bcirl tasks
crossing generate: error: ...` (as argparse's own usage errors do), not `bcirl tasks` or the
internal layout name `tasks-crossing`."""

import pytest


@pytest.mark.parametrize("argv", [
    ["tasks", "crossing", "generate", "--scenes", "2"],
    ["tasks", "highway", "generate", "--episodes", "1"],
])
def test_runtime_errors_of_generate_commands_name_the_command(tmp_path, argv, one_line_error):
    command = " ".join(argv[:3])
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    # the output folder is checked before any data is generated: the error is a runtime one
    line = one_line_error([*argv, "--out", str(tmp_path / "o")], command)
    assert f"holds 'notes.txt', which `bcirl {command}` does not write" in line
    assert "tasks-" not in line
    (tmp_path / "f").write_text("a file")
    line = one_line_error([*argv, "--out", str(tmp_path / "f")], command)
    assert "is a file, not a folder" in line
