"""Regressions of issue 9's command-line items (2, 4, 7, 12, 14), in-process on the embedded
data: each bad input exits 2 with one line on stderr and writes nothing."""

import json
import os
import pathlib
import re
import shutil
from importlib import resources

import jax
import numpy as np
import pytest

from bcirl import cli
from bcirl.inference.methods import METHODS, Method
from bcirl.inference.results import IRLResult

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("cli_errors")

DATA = resources.files("bcirl.data")
MDP, DEMOS = str(DATA / "colour_gridworld_mdp.npz"), str(DATA / "colour_gridworld_demos.npz")
FIT = ["fit", "--mdp", MDP, "--demos", DEMOS, "--method", "maxent", "--max-iterations", "2"]
ROOT = pathlib.Path(__file__).parent.parent


@pytest.fixture(scope="module")
def fit_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli-errors") / "fit"
    assert cli.main([*FIT, "--out", str(folder)]) == 0
    return folder


# item 2: non-finite numbers never reach a fit or a file
@pytest.mark.parametrize("option, value", [("--l2", "nan"), ("--l2", "inf"), ("--l2", "1e300"),
                                           ("--l2", "-1"), ("--alpha", "0"),
                                           ("--alpha", "nan"), ("--max-clusters", "0"),
                                           ("--max-iterations", "0"),
                                           ("--max-iterations", "10" * 300),
                                           ("--num-chains", "0"), ("--num-warmup", "-1"),
                                           ("--num-samples", "0"), ("--prior-scale", "0"),
                                           ("--temperature", "nan")])
def test_bad_numbers_are_refused_at_parse_time(tmp_path, option, value, one_line_error):
    line = one_line_error([*FIT, f"{option}={value}", "--out", str(tmp_path / "o")])
    assert f"argument {option}: must be" in line and "(see bcirl fit --help)" in line
    assert not (tmp_path / "o").exists()


def test_a_diverged_fit_is_an_error_not_a_file(tmp_path, monkeypatch, one_line_error):
    def diverged(key, mdp, features, demos, **options):
        n = demos.num_demos
        return IRLResult("maxent", np.full((1, 2), np.nan), np.ones(1), np.ones((n, 1)),
                         np.full(n, np.nan), features.names)

    monkeypatch.setitem(METHODS, "maxent", Method(diverged, ("max_iterations",), "diverges"))
    line = one_line_error([*FIT, "--out", str(tmp_path / "o")])
    assert "the fit produced non-finite weights" in line
    assert not (tmp_path / "o").exists()


def test_no_module_writes_json_past_the_strict_writer():
    # The class, not the instance: json.dump(s) only in models/jsonio.py (allow_nan=False).
    calls = [str(path.relative_to(ROOT)) for folder in ("bcirl", "inference", "tasks", "models")
             for path in (ROOT / folder).rglob("*.py")
             if re.search(r"json\.dumps?\(", path.read_text()) and path.name != "jsonio.py"]
    assert calls == []


@pytest.mark.parametrize("summary, message", [
    ('{"weights": [[NaN, 1]], "mixing": [1]}', "token NaN"),
    ('{"weights": [[1, 1]], "mixing": [0]}', "mixing must be non-negative probabilities"),
])
def test_predict_refuses_non_finite_weights_and_improper_mixing(
        tmp_path, fit_folder, summary, message, one_line_error):
    fit = tmp_path / "fit"
    shutil.copytree(fit_folder, fit)
    (fit / "summary.json").write_text(summary)
    argv = ["predict", "--fit", str(fit), "--demos", DEMOS, "--out", str(tmp_path / "p")]
    assert message in one_line_error(argv, "predict")
    assert not (tmp_path / "p").exists()


# item 4: --out is checked before any work; outputs replace a previous fit whole
def test_refit_into_the_folder_holding_the_fits_own_mdp(capsys, tmp_path, fit_folder):
    out = tmp_path / "fit"
    shutil.copytree(fit_folder, out)
    (out / "posterior.nc").write_text("from an earlier Bayesian fit")
    argv = ["fit", "--mdp", str(out / "mdp.npz"), *FIT[3:], "--out", str(out)]
    assert cli.main(argv) == 0, capsys.readouterr().err
    assert sorted(os.listdir(out)) == ["mdp.npz", "summary.json"]  # the stale posterior went
    assert sorted(os.listdir(tmp_path)) == ["fit"]  # no temporary folder left
    assert (out / "mdp.npz").read_bytes() == (fit_folder / "mdp.npz").read_bytes()


