"""Fuzz the output side of the command line: option values, `summary.json` contents,
`--out` situations, and the JSON writer every output goes through. Every run must either
exit 0 with strict-JSON, finite outputs and exactly the command's files (nothing stale, no
temporary folder left), or exit 2 with one line on stderr, no traceback, and the scratch
folder unchanged.

The CLI runs in-process (`bcirl.cli.main`) on the embedded data, one data shape, so XLA
compiles a handful of programs once. Example counts come from the hypothesis profile
(tests/conftest.py): HYPOTHESIS_PROFILE=long for a longer hunt.
"""

import contextlib
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
from importlib import resources
from unittest import mock

import numpy as np
import pytest
from hypothesis import event, given
from hypothesis import strategies as st

from bcirl import cli, outputs
from bcirl.models.jsonio import NonFiniteError, find_non_finite, write_json

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("fuzz_cli")

DATA = resources.files("bcirl.data")
MDP, DEMOS = str(DATA / "colour_gridworld_mdp.npz"), str(DATA / "colour_gridworld_demos.npz")
FIT = ["fit", "--mdp", MDP, "--demos", DEMOS, "--method", "maxent"]
FILES = {"fit": {"summary.json", "mdp.npz"}, "predict": {"prediction.json"}}


def _refuse(token):
    raise ValueError(f"non-strict JSON token {token}")


def _finite(text):
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text} overflows")
    return value


def strict_json(text):
    """Parse as strict JSON: no NaN / Infinity tokens, no numbers overflowing to inf."""
    return json.loads(text, parse_constant=_refuse, parse_float=_finite)


def snapshot(root):
    """Every path under `root` with a digest of its bytes (folders: None)."""
    state = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs:
            state[os.path.relpath(os.path.join(folder, name), root)] = None
        for name in files:
            path = os.path.join(folder, name)
            with open(path, "rb") as f:
                state[os.path.relpath(path, root)] = hashlib.sha1(f.read()).hexdigest()
    return state


