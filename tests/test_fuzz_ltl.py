"""Fuzz tests of the LTL inputs (issue 9): formula text, `--grid` files and the `bcirl ltl`
command line. Each input is either accepted or refused with one `InputError` (the CLI: exit
2 and exactly one line on stderr); nothing else, never a traceback.

The example counts come from the hypothesis profile (tests/conftest.py): "ci" by default,
`HYPOTHESIS_PROFILE=long` for a longer local hunt.
"""

import contextlib
import io
import json
import os
import tempfile
from unittest import mock

import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st

from bcirl import cli
from bcirl.models import InputError
from bcirl.tasks import ltl, ltl_experiment
from bcirl.tasks import ltl_layout as L

D = ltl.MAX_DEPTH

# -- formulas ----------------------------------------------------------------------------------

TOKENS = ["a", "b", "o", "r1", "goal_2", "true", "false", "!", "X", "WX", "F", "G", "U", "R",
          "&", "|", "->", "<->", "(", ")", " "]
JUNK = ["#", "-", ">", "<", "A", "W", "1", "_", "=", "é", "λ", "😀", "\u2028", "\x00", "\t",
        "\n", "\ud800", "\\", "'", '"']


def _alternating(n):
    text = "a"
    for i in range(n):
        text = f"({'ab'[i % 2]} {'&|'[i % 2]} {text})"
    return text