@pytest.mark.parametrize("command", ["fit", "predict", "demo"])
def test_bad_out_is_refused_before_the_data_is_read(tmp_path, command, one_line_error):
    (tmp_path / "file").write_text("x")
    missing = str(tmp_path / "missing.npz")  # read before --out was checked, it would fail
    argv = {"fit": ["fit", "--mdp", missing, "--demos", missing, "--method", "maxent"],
            "predict": ["predict", "--fit", str(tmp_path / "nowhere"), "--demos", missing],
            "demo": ["demo"]}[command]
    for out, message in ((tmp_path / "file", "is a file"),
                         (tmp_path / "file" / "x", "lies under")):
        line = one_line_error([*argv, "--out", str(out)], command)
        assert message in line
    assert sorted(os.listdir(tmp_path)) == ["file"]


# item 7: a broken summary.json is one clear line naming the field
@pytest.mark.parametrize("summary, message", [
    ("", "not valid JSON"), ('{"weights": [[1, 2]]', "not valid JSON"), ("[]", "JSON object"),
    ('{"mixing": [1]}', "'weights' is missing"), ('{"weights": [[1, 2]]}', "'mixing' is missing"),
    ('{"weights": [["a", "b"]], "mixing": [1]}', "weights must be a list of lists"),
    ('{"weights": [[1, 2, 3]], "mixing": [1]}', r"shape (K, 2)"),
    ('{"weights": [[1, 2]], "mixing": [-1]}', "non-negative"),
])
def test_predict_names_the_broken_summary_field(
        tmp_path, fit_folder, summary, message, one_line_error):
    fit = tmp_path / "fit"
    shutil.copytree(fit_folder, fit)
    (fit / "summary.json").write_text(summary)
    argv = ["predict", "--fit", str(fit), "--demos", DEMOS, "--out", str(tmp_path / "p")]
    assert message in one_line_error(argv, "predict")