def run_cli(argv):
    """`(exit status, stdout, stderr)` of `bcirl argv`, in-process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


def check_run(argv, scratch, out, command, *, errors=None):
    """Run `argv` and assert the contract; returns the exit status (and appends stderr to
    `errors` when given)."""
    before = snapshot(scratch)
    status, _, err = run_cli(argv)
    if errors is not None:
        errors.append(err)
    assert status in (0, 2), (status, err)
    assert "Traceback" not in err
    event(f"exit {status}")  # --hypothesis-show-statistics: how many runs got through
    leftovers = [n for n in snapshot(scratch) if ".tmp-" in n or ".old-" in n]
    assert not leftovers, leftovers
    if status == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"bcirl {command}: error: "), err
        assert snapshot(scratch) == before, "a refused run changed files"
    else:
        files = set(snapshot(out))
        assert files == FILES[command], files  # exactly this run's files, nothing stale
        for name in files:
            if name.endswith(".json"):
                with open(os.path.join(out, name)) as f:
                    strict_json(f.read())
    return status


@pytest.fixture(scope="module")
def scratch_root(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-cli")


@pytest.fixture(scope="module")
def fitted(scratch_root):
    """One short MaxEnt fit folder, reused by the predict cases."""
    folder = str(scratch_root / "fit")
    status, _, err = run_cli([*FIT, "--max-iterations", "2", "--out", folder])
    assert status == 0, err
    return folder


# Numbers as a careless or hostile user types them. Valid --l2 values are few and fixed: a
# new --l2 is a new MaxEnt configuration, which compiles (seconds) the first time.
JUNK = st.sampled_from(["nan", "NaN", "inf", "-inf", "1e400", "-1e400", "", " ", "abc", "0x10",
                        "1e3", "99999999999999999999999", "9" * 400, "9" * 5000, "-1", "-0.5",
                        "1,5", "\n", "None", "[1]"])
OUT_OF_RANGE = st.one_of(st.floats(max_value=-1e-300), st.floats(min_value=1e7),
                         st.sampled_from([math.nan, math.inf, -math.inf])).map(repr)
VALID = {
    "--l2": st.sampled_from(["0", "-0", "0.0", "+0", "0e5", "0.5", "5e-1", " 0.5 "]),
    "--alpha": st.one_of(st.sampled_from(["1e-300", "1e6", "1"]), st.floats(1e-300, 1e6).map(repr)),
    "--max-clusters": st.integers(1, 10**6).map(str),
    "--max-iterations": st.sampled_from(["1", "2", "3", " 2", "+3"]),
}
# near misses first (finite numbers just out of range), then junk and wild numbers
INVALID = {
    "--l2": st.one_of(st.sampled_from(["1000001", "1e7", "1e38", "1e300", "-1e-9", "-1"]),
                      JUNK, OUT_OF_RANGE),
    "--alpha": st.one_of(st.sampled_from(["0", "-0", "-1e-300", "1000001", "1e300"]), JUNK,
                         OUT_OF_RANGE),
    "--max-clusters": st.one_of(st.sampled_from(["0", "-1", "1000001"]), JUNK,
                                st.integers(10**6 + 1, 10**400).map(str)),
    "--max-iterations": st.one_of(st.sampled_from(["0", "-1", "100001", "2.0", "1e1"]), JUNK),
}


@st.composite
def fit_options(draw):
    """Option -> text; --max-iterations always (a short fit), the others now and then. Most
    runs break at most one option, so that each check is seen alone (a skipped check shows
    as a run that should have been refused), and a fair share of the runs fit and write."""
    broken = draw(st.sampled_from([None, None, *VALID, "several"]))
    options = {}
    for name in VALID:
        if name in ("--max-iterations", broken) or draw(st.booleans()):
            bad = name == broken or (broken == "several" and draw(st.booleans()))
            options[name] = draw((INVALID if bad else VALID)[name])
    return options


# the documented ranges (README, bcirl fit --help), an oracle independent of the parser
RANGES = {"--l2": (float, lambda v: 0 <= v <= 1e6), "--alpha": (float, lambda v: 0 < v <= 1e6),
          "--max-clusters": (int, lambda v: 1 <= v <= 10**6),
          "--max-iterations": (int, lambda v: 1 <= v <= 10**5)}


NOT_MAXENT = {"--alpha", "--max-clusters"}  # options of the mixture methods only


def _valid(option, text):
    kind, ok = RANGES[option]
    try:
        value = kind(text)
    except ValueError:
        return False
    return (kind is int or math.isfinite(value)) and ok(value)  # huge ints overflow floats


@given(fit_options())
def test_fit_options(scratch_root, options):
    scratch = tempfile.mkdtemp(dir=scratch_root)
    out = os.path.join(scratch, "out")
    argv = [*FIT, *[f"{k}={v}" for k, v in options.items()], "--out", out]
    valid = all(_valid(k, v) for k, v in options.items())
    # FIT is maxent: a valid option of the mixtures is refused, not silently ignored.
    foreign = sorted(set(options) & NOT_MAXENT)
    errors = []
    status = check_run(argv, scratch, out, "fit", errors=errors)
    assert status == (0 if valid and not foreign else 2), options
    if not valid:
        assert "argument --" in errors[0], (options, errors[0])  # the range check's line
    elif foreign:
        assert "is not an option of --method maxent" in errors[0], (options, errors[0])


NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(-5, 5), st.integers(-(10**30), 10**30), st.booleans())
JSON_VALUES = st.recursive(st.none() | NUMBERS | st.text(max_size=4),
                           lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=4), inner, max_size=3),
                           max_leaves=8)


# numbers a hand-edited or half-written summary.json may hold where a probability or a
# weight belongs (NaN and inf are written as the bare tokens json.dumps emits)
ODD = st.sampled_from([0.0, -0.0, 1e-300, -0.5, 2.0, 1e38, 1e39, math.nan, math.inf])


@st.composite
def summaries(draw):
    """The text of a summary.json: a valid one of K = 1 or 2 clusters, then broken: near
    misses (right shape, odd numbers: mixing [0], unnormalised, negative, NaN tokens),
    dropped, replaced or extra fields, truncation or random bytes."""
    k = draw(st.sampled_from([1, 2]))
    weights = [[draw(st.floats(-5, 5)) for _ in range(2)] for _ in range(k)]
    p = draw(st.floats(0, 1))
    summary = {"method": "maxent", "num_clusters": k, "feature_names": ["red", "yellow"],
               "weights": weights, "mixing": [1.0] if k == 1 else [p, 1 - p]}
    miss = draw(st.sampled_from(["none", "weight", "probability", "scale"]))
    if miss in ("weight", "probability"):  # one odd number where predict reads one
        row = summary["weights"][draw(st.integers(0, k - 1))] if miss == "weight" \
            else summary["mixing"]
        row[draw(st.integers(0, len(row) - 1))] = draw(ODD)
    elif miss == "scale":  # mixing all zero, unnormalised or negative
        factor = draw(st.sampled_from([0.0, 0.0, 0.5, 2.0, -1.0]))
        summary["mixing"] = [factor * x for x in summary["mixing"]]
    for key in draw(st.sets(st.sampled_from(sorted(summary)), max_size=2)):
        if draw(st.booleans()):
            del summary[key]
        else:
            summary[key] = draw(JSON_VALUES)
    summary.update(draw(st.dictionaries(st.text(max_size=6), JSON_VALUES, max_size=2)))
    root = draw(st.sampled_from(["object", "object", "object", "any"]))
    text = json.dumps(summary if root == "object" else draw(JSON_VALUES))
    damage = draw(st.sampled_from(["none", "none", "none", "truncate", "bytes"]))
    if damage == "truncate":
        return text[:draw(st.integers(0, len(text)))].encode()
    if damage == "bytes":
        return draw(st.binary(max_size=40))
    return text.encode()


@given(summaries())
def test_predict_summaries(fitted, scratch_root, text):
    scratch = tempfile.mkdtemp(dir=scratch_root)
    fit = os.path.join(scratch, "fit")
    os.mkdir(fit)
    shutil.copyfile(os.path.join(fitted, "mdp.npz"), os.path.join(fit, "mdp.npz"))
    with open(os.path.join(fit, "summary.json"), "wb") as f:
        f.write(text)
    out = os.path.join(scratch, "pred")
    check_run(["predict", "--fit", fit, "--demos", DEMOS, "--out", out], scratch, out,
              "predict")


# --out situations: (name, how to make it under the scratch folder, the expected status)
def _file(p):
    open(p, "w").close()


def _under_file(p):
    _file(os.path.dirname(p))


def _previous(command):
    def make(p):
        os.mkdir(p)
        for name in outputs.LAYOUTS[command][1]:
            with open(os.path.join(p, name), "w") as f:
                f.write("stale")
    return make


def _foreign(p):
    os.mkdir(p)
    _file(os.path.join(p, "notes.txt"))


SITUATIONS = {
    "new": (lambda p: None, 0),
    "new under missing folders": (lambda p: None, 0),
    "empty folder": (os.mkdir, 0),
    "file": (_file, 2),
    "under a file": (_under_file, 2),
    "read-only folder": (os.mkdir, 2),
    "in a read-only folder": (lambda p: None, 2),
    "previous fit": (_previous("fit"), {"fit": 0, "predict": 2}),
    "previous prediction": (_previous("predict"), {"fit": 2, "predict": 0}),
    "foreign file": (_foreign, 2),
    "the fit's own folder": (None, {"fit": 0, "predict": 2}),
}


@given(st.sampled_from(sorted(SITUATIONS)), st.sampled_from(["fit", "predict"]))
def test_out_situations(fitted, scratch_root, situation, command):
    scratch = tempfile.mkdtemp(dir=scratch_root)
    make, expected = SITUATIONS[situation]
    out = os.path.join(scratch, "a", "b", "out") if "missing" in situation else \
        os.path.join(scratch, "under", "out") if situation == "under a file" else \
        os.path.join(scratch, "out")
    mdp = MDP
    if situation == "the fit's own folder":  # refit from, or predict into, a fit folder
        shutil.copytree(fitted, out)
        mdp = os.path.join(out, "mdp.npz")
    else:
        make(out)
    argv = (["fit", "--mdp", mdp, "--demos", DEMOS, "--method", "maxent",
             "--max-iterations", "2", "--out", out] if command == "fit"
            else ["predict", "--fit", fitted, "--demos", DEMOS, "--out", out])
    denied = {"read-only folder": out, "in a read-only folder": scratch}.get(situation)
    denied = denied and os.path.abspath(denied)
    real_access = os.access

    def access(path, mode):  # chmod would not stop root, which the tests may run as
        if denied and os.path.abspath(path) == denied and mode & os.W_OK:
            return False
        return real_access(path, mode)

    with mock.patch.object(outputs.os, "access", access) if denied else \
            contextlib.nullcontext():
        status = check_run(argv, scratch, out, command)
    expected = expected[command] if isinstance(expected, dict) else expected
    assert status == expected, (situation, command)


NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
ARRAYS = st.builds(lambda values, float32: np.array(values, np.float32 if float32 else float),
                   st.lists(st.one_of(NON_FINITE, st.floats(width=32)), max_size=4),
                   st.booleans())


@given(st.recursive(st.none() | NON_FINITE | NUMBERS | st.text(max_size=4) | ARRAYS,
                    lambda inner: st.lists(inner, max_size=3)
                    | st.dictionaries(st.text(max_size=4), inner, max_size=3), max_leaves=12))
def test_json_writer(scratch_root, value):
    # Every JSON file goes through write_json: strict JSON, or a NonFiniteError and no file.
    path = os.path.join(tempfile.mkdtemp(dir=scratch_root), "out.json")
    try:
        write_json(path, value)
    except NonFiniteError as err:
        assert find_non_finite(value) is not None and "\n" not in str(err)
        assert not os.path.exists(path) and os.listdir(os.path.dirname(path)) == []
        return
    with open(path) as f:
        strict_json(f.read())
