"""The README's two set-up commands are the ones CI and users run."""

import pathlib
import re

ROOT = pathlib.Path(__file__).parent.parent


def _setup_commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set up", 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in section.splitlines() if line.startswith("    python")]


def test_exactly_two_setup_commands():
    commands = _setup_commands()
    assert len(commands) == 2, commands
    demo, tests = commands
    assert demo.endswith("bcirl demo") and "python3.12 -m venv" in demo
    assert tests.endswith("pytest") and '".[dev]"' in tests


def test_ci_runs_the_readme_test_command_verbatim():
    ci = (ROOT / ".ci" / "run").read_text()
    assert _setup_commands()[1] in ci
    assert re.search(r"ruff check", ci)
