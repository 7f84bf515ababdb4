"""Output folders of the `bcirl` commands: checked before any work, written atomically.

The rules (README, "Errors"):

- `--out` must be a new folder, an empty one, or one holding a previous output of the same
  command, and nothing else (`fit`: `summary.json`, `mdp.npz`, `posterior.nc`; `predict`:
  `prediction.json`; `demo`: `maxent/summary.json` and the rest of its report; `ltl`:
  `curves.json`, `curves.png`; `tasks highway generate`: `mdp.npz`, `demos.npz`,
  `tracks.npz`, `report.json`; `tasks crossing generate`: `trajectories.npz`). Anything
  else is refused before data is loaded or a model fitted, so a mistyped `--out` never
  costs a fit and never deletes a user's files.
- The outputs are written into a hidden temporary sibling `.NAME.tmp-*` and renamed into
  place. A previous output is replaced whole (renamed aside, then deleted), so a folder
  never mixes the files of two runs, and a failed run leaves the folder as it was.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator

from bcirl.models import InputError
from bcirl.models.jsonio import write_json

__all__ = ["LAYOUTS", "check_output", "staged_output", "write_json"]

#: command (as typed after `bcirl`, so messages name it) -> (files marking a previous output:
#: at least one; every file it may hold)
LAYOUTS: dict[str, tuple[frozenset[str], frozenset[str]]] = {
    "fit": (frozenset({"summary.json"}),
            frozenset({"summary.json", "mdp.npz", "posterior.nc"})),
    "predict": (frozenset({"prediction.json"}), frozenset({"prediction.json"})),
    "demo": (frozenset({"maxent/summary.json"}),
             frozenset({"maxent/summary.json", "margin/summary.json", "em/summary.json",
                        "report.json", "weights.png", "assignments.png", "assignments.csv",
                        "trajectories.png", "likelihood.png"})),
    "ltl": (frozenset({"curves.json"}), frozenset({"curves.json", "curves.png"})),
    "tasks highway generate": (frozenset({"demos.npz"}),
                      frozenset({"mdp.npz", "demos.npz", "tracks.npz", "report.json"})),
    "tasks crossing generate": (frozenset({"trajectories.npz"}), frozenset({"trajectories.npz"})),
}


def _files(folder: str, limit: int) -> tuple[set[str], list[str]]:
    """`(files, folders)` under `folder`, relative with `/`; at most `limit` files are
    listed (a big unrelated folder is refused after a few entries, not walked whole)."""
    files, folders = set(), []
    for root, dirs, names in os.walk(folder):
        rel = os.path.relpath(root, folder)
        prefix = "" if rel == "." else rel.replace(os.sep, "/") + "/"
        folders.extend(prefix + d for d in dirs)
        files.update(prefix + n for n in names)
        if len(files) > limit:
            break
    return files, folders


def _previous_output_problem(path: str, command: str) -> str | None:
    """None when the existing folder `path` is empty or holds only a previous output of
    `command`; else what is wrong with it."""
    if not os.access(path, os.W_OK | os.X_OK):  # read-only: the user may mean to keep it
        return "is not writable (permission denied)"
    marks, allowed = LAYOUTS[command]
    files, folders = _files(path, len(allowed))
    if not files and not folders:
        return None
    foreign = sorted(files - allowed)
    # a sub-folder is fine only as the home of allowed files (demo's maxent/, margin/)
    homes = {name.rsplit("/", 1)[0] for name in allowed if "/" in name}
    foreign += sorted(set(folders) - homes)
    if foreign:
        return (f"holds {foreign[0]!r}, which `bcirl {command}` does not write; name a new or "
                f"empty folder, or one holding a previous `bcirl {command}` output (it is "
                f"replaced whole)")
    if not files & marks:
        return (f"is not empty and holds no previous `bcirl {command}` output (no "
                f"{' or '.join(sorted(marks))}); name a new or empty folder")
    return None


def check_output(out: str | os.PathLike, command: str) -> str:
    """Check that `command` may write its outputs to `out`; returns the folder's real path.

    Call it before loading data or fitting, so a bad `--out` is refused at once.

    Raises:
        InputError: `out` is a file, lies under a file, is not writable, is the current
            folder (or holds it), or holds files that are not a previous output of `command`.
    """
    shown = os.fspath(out)
    if not shown.strip() or "\0" in shown:
        raise InputError(f"--out {shown!r} is not a folder name; name an output folder")
    path = os.path.realpath(shown)
    here = os.path.realpath(os.getcwd())
    if os.path.dirname(path) == path or here == path or here.startswith(path + os.sep):
        raise InputError(f"--out {shown} is the current folder or holds it; name a new folder")
    existing = path
    while not os.path.lexists(existing):
        existing = os.path.dirname(existing)
    if existing == path:
        if not os.path.isdir(path):
            raise InputError(f"--out {shown} is a file, not a folder; name a new folder")
        problem = _previous_output_problem(path, command)
        if problem:
            raise InputError(f"--out {shown} {problem}")
    elif not os.path.isdir(existing):
        raise InputError(f"--out {shown} lies under {existing}, which is a file, not a folder")
    parent = os.path.dirname(path)
    writable = parent if os.path.isdir(parent) else existing
    if not os.access(writable, os.W_OK | os.X_OK):
        raise InputError(f"--out {shown}: cannot write in {writable} (permission denied)")
    return path


@contextlib.contextmanager
def staged_output(out: str | os.PathLike, command: str) -> Iterator[str]:
    """`with staged_output(out, "fit") as tmp:` write the files into `tmp`; on a clean exit
    they replace `out` whole, on an exception nothing changes (the temporary folder goes).

    `out` is checked again first (it may have changed during a long fit).

    Raises:
        InputError: as `check_output`.
        OSError: the folder could not be created or renamed.
    """
    path = check_output(out, command)
    parent, name = os.path.split(path)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{name}.tmp-", dir=parent)
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp's 0700 would make the output private
        yield tmp
        _replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # gone already after a successful rename


def _replace(tmp: str, path: str) -> None:
    """Rename the folder `tmp` to `path`, replacing a previous folder there whole."""
    if not os.path.lexists(path):
        os.rename(tmp, path)
        return
    parent, name = os.path.split(path)
    # POSIX cannot swap two folders in one step: move the old one aside (onto an empty
    # placeholder, which rename may replace), move the new one in, then delete the old.
    old = tempfile.mkdtemp(prefix=f".{name}.old-", dir=parent)
    os.rename(path, old)
    try:
        os.rename(tmp, path)
    except OSError:
        os.rename(old, path)  # put the previous output back
        raise
    shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
