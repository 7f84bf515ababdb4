"""Reading and writing the `mdp.npz` / `demos.npz` file contract (see DESIGN.md).

Files come from users and other tools, so every way of reading one can fail: a missing, empty
or text file, a corrupt zip, a truncated or bit-flipped member, an object array that would need
pickle. Each failure becomes one `InputError` naming the file and the member; the arrays read
are then validated by the constructors (`TabularMDP`, `Features`, `Demonstrations`), whose
messages are prefixed with the file.
"""

from __future__ import annotations

import contextlib
import math
import os
import zipfile
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from . import _validation as v
from .errors import InputError
from .mdp import Demonstrations, Features, TabularMDP

__all__ = ["save_mdp", "load_mdp", "save_demos", "load_demos"]

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip archive with members; an empty one
_NPY_MAGIC = b"\x93NUMPY"
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0,
                   (2, 0): np.lib.format.read_array_header_2_0}


class _Archive(NamedTuple):
    """An open `.npz` archive: its path, zip file and members (`key` -> zip member name)."""

    path: str
    zip: zipfile.ZipFile
    members: dict[str, str]


@contextlib.contextmanager
def _open_npz(path: str | os.PathLike, what: str) -> Iterator[_Archive]:
    """Open an `.npz` archive; anything but a readable zip file is one `InputError`."""
    if not os.path.exists(path):
        raise InputError(f"{what} file not found: {path}")
    unreadable = f"{what} file {path} is not a readable .npz archive"
    if os.path.isdir(path):
        raise InputError(f"{unreadable}: it is a folder")
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError as err:
        raise InputError(f"{unreadable} ({err.strerror or err})") from None
    if not head:
        raise InputError(f"{unreadable}: it is empty (0 bytes); write it with numpy.savez")
    if head.startswith(_NPY_MAGIC):
        raise InputError(f"{what} file {path} holds a single array, not an .npz archive of "
                         "named arrays; write it with numpy.savez")
    if head[:4] not in _ZIP_MAGIC:
        looks = "text" if _is_text(head) else "binary data"
        raise InputError(f"{unreadable}: it holds {looks}, not a zip archive; write it with "
                         "numpy.savez")
    try:
        archive = zipfile.ZipFile(path)
    # Any exception here comes from parsing untrusted bytes (zipfile raises several types).
    except Exception as err:  # noqa: BLE001
        raise InputError(f"{unreadable}: the zip archive is corrupt or truncated "
                         f"({type(err).__name__}: {err})") from None
    with archive:
        members: dict[str, str] = {}
        for name in archive.namelist():
            members.setdefault(name[:-4] if name.endswith(".npy") else name, name)
        yield _Archive(str(path), archive, members)


def _is_text(head: bytes) -> bool:
    """Whether the first bytes of a file look like text (for the message only)."""
    try:
        return b"\0" not in head and bool(head.decode("utf-8", errors="strict").strip())
    except UnicodeDecodeError:
        return False


def _require(archive: _Archive, keys: tuple[str, ...]) -> None:
    missing = [k for k in keys if k not in archive.members]
    if missing:
        raise InputError(f"{archive.path} lacks the array(s) {missing}; it has "
                         f"{sorted(archive.members)}")