# item 12: K is capped at the number of demonstrations, and the user is told
def test_max_clusters_is_capped_with_a_notice(capsys, tmp_path, monkeypatch):
    seen = {}

    def record(key, mdp, features, demos, *, max_clusters, alpha=1.0):
        seen["max_clusters"] = max_clusters
        n = demos.num_demos
        return IRLResult("em", np.zeros((1, 2)), np.ones(1), np.ones((n, 1)), np.zeros(n),
                         features.names)

    monkeypatch.setitem(METHODS, "em", Method(record, ("max_clusters", "alpha"), "records"))
    out = tmp_path / "o"
    argv = ["fit", "--mdp", MDP, "--demos", DEMOS, "--method", "em", "--max-clusters", "100000",
            "--out", str(out)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert err.strip() == ("bcirl fit: note: --max-clusters 100000 capped to 200, the number of "
                           "demonstrations")
    assert seen["max_clusters"] == 200
    assert json.loads((out / "summary.json").read_text())["max_clusters_requested"] == 100000


def test_sampler_options_are_refused_for_methods_that_ignore_them(tmp_path, one_line_error):
    line = one_line_error([*FIT, "--num-chains", "2", "--out", str(tmp_path / "o")])
    assert line == ("bcirl fit: error: --num-chains is not an option of --method maxent (it "
                    "applies to: bayes, nuts)")
    assert not (tmp_path / "o").exists()
    # --max-iterations and --restarts reach maxent and em only (margin used to ignore them).
    margin = [a if a != "maxent" else "margin" for a in FIT]
    line = one_line_error([*margin, "--out", str(tmp_path / "o")])
    assert line == ("bcirl fit: error: --max-iterations is not an option of --method margin "
                    "(it applies to: maxent, em, trajectory)")
    line = one_line_error([*FIT, "--restarts", "2", "--out", str(tmp_path / "o")])
    assert line.endswith("--restarts is not an option of --method maxent (it applies to: em)")
    line = one_line_error([*FIT, "--refine-rounds", "0", "--out", str(tmp_path / "o")])
    assert line.endswith("--refine-rounds is not an option of --method maxent (it applies to: "
                         "em, svi, nuts)")
    for flag, value in (("--occam", "hessian"), ("--refit", "lbfgs")):
        line = one_line_error([*FIT, flag, value, "--out", str(tmp_path / "o")])
        assert line.endswith(f"{flag} is not an option of --method maxent (it applies to: em, "
                             "svi, nuts)")
    assert not (tmp_path / "o").exists()
    # The mixtures' options used to have defaults and were silently ignored by maxent.
    line = one_line_error([*FIT, "--alpha", "2", "--out", str(tmp_path / "o")])
    assert line.endswith("--alpha is not an option of --method maxent (it applies to: em, svi, "
                         "nuts)")
    line = one_line_error([*FIT, "--max-clusters", "3", "--out", str(tmp_path / "o")])
    assert line.endswith("--max-clusters is not an option of --method maxent (it applies to: "
                         "em, svi, nuts)")
    line = one_line_error([*margin, "--l2", "0.5", "--out", str(tmp_path / "o")])
    assert "--l2 is not an option of --method margin (it applies to: maxent, trajectory)" in line
    assert not (tmp_path / "o").exists()


# item 14: usage errors are one line with a short hint, exit 2
@pytest.mark.parametrize("argv, command, message", [
    (["fit", "--mdp", MDP], "fit", "the following arguments are required: --method, --out"),
    # the inputs depend on --method, so they are checked once it is known
    (["fit", "--mdp", MDP, "--method", "maxent", "--out", "o"], "fit",
     "the following arguments are required: --demos"),
    (["fit", *FIT[1:], "--method", "telepathy", "--out", "o"], "fit", "invalid choice"),
    (["predict", "--fit"], "predict", "expected one argument"),
    (["fly"], "", "invalid choice"),
    ([], "", "the following arguments are required: command"),
    (["demo", "--out", "o", "extra\nline"], "", "unrecognized arguments"),
])
def test_usage_errors_are_one_line(capsys, argv, command, message):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    prog = f"bcirl {command}".strip()
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: "), err
    assert message in err and err.endswith(f"(see {prog} --help)\n")


def test_impossible_demonstrations_are_refused_unless_allowed(tmp_path, fit_folder,
                                                              one_line_error):
    # A step to a state the demonstrated action cannot reach (issue 9, item 13): refused by
    # fit and predict, naming the demonstration; accepted with --allow-impossible.
    from bcirl.models import load_demos, load_mdp, save_demos
    from bcirl.models.demonstrations import Demonstrations

    mdp, _ = load_mdp(MDP)
    demos, _ = load_demos(DEMOS)
    states = np.asarray(demos.states).copy()
    actions = np.asarray(demos.actions)
    reachable = set(np.asarray(mdp.next_states)[states[0, 0], actions[0, 0]][
        np.asarray(mdp.next_probs)[states[0, 0], actions[0, 0]] > 0].tolist())
    states[0, 1] = next(s for s in range(mdp.num_states) if s not in reachable)
    path = tmp_path / "impossible.npz"
    save_demos(path, Demonstrations(states, actions, np.asarray(demos.lengths)))
    fit = ["fit", "--mdp", MDP, "--demos", str(path), "--method", "maxent",
           "--max-iterations", "2"]
    assert "demonstration 0" in one_line_error([*fit, "--out", str(tmp_path / "a")])
    assert cli.main([*fit, "--allow-impossible", "--out", str(tmp_path / "b")]) == 0
    predict = ["predict", "--fit", str(fit_folder), "--demos", str(path)]
    assert "demonstration 0" in one_line_error(
        [*predict, "--out", str(tmp_path / "c")], "predict")
    assert cli.main([*predict, "--allow-impossible", "--out", str(tmp_path / "d")]) == 0


def test_prior_scale_and_temperature_reach_em_and_svi(tmp_path, monkeypatch, capsys):
    """`--prior-scale` and `--temperature` are EM's and SVI's options too (they were refused
    for them): the CLI passes them to `fit_em`, and `--method svi` to its EM start and to
    `fit_svi` alike."""
    from bcirl.inference import methods

    calls = []

    def recorder(name):
        def fit(key, mdp, features, demos, **options):
            calls.append((name, options))
            n = demos.num_demos
            return IRLResult(name, np.zeros((1, features.num_features)), np.ones(1),
                             np.ones((n, 1)), np.zeros(n), features.names)
        return fit

    monkeypatch.setattr(methods, "fit_em", recorder("em"))
    monkeypatch.setattr(methods, "fit_svi", recorder("svi"))
    argv = ["fit", "--mdp", MDP, "--demos", DEMOS, "--method", "em", "--prior-scale", "3",
            "--temperature", "0.5", "--out", str(tmp_path / "em")]
    assert cli.main(argv) == 0
    assert [(n, o["prior_scale"], o["temperature"]) for n, o in calls] == [("em", 3.0, 0.5)]
    calls.clear()
    mdp, features, demos = cli_inputs()
    methods.METHODS["svi"].fit(jax.random.key(0), mdp, features, demos, prior_scale=2.0,
                               temperature=4.0)
    assert [(n, o["prior_scale"], o["temperature"]) for n, o in calls] == [
        ("em", 2.0, 4.0), ("svi", 2.0, 4.0)]
    capsys.readouterr()


def cli_inputs():
    """The CLI test data as `(mdp, features, demos)`."""
    from bcirl.models import load_demos, load_mdp

    mdp, features = load_mdp(MDP)
    demos, _ = load_demos(DEMOS)
    return mdp, features, demos
