"""`bcirl ltl`: outputs, the grid file, and user errors (exit 2, one line on stderr)."""

import json

import pytest

from bcirl import cli


def _grid(tmp_path, **extra):
    path = tmp_path / "grid.json"
    path.write_text(json.dumps({"shape": [4, 5], "start": [3, 0], "max_steps": 30,
                                "regions": {"a": [[0, 4]], "b": [[3, 4]], "o": [[1, 1], [2, 1]]}}
                               | extra))
    return str(path)


def test_ltl_writes_curves_and_plot(tmp_path, capsys):
    out = tmp_path / "out"
    code = cli.main(["ltl", "--spec", "F(b & F a) & G !o", "--grid", _grid(tmp_path),
                     "--steps", "60000", "--seeds", "3", "--envs", "16", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "prior: median env steps to 90% success" in printed
    assert "no_prior:" in printed
    record = json.loads((out / "curves.json").read_text())
    assert (out / "curves.png").stat().st_size > 1000
    assert record["spec"] == "F(b & F a) & G !o" and record["grid"]["shape"] == [4, 5]
    for name in ("prior", "no_prior"):
        v = record["variants"][name]
        num = len(v["env_steps"])
        assert num == -(-60000 // (16 * 8)) and v["env_steps"][-1] == num * 16 * 8
        for curve in ("success_rate", "return"):
            assert set(v[curve]) == {"mean", "p5", "p95"} and len(v[curve]["mean"]) == num
            assert all(lo <= m + 1e-9 and m <= hi + 1e-9 for lo, m, hi in
                       zip(v[curve]["p5"], v[curve]["mean"], v[curve]["p95"], strict=True))
        assert len(v["steps_to_threshold"]) == 3 and v["seeds"] == 3
    # a short corridor-like task: the prior variant gets to 90% on every seed
    assert record["variants"]["prior"]["reached"] == 3


@pytest.mark.parametrize("argv,match", [
    (["--spec", "F(r1 & "], "column"),
    (["--spec", "F r1 & G !r1"], "unsatisfiable"),
    (["--spec", "F r9"], "no region"),
    (["--spec", "G !o"], "already satisfied"),
    (["--grid", "/nonexistent/grid.json"], "does not exist"),
])
def test_user_errors_exit_2_with_one_line(tmp_path, capsys, argv, match):
    code = cli.main(["ltl", *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("bcirl ltl: error:") and match in err


def test_spec_unsatisfiable_on_the_grid(tmp_path, capsys):
    walled = _grid(tmp_path, regions={"a": [[0, 4]], "o": [[0, 3], [1, 3], [1, 4]]})
    code = cli.main(["ltl", "--spec", "F a & G !o", "--grid", walled, "--out", str(tmp_path)])
    assert code == 2 and "cannot be satisfied on this grid" in capsys.readouterr().err


def _main(argv):
    """`cli.main(argv)`'s exit status, whether a usage error returns it or raises SystemExit."""
    try:
        return cli.main(argv)
    except SystemExit as done:
        return done.code


@pytest.mark.parametrize("argv", [  # issue 9, item 10: refused at parse time, no OverflowError
    ["ltl", "--seed", str(2**64)], ["ltl", "--seed", "-1"], ["ltl", "--seed", "4294967296"],
    ["ltl", "--steps", str(10**30)], ["ltl", "--steps", "0"], ["ltl", "--steps", "1e6"],
    ["ltl", "--seeds", "100000"], ["ltl", "--envs", "0"],
    ["fit", "--mdp", "m.npz", "--demos", "d.npz", "--method", "maxent", "--seed", str(2**40)],
])
def test_out_of_range_numbers_are_usage_errors(tmp_path, capsys, argv):
    option = next(a for a in argv if a in ("--seed", "--steps", "--seeds", "--envs"))
    code = _main([*argv, "--out", str(tmp_path / "o")])
    last = capsys.readouterr().err.strip().splitlines()[-1]  # usage lines before it, if any
    assert code == 2 and "Traceback" not in last
    assert last.startswith(f"bcirl {argv[0]}: error: argument {option}: must be an integer in")


def test_largest_seed_is_accepted():
    args = cli.build_parser().parse_args(["ltl", "--seed", "4294967295", "--steps", "1000000000",
                                          "--out", "o"])
    assert args.seed == 2**32 - 1 and args.steps == 10**9