def _array(archive: _Archive, key: str) -> np.ndarray:
    """Read member `key`: a `.npy` array without pickle, its declared size checked first (a
    corrupt header must not allocate terabytes)."""
    name = archive.members[key]
    where = f"{archive.path}: array '{key}'"
    if not name.endswith(".npy"):
        raise InputError(f"{where} is not a .npy array (member {name!r}); write the archive "
                         "with numpy.savez")
    info = archive.zip.getinfo(name)
    # Every exception below comes from parsing untrusted bytes (zip, zlib, npy header).
    try:
        with archive.zip.open(info) as f:
            version = np.lib.format.read_magic(f)
            reader = _HEADER_READERS.get(version)
            header = reader(f) if reader is not None else None
            held = info.file_size - f.tell()  # the bytes after the header
    except Exception as err:  # noqa: BLE001
        raise InputError(f"{where} is corrupt or truncated ({type(err).__name__}: {err})"
                         ) from None
    if header is not None:
        shape, _, dtype = header
        if dtype.hasobject:
            raise InputError(f"{where} cannot be read without pickle: it holds Python objects "
                             f"(dtype {dtype}), and pickle is off for safety; save it as a "
                             "numeric or string array")
        declared = dtype.itemsize * math.prod(shape)
        if declared > held:
            raise InputError(f"{where} is truncated: its header declares shape {shape} of "
                             f"{dtype} ({declared:,} bytes), but the member holds only "
                             f"{held:,} bytes of data")
    try:
        with archive.zip.open(info) as f:
            return np.lib.format.read_array(f, allow_pickle=False)
    except Exception as err:  # noqa: BLE001
        if "allow_pickle" in str(err):
            raise InputError(f"{where} cannot be read without pickle: it holds Python objects, "
                             "and pickle is off for safety; save it as a numeric or string array"
                             ) from None
        raise InputError(f"{where} is corrupt or truncated ({type(err).__name__}: {err})"
                         ) from None


def _scalar(archive: _Archive, key: str):
    """The Python scalar stored as `key` (validated by the constructor that receives it)."""
    value = _array(archive, key)
    if value.size != 1:
        raise InputError(f"{archive.path}: '{key}' must be a scalar, got shape {value.shape}")
    return value.reshape(()).item()


def _names(archive: _Archive, member: str = "feature_names",
           shape: str = "(D,)") -> tuple[str, ...]:
    names = _array(archive, member)
    where = f"{archive.path}: {member}"
    if names.ndim > 1:
        raise InputError(f"{where} must have shape {shape}, got {names.shape}")
    if names.dtype.kind not in "US":
        raise InputError(f"{where} must hold strings, got {v.describe_dtype(names)}")
    try:
        return tuple(n.decode("utf-8") if isinstance(n, bytes) else str(n)
                     for n in np.atleast_1d(names).tolist())
    except UnicodeDecodeError as err:
        raise InputError(f"{where} are not UTF-8 text ({err})") from None


@contextlib.contextmanager
def _in_file(path) -> Iterator[None]:
    """Prefix the file to a constructor's `InputError` (it names only the array)."""
    try:
        yield
    except InputError as err:
        message = str(err)
        raise InputError(message if str(path) in message else f"{path}: {message}") from None


def save_mdp(path: str | os.PathLike, mdp: TabularMDP, features: Features) -> None:
    """Write an MDP and its features to `path` in the sparse `(S, A, K)` form (lossless)."""
    arrays = dict(
        next_states=np.asarray(mdp.next_states),
        next_probs=np.asarray(mdp.next_probs),
        initial=np.asarray(mdp.initial),
        terminal=np.asarray(mdp.terminal),
        features=np.asarray(features.values),
        feature_names=np.asarray(features.names, dtype=str),
    )
    if mdp.action_mask is not None:
        arrays["action_mask"] = np.asarray(mdp.action_mask)
    if mdp.horizon is not None:
        arrays["horizon"] = np.asarray(mdp.horizon)
    else:
        arrays["discount"] = np.asarray(mdp.discount)
    np.savez(path, **arrays)