SHAPES = {  # n levels deep
    "parentheses": _alternating,
    "X": lambda n: "X " * n + "a",
    "F!": lambda n: "F!" * (n // 2) + "F" * (n % 2) + " a",
    "U chain": lambda n: " U ".join("ab"[i % 2] for i in range(n + 1)),
    "-> chain": lambda n: " -> ".join("ab"[i % 2] for i in range(n + 1)),
    "goals": lambda n: "X " * (n % 2) + "F(a & " * (n // 2) + "b" + ")" * (n // 2),
}

token_soup = st.lists(st.sampled_from(TOKENS + JUNK), max_size=40).map("".join)
deep = st.builds(lambda shape, n, before, after: before + SHAPES[shape](n) + after,
                 st.sampled_from(sorted(SHAPES)),
                 st.sampled_from([D, D + 1, 2_000, D - 1, 1]),
                 st.sampled_from(["", "!", "G ", "a & ", "(", "#"]),
                 st.sampled_from(["", " & b", " U b", ")", " b"]))
chains = st.builds(lambda op, n, term: f" {op} ".join([term] * n),
                   st.sampled_from(["&", "|", "U", "->"]), st.integers(1, 3_000),
                   st.sampled_from(["a", "F b", "(a U b)", "!o", "X"]))
formula_text = st.one_of(token_soup, st.text(max_size=40), deep, chains)


def _one_line(err: Exception) -> bool:
    return "\n" not in str(err) and "\r" not in str(err) and len(str(err)) < 400


@given(formula_text)
@example("(" * 90 + "a" + ")" * 90)  # the defects of issue 9 (item 8), always tried
@example("X " * 990 + "a")
@example(" & ".join(["a"] * 1_000))
@example(" U ".join(["a", "b"] * 250))
def test_parse_accepts_or_raises_input_error(text):
    try:
        f = ltl.parse(text)
    except InputError as err:
        event("refused")
        assert _one_line(err), str(err)
        return
    event("parsed")
    if len(f.atoms()) <= 3:  # then every formula drawn translates in well under a second
        ltl.evaluate(f, [{"a"}, {"b"}, {"a", "b"}, set()])  # the recursive oracle
        try:
            ltl.to_dfa(f)
        except InputError as err:  # e.g. too large to translate
            assert _one_line(err)
    assert ltl.depth(f) <= D
    assert ltl.parse(str(f)) == f and hash(f) == hash(ltl.parse(str(f)))


# -- grid files --------------------------------------------------------------------------------

junk_value = st.one_of(
    st.none(), st.booleans(), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6), st.integers(-10**40, 10**40), st.sampled_from(["03", "4", "", "1e9"]),
    st.lists(st.integers(-3, 9), max_size=3), st.lists(st.lists(st.integers(0, 3))),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def mostly(good):
    return st.one_of(good, good, good, junk_value)


cell = st.one_of(st.lists(mostly(st.integers(0, 5)), min_size=2, max_size=2), junk_value)
shape = st.one_of(st.lists(mostly(st.integers(1, 6)), min_size=2, max_size=2), junk_value,
                  st.sampled_from([[100_000, 100_000], [0, 3], [1, 250_000], [501, 500]]))
region_name = st.one_of(st.sampled_from(["a", "b", "o", "r1", "true", "A", "1x", ""]),
                        st.text(max_size=4))
regions = st.one_of(
    st.dictionaries(region_name, st.one_of(st.lists(cell, max_size=4), junk_value), max_size=4),
    junk_value)


@st.composite
def valid_grid(draw):
    """A well-formed grid with a (possibly empty) region for each atom of `valid_spec`."""
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    cells = st.tuples(st.integers(0, h - 1), st.integers(0, w - 1)).map(list)
    data = {"shape": [h, w], "start": draw(cells),
            "regions": {a: draw(st.lists(cells, max_size=3)) for a in ("a", "b", "o", "r1")}}
    if draw(st.booleans()):
        data["slip"] = draw(st.floats(0, 1))
    if draw(st.booleans()):
        data["max_steps"] = draw(st.integers(1, L.MAX_STEPS))
    return data


@st.composite
def mutated_grid(draw):
    """A valid grid with one field (or one cell of a region) replaced by junk or removed, or
    its shape made huge."""
    data = draw(valid_grid())
    key = draw(st.sampled_from(["shape", "start", "regions", "slip", "max_steps", "cell",
                                "size"]))
    if key == "cell":
        data["regions"]["a"].append(draw(cell))
    elif key == "size":  # at, just past and far past the cap on cells
        data["shape"] = draw(st.sampled_from([[500, 500], [501, 500], [1, 250_001],
                                              [100_000, 100_000], [10**12, 10**12]]))
    elif draw(st.integers(0, 4)) == 0:
        data.pop(key, None)
    else:
        data[key] = draw(junk_value)
    return data


grid = st.one_of(
    valid_grid(), valid_grid(), mutated_grid(), mutated_grid(),
    st.fixed_dictionaries({"shape": shape, "start": cell, "regions": regions}, optional={
        "slip": mostly(st.floats(0, 1)), "max_steps": mostly(st.integers(1, 200)),
        "extra": junk_value}),
    st.dictionaries(st.sampled_from(["shape", "start", "regions", "slip", "max_steps"]),
                    junk_value),
    st.recursive(junk_value, lambda inner: st.lists(inner) | st.dictionaries(st.text(), inner),
                 max_leaves=8))


@st.composite
def grid_bytes(draw):
    """A grid as file bytes: JSON (perhaps with non-ASCII kept, NaN tokens, raw bytes spliced
    in) or arbitrary bytes."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=60))
    text = json.dumps(draw(grid), ensure_ascii=draw(st.booleans()))
    raw = text.encode("utf-8", "surrogatepass")  # a lone surrogate gives invalid UTF-8
    if draw(st.integers(0, 4)) == 0:
        at = draw(st.integers(0, len(raw)))
        bad = draw(st.sampled_from([b"\xff", b"\xc3", b"\x00", b"\xed\xa0\x80"]))
        raw = raw[:at] + bad + raw[at:]
    return raw


@pytest.fixture(scope="module")
def folder():
    with tempfile.TemporaryDirectory() as name:
        yield name


def _write(folder, raw: bytes) -> str:
    path = os.path.join(folder, "grid.json")
    with open(path, "wb") as f:
        f.write(raw)
    return path


def _valid(layout: L.GridLayout) -> bool:
    (h, w), plain = layout.shape, lambda x: type(x) is int
    cells = [layout.start, *(c for where in layout.regions.values() for c in where)]
    return (plain(h) and plain(w) and 1 <= h * w <= L.MAX_CELLS
            and all(plain(r) and plain(c) and 0 <= r < h and 0 <= c < w for r, c in cells)
            and type(layout.slip) is float and 0.0 <= layout.slip <= 1.0
            and plain(layout.max_steps) and 1 <= layout.max_steps <= L.MAX_STEPS
            and all(ltl.ATOM_PATTERN.fullmatch(a) for a in layout.regions))


def _as_written(layout: L.GridLayout, data: dict) -> bool:
    """Whether every number the layout holds is the file's own: nothing was coerced (an int
    from True, 4.7 or "4"; a cell from "03")."""
    def ints(values):
        return [v if type(v) is int else None for v in values]

    default = {"slip": 0.0, "max_steps": 100}
    return (ints(data["shape"]) == list(layout.shape) and ints(data["start"]) == list(layout.start)
            and {a: [ints(c) for c in where] for a, where in data["regions"].items()}
            == {a: [list(c) for c in where] for a, where in layout.regions.items()}
            and type(data.get("max_steps", 100)) is int
            and type(data.get("slip", 0.0)) in (int, float)
            and all(data.get(k, v) == getattr(layout, k) for k, v in default.items()))


def _grid_json(**change) -> bytes:
    return json.dumps({"shape": [4, 5], "start": [3, 0], "regions": {"a": [[0, 4]]}}
                      | change).encode()


@given(grid_bytes())
# the defects of issue 9 (item 9), always tried besides the generated grids
@example(_grid_json(shape=[501, 500]))
@example(_grid_json(shape=[100_000, 100_000]))
@example(_grid_json(shape=[4.7, 5]))
@example(_grid_json(max_steps=2.9))
@example(_grid_json(max_steps=True))
@example(_grid_json(regions={"a": ["03"]}))
@example(_grid_json(regions={"a": [[True, 3]]}))
@example(_grid_json(slip=None))
@example(_grid_json(slip=float("nan")))
@example(b'{"shape": [4, 5], "\xff": 1}')
@example(b"[" * 100_000 + b"]" * 100_000)
def test_load_layout_accepts_valid_grids_or_raises_input_error(folder, raw):
    try:
        layout = L.load_layout(_write(folder, raw))
    except InputError as err:
        event("refused")
        assert _one_line(err), str(err)
        return
    event("loaded")
    assert _valid(layout) and _as_written(layout, json.loads(raw.decode("utf-8")))


# -- the command line --------------------------------------------------------------------------

class _Reached(Exception):
    """The CLI got past parsing and loading to building the experiment's MDP."""


def _ltl(argv: list[str]) -> tuple[object, str]:
    """Run `bcirl ltl argv` in-process; the experiment itself is never built (its grid MDP
    raises `_Reached`). Returns the exit status (or `_Reached`) and stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), \
            mock.patch.object(ltl_experiment, "grid_mdp", side_effect=_Reached):
        try:
            code = cli.main(["ltl", *argv])
        except _Reached:
            code = _Reached
        except SystemExit as done:  # argparse
            code = done.code
    return code, err.getvalue()


def _refused_in_one_line(code, err: str) -> bool:
    return (code == 2 and err.count("\n") == 1 and err.startswith("bcirl ltl: error: ")
            and "Traceback" not in err)


valid_spec = st.sampled_from(["F a & G !o", "F(a & F b)", "G !o", "a U b", "F r1", "F a",
                              "F(r1 & F(b & F a)) & G !o", "a R b | X a"])


@given(st.one_of(valid_spec, formula_text),
       st.one_of(st.none(), grid_bytes(), valid_grid().map(lambda g: json.dumps(g).encode())))
def test_ltl_cli_reaches_the_experiment_or_exits_2_with_one_line(folder, spec, raw):
    argv = [f"--spec={spec}", "--steps", "1", "--seeds", "1", "--envs", "1",
            "--out", os.path.join(folder, "out")]
    if raw is not None:
        argv += ["--grid", _write(folder, raw)]
    code, err = _ltl(argv)
    event("reached the experiment" if code is _Reached else f"exit {code}")
    assert code is _Reached or _refused_in_one_line(code, err), (code, err)


@given(deep)
def test_ltl_cli_deep_formulas_reach_the_experiment_or_exit_2_with_one_line(folder, spec):
    code, err = _ltl([f"--spec={spec}", "--out", os.path.join(folder, "out")])
    event("reached the experiment" if code is _Reached else f"exit {code}")
    assert code is _Reached or _refused_in_one_line(code, err), (code, err)


@given(st.integers(-2**70, 2**70), st.integers(-2**70, 2**70))
def test_ltl_seed_and_steps_parse_in_range_or_exit_2(seed, steps):
    try:
        args = cli.build_parser().parse_args(["ltl", "--seed", str(seed), "--steps", str(steps),
                                              "--out", "o"])
    except SystemExit as done:
        assert done.code == 2 and not (0 <= seed < 2**32 and 1 <= steps <= 10**9)
        return
    assert args.seed == seed and 0 <= seed < 2**32 and args.steps == steps <= 10**9


@pytest.mark.parametrize("spec, grid, match", [  # end to end, nothing stubbed
    ("X " * 990 + "r1", None, "nests 990 levels deep"),
    ("(" * 90 + "zz" + ")" * 90, None, "'zz' of the specification has no region"),
    (" & ".join(["F zz"] * 1_000), None, "'zz' of the specification has no region"),
    (" U ".join(["r1"] * 500), None, "nests 499 levels deep"),
    ("F a", b'{"shape": [100000, 100000], "start": [0, 0], "regions": {}}', "at most 250,000"),
    ("F a", b'{"shape": [4, 4], "start": [0, 0], "regions": {"a": [[0, 3]]}, "\xff": 1}',
     "not UTF-8"),
])
def test_ltl_cli_end_to_end_refusals(folder, spec, grid, match):
    argv = [f"--spec={spec}", "--out", os.path.join(folder, "out")]
    if grid is not None:
        argv += ["--grid", _write(folder, grid)]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = cli.main(["ltl", *argv])
    assert _refused_in_one_line(code, err.getvalue()) and match in err.getvalue()
