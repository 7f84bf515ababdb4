"""Reading and writing the `mdp.npz` / `demos.npz` file contract (see DESIGN.md)."""

from __future__ import annotations

import os
import zipfile

import numpy as np

from .errors import InputError
from .mdp import Demonstrations, Features, TabularMDP

__all__ = ["save_mdp", "load_mdp", "save_demos", "load_demos"]


def _open_npz(path: str | os.PathLike, what: str):
    if not os.path.exists(path):
        raise InputError(f"{what} file not found: {path}")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise InputError(f"{what} file {path} is not a readable .npz archive ({err})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise InputError(f"{what} file {path} holds a single array, not an .npz archive of "
                         "named arrays; write it with numpy.savez")
    return data


def _require(data, keys: tuple[str, ...], path) -> None:
    missing = [k for k in keys if k not in data.files]
    if missing:
        raise InputError(f"{path} lacks the array(s) {missing}; it has {sorted(data.files)}")


def _array(data, key: str, path) -> np.ndarray:
    """`data[key]`, with unreadable (pickled object) arrays reported as `InputError`."""
    try:
        return data[key]
    except ValueError as err:
        raise InputError(f"{path}: array '{key}' cannot be read without pickle ({err}); "
                         "save it as a numeric or string array") from None


def _scalar(data, key: str, path):
    """The Python scalar stored as `key` (validated by the constructor that receives it)."""
    value = _array(data, key, path)
    if value.size != 1:
        raise InputError(f"{path}: '{key}' must be a scalar, got shape {value.shape}")
    return value.reshape(()).item()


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
    if mdp.horizon is not None:
        arrays["horizon"] = np.asarray(mdp.horizon)
    else:
        arrays["discount"] = np.asarray(mdp.discount)
    np.savez(path, **arrays)


def load_mdp(path: str | os.PathLike) -> tuple[TabularMDP, Features]:
    """Read `mdp.npz`: `transitions (S, A, S)` or `next_states` + `next_probs (S, A, K)`,
    `features (S, A, D)` or `(S, D)`, optional `initial`, `terminal`, `feature_names`, and a
    scalar `horizon` or `discount`.

    Raises:
        InputError: missing file or array, or any array failing validation.
    """
    data = _open_npz(path, "MDP")
    with data:
        files = set(data.files)
        _require(data, ("features",), path)
        if ("horizon" in files) == ("discount" in files):
            raise InputError(f"{path} must hold exactly one scalar 'horizon' or 'discount'")
        # The constructor validates the values (a horizon of 2.5 is an error, not 2).
        horizon = _scalar(data, "horizon", path) if "horizon" in files else None
        discount = _scalar(data, "discount", path) if "discount" in files else None
        initial = _array(data, "initial", path) if "initial" in files else None
        terminal = _array(data, "terminal", path) if "terminal" in files else None
        if "transitions" in files:
            mdp = TabularMDP.from_dense(_array(data, "transitions", path), initial, terminal,
                                        horizon=horizon, discount=discount)
        else:
            _require(data, ("next_states", "next_probs"), path)
            next_states = _array(data, "next_states", path)
            num_states = next_states.shape[0] if next_states.ndim else 0
            if initial is None:
                initial = np.full(num_states, 1.0 / max(num_states, 1))
            if terminal is None:
                terminal = np.zeros(num_states, bool)
            mdp = TabularMDP(next_states, _array(data, "next_probs", path), initial, terminal,
                             horizon, discount)
        names = (tuple(np.atleast_1d(_array(data, "feature_names", path)).tolist())
                 if "feature_names" in files else ())
        values = _array(data, "features", path)
    if values.ndim == 2:
        features = Features.from_state(values, mdp.num_actions, names)
    else:
        features = Features(values, names)
    features.check_mdp(mdp)
    return mdp, features


def save_demos(path: str | os.PathLike, demos: Demonstrations, labels=None) -> None:
    """Write `demos.npz`; `labels (N,)` is optional ground truth for evaluation."""
    demos.save(path, labels)


def load_demos(path: str | os.PathLike) -> tuple[Demonstrations, np.ndarray | None]:
    """Read `demos.npz` -> (demonstrations, labels or None)."""
    data = _open_npz(path, "demonstrations")
    with data:
        _require(data, ("states", "actions", "lengths"), path)
        demos = Demonstrations(*(_array(data, k, path) for k in ("states", "actions", "lengths")))
        labels = _array(data, "labels", path) if "labels" in data.files else None
    if labels is not None and labels.shape != (demos.num_demos,):
        raise InputError(f"{path}: labels must have shape ({demos.num_demos},), got "
                         f"{labels.shape}")
    return demos, labels