def load_mdp(path: str | os.PathLike) -> tuple[TabularMDP, Features]:
    """Read `mdp.npz`: `transitions (S, A, S)` or `next_states` + `next_probs (S, A, K)`,
    `features (S, A, D)` or `(S, D)`, optional `initial`, `terminal`, `action_mask (S, A)`,
    `feature_names`, and a scalar `horizon` or `discount`. Other members are ignored.

    Raises:
        InputError: a missing, unreadable or corrupt file or member, both or neither of the
            two transition forms, or any array failing validation; the message names the file.
    """
    with _open_npz(path, "MDP") as archive, _in_file(path):
        files = set(archive.members)
        _require(archive, ("features",))
        if ("horizon" in files) == ("discount" in files):
            raise InputError(f"{path} must hold exactly one scalar 'horizon' or 'discount'")
        dense = "transitions" in files
        if dense and files & {"next_states", "next_probs"}:
            raise InputError(f"{path} holds both 'transitions' and 'next_states'/'next_probs'; "
                             "keep one form of the dynamics")
        # The constructor validates the values (a horizon of 2.5 is an error, not 2).
        horizon = _scalar(archive, "horizon") if "horizon" in files else None
        discount = _scalar(archive, "discount") if "discount" in files else None
        initial = _array(archive, "initial") if "initial" in files else None
        terminal = _array(archive, "terminal") if "terminal" in files else None
        action_mask = _array(archive, "action_mask") if "action_mask" in files else None
        if dense:
            mdp = TabularMDP.from_dense(_array(archive, "transitions"), initial, terminal,
                                        horizon=horizon, discount=discount,
                                        action_mask=action_mask)
        else:
            _require(archive, ("next_states", "next_probs"))
            next_states = _array(archive, "next_states")
            num_states = next_states.shape[0] if next_states.ndim else 0
            if initial is None:
                initial = np.full(num_states, 1.0 / max(num_states, 1))
            if terminal is None:
                terminal = np.zeros(num_states, bool)
            mdp = TabularMDP(next_states, _array(archive, "next_probs"), initial, terminal,
                             horizon, discount, action_mask)
        names = _names(archive) if "feature_names" in files else ()
        values = _array(archive, "features")
        if values.ndim == 2:
            features = Features.from_state(values, mdp.num_actions, names)
        else:
            features = Features(values, names)
        features.check_mdp(mdp)
    return mdp, features


def save_demos(path: str | os.PathLike, demos: Demonstrations, labels=None,
               label_names=None) -> None:
    """Write `demos.npz`; `labels (N,)` and `label_names (L,)` are optional ground truth for
    evaluation (never read by a fit)."""
    demos.save(path, labels, label_names)


def load_label_names(path: str | os.PathLike) -> tuple[str, ...]:
    """The `label_names (L,)` of a `demos.npz` (empty if it has none).

    Raises:
        InputError: an unreadable file, names that are not strings, or labels outside
            `[0, L)` when both are present.
    """
    with _open_npz(path, "demonstrations") as archive:
        if "label_names" not in archive.members:
            return ()
        names = _names(archive, "label_names", "(L,)")
        if not names or len(set(names)) != len(names):
            raise InputError(f"{path}: label_names must be distinct and not empty, got "
                             f"{names!r:.60}")
        if "labels" in archive.members:
            labels = _array(archive, "labels")
            if labels.ndim != 1 or (labels.size and (
                    labels.dtype.kind not in "iu" or labels.min() < 0
                    or labels.max() >= len(names))):
                raise InputError(f"{path}: labels must be integers in [0, {len(names)}), shape "
                                 f"(N,), to index label_names")
    return names


def load_demos(path: str | os.PathLike) -> tuple[Demonstrations, np.ndarray | None]:
    """Read `demos.npz` -> (demonstrations, labels or None). Other members are ignored.

    Raises:
        InputError: a missing, unreadable or corrupt file or member, or arrays failing
            validation; the message names the file.
    """
    with _open_npz(path, "demonstrations") as archive, _in_file(path):
        _require(archive, ("states", "actions", "lengths"))
        arrays = [_array(archive, k) for k in ("states", "actions", "lengths")]
        labels = _array(archive, "labels") if "labels" in archive.members else None
        demos = Demonstrations(*arrays)
        if labels is not None and labels.shape != (demos.num_demos,):
            raise InputError(f"{path}: labels must have shape ({demos.num_demos},), got "
                             f"{labels.shape}")
    return demos, labels
