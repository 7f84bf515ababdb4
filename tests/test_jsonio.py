"""Strict JSON (bcirl.models.jsonio): nothing non-finite is written or read back silently."""

import json

import numpy as np
import pytest

from bcirl.models import InputError
from bcirl.models.jsonio import NonFiniteError, find_non_finite, read_json, write_json


def test_write_json_refuses_non_finite_and_names_the_field(tmp_path):
    path = tmp_path / "out.json"
    value = {"weights": np.array([[1.0, np.nan]]), "ok": [1, 2]}
    assert find_non_finite(value) == "weights[0][1]"
    with pytest.raises(NonFiniteError, match=r"out.json: weights\[0\]\[1\] is not a finite"):
        write_json(path, value)
    assert not path.exists() and list(tmp_path.iterdir()) == []  # no temporary file left
    with pytest.raises(NonFiniteError, match=r"a.b\[0\]"):
        write_json(path, {"a": {"b": [np.float32("inf")]}})


def test_write_json_writes_numpy_values_as_strict_json(tmp_path):
    path = write_json(tmp_path / "out.json", {"w": np.arange(3.0), "k": np.int64(2),
                                              "x": np.float32(0.5), "none": None})
    assert json.loads(open(path).read()) == {"w": [0.0, 1.0, 2.0], "k": 2, "x": 0.5,
                                             "none": None}


@pytest.mark.parametrize("text, message", [
    ('{"w": NaN}', "token NaN"),
    ('{"w": -Infinity}', "token -Infinity"),
    ('{"w": 1e400}', "overflows to infinity"),
    ('{"w": [1, 2', "not valid JSON"),
    ("", "not valid JSON"),
    ("[" * 100_000, "nested too deeply"),
    ('{"n": ' + "9" * 5000 + "}", "not valid JSON"),
])
def test_read_json_refuses_non_strict_text(tmp_path, text, message):
    path = tmp_path / "in.json"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_json(path)


def test_read_json_refuses_missing_and_non_utf8_files(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_json(tmp_path / "missing.json")
    (tmp_path / "bytes.json").write_bytes(b'{"a": "\xff"}')
    with pytest.raises(InputError, match="not UTF-8"):
        read_json(tmp_path / "bytes.json")
