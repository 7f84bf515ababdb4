"""`bcirl tasks crossing generate` and `bcirl fit --trajectories F --method trajectory`,
in-process: a small generated set fitted end to end, and bad input refused in one line."""

import json

import numpy as np
import pytest

from bcirl import cli
from bcirl.models import TrajectoryModel, save_trajectories
from bcirl.models.trajectory import Scene

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("cli_trajectory")

# 12 scenes of 2 agents and 20 steps: the smallest set on which the proximity terms matter
# (at 10 steps the agents rarely meet and the fit cannot see their weight)
GENERATE = ["tasks", "crossing", "generate", "--scenes", "12", "--agents", "2", "--horizon",
            "20", "--seed", "0"]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("crossing") / "data"
    assert cli.main([*GENERATE, "--out", str(folder)]) == 0
    return folder / "trajectories.npz"


def _cosine(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


@pytest.mark.slow  # ~20 s on the loaded 2-core machine: generation and the fit both compile
def test_fit_recovers_the_demonstrators_weights(generated, tmp_path, capsys):
    with np.load(generated) as f:
        true_weights = f["true_weights"]
        assert f["controls"].shape == (12, 20, 2) and f["others"].shape == (12, 1, 21, 2)
    out = tmp_path / "fit"
    assert cli.main(["fit", "--trajectories", str(generated), "--method", "trajectory",
                     "--out", str(out)]) == 0
    assert "trajectory (laplace): weights goal" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "trajectory" and summary["partition"] == "laplace"
    assert summary["estimator"] == "trajectory_maxent" and summary["converged"]
    assert summary["feature_names"] == ["goal", "effort", "proximity", "predicted_proximity"]
    assert _cosine(summary["weights"][0], true_weights) > 0.99  # 0.9995 measured
    assert len(summary["per_demo_log_likelihood"]) == 12 == summary["num_demos"]
    assert summary["log_likelihood"] == pytest.approx(sum(summary["per_demo_log_likelihood"]),
                                                      rel=1e-5)
    history = summary["history"]  # mean NLL per demonstration, never increasing (L-BFGS)
    assert len(history) == summary["iterations"] and np.all(np.diff(history) <= 1e-4)
    assert history[-1] == pytest.approx(-summary["log_likelihood"] / 12, rel=1e-4)


def test_generate_with_a_minimum_length_writes_padded_trajectories_that_fit(tmp_path, capsys):
    folder = tmp_path / "short"
    argv = [*GENERATE, "--min-length", "12", "--out", str(folder)]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    with np.load(folder / "trajectories.npz") as f:
        lengths, controls = f["lengths"], f["controls"]
    assert f"{lengths.min()}-{lengths.max()} steps (padded to 20)" in printed
    assert lengths.min() >= 12 and lengths.max() <= 20 and len(set(lengths)) > 1
    assert np.all(controls[np.arange(20)[None] >= lengths[:, None]] == 0.0)
    # the same seed gives the same lengths
    assert cli.main([*GENERATE, "--min-length", "12", "--out", str(tmp_path / "again")]) == 0
    with np.load(tmp_path / "again" / "trajectories.npz") as f:
        np.testing.assert_array_equal(f["lengths"], lengths)
    out = tmp_path / "fit"
    assert cli.main(["fit", "--trajectories", str(folder / "trajectories.npz"), "--method",
                     "trajectory", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] and len(summary["per_demo_log_likelihood"]) == 12


def test_a_minimum_length_above_the_horizon_is_refused(tmp_path, one_line_error):
    line = one_line_error([*GENERATE, "--min-length", "21", "--out", str(tmp_path / "x")],
                          "tasks crossing generate")
    assert line.endswith("--min-length 21 exceeds --horizon 20")


@pytest.mark.parametrize("argv, message", [
    (["--mdp", "m.npz"], "--mdp is not an input of --method trajectory, which reads "
                         "--trajectories (see bcirl fit --help)"),
    ([], "the following arguments are required: --trajectories (see bcirl fit --help)"),
    (["--max-clusters", "3"], "--max-clusters is not an option of --method trajectory"),
    (["--allow-impossible"], "--allow-impossible is not an option of --method trajectory"),
    (["--restarts", "2"], "--restarts is not an option of --method trajectory (it applies "
                          "to: em)"),
    (["--partition", "exact"], "argument --partition: invalid choice: 'exact'"),
    (["--proposal-scale", "0.5"], "proposal_scale (--proposal-scale) is the importance "
                                  "sampler's: it applies to partition 'importance' only"),
])
def test_options_that_do_not_apply_are_refused(tmp_path, argv, message, one_line_error):
    tiny = tmp_path / "tiny.npz"  # a valid file: the last case is refused once it is read
    model = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator")
    zeros = np.zeros
    save_trajectories(tiny, model, Scene(zeros((1, 4)), zeros((1, 2)), zeros((1, 1, 3, 2)),
                                         zeros((1, 1))), zeros((1, 2, 2)))
    inputs = [] if argv in ([], ["--mdp", "m.npz"]) else ["--trajectories", str(tiny)]
    line = one_line_error(["fit", "--method", "trajectory", *inputs, *argv,
                                   "--out", str(tmp_path / "o")])
    assert message in line
    assert not (tmp_path / "o").exists()


def test_tabular_methods_refuse_trajectory_inputs(tmp_path, one_line_error):
    line = one_line_error(["fit", "--method", "maxent", "--trajectories", "t.npz",
                                   "--out", str(tmp_path / "o")])
    assert "--trajectories is not an input of --method maxent, which reads --mdp and --demos" \
        in line
    line = one_line_error(["fit", "--method", "maxent", "--mdp", "m", "--demos", "d",
                                   "--partition", "laplace", "--out", str(tmp_path / "o")])
    assert line.endswith("--partition is not an option of --method maxent (it applies to: "
                         "trajectory)")


def test_bad_trajectory_files_exit_2_naming_the_array(tmp_path, one_line_error):
    arrays = {"start": np.zeros((2, 4)), "goal": np.zeros((2, 2)),
              "others": np.zeros((2, 1, 4, 2)), "others_mask": np.ones((2, 1)),
              "controls": np.zeros((2, 3, 2)), "feature_names": np.array(["goal", "effort"]),
              "dynamics": np.array("unicycle"), "dt": np.array(0.1), "radius": np.array(1.0)}
    bad = dict(arrays, controls=np.full((2, 3, 2), np.nan))
    np.savez(tmp_path / "nan.npz", **bad)
    fit = ["fit", "--method", "trajectory", "--out", str(tmp_path / "o"), "--trajectories"]
    line = one_line_error([*fit, str(tmp_path / "nan.npz")])
    assert line.endswith("nan.npz: controls has a non-finite value (nan) at index (0, 0, 0)")
    np.savez(tmp_path / "short.npz", **{k: a for k, a in arrays.items() if k != "goal"})
    line = one_line_error([*fit, str(tmp_path / "short.npz")])
    assert "short.npz lacks the array(s) ['goal']" in line
    assert not (tmp_path / "o").exists()
    # a fit of trajectories is no input for the tabular predict
    (tmp_path / "fit").mkdir()
    (tmp_path / "fit" / "summary.json").write_text('{"method": "trajectory"}')
    line = one_line_error(["predict", "--fit", str(tmp_path / "fit"), "--demos", "d",
                                   "--out", str(tmp_path / "p")], "predict")
    assert "takes tabular fits only" in line


def test_generate_refuses_a_foreign_output_folder(tmp_path, one_line_error):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    line = one_line_error([*GENERATE, "--out", str(tmp_path / "o")], "tasks crossing generate")
    assert "holds 'notes.txt'" in line
    line = one_line_error([*GENERATE[:3], "--agents", "5", "--out", "x"],
                          "tasks crossing generate")
    assert "argument --agents: must be an integer in [2, 4]" in line


def test_importance_partition_refuses_a_diverged_fit_and_l2_bounds_it(tmp_path, one_line_error):
    # Demonstrations at the exact optimum (zero controls at the goal): every perturbation has
    # more effort and more distance to the goal, so the sampled likelihood grows without bound
    # as the weights grow, and L-BFGS runs off (to |w| ~ 1e16) instead of finding weights.
    model = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator")
    zeros = np.zeros
    scenes = Scene(zeros((2, 4)), zeros((2, 2)), zeros((2, 1, 4, 2)), zeros((2, 1)))
    save_trajectories(tmp_path / "mode.npz", model, scenes, zeros((2, 3, 2)))
    fit = ["fit", "--trajectories", str(tmp_path / "mode.npz"), "--method", "trajectory",
           "--partition", "importance", "--seed", "1"]
    line = one_line_error([*fit, "--out", str(tmp_path / "o")])
    assert "the importance-sampled fit diverged (largest |weight|" in line
    assert "use --partition laplace, a smaller --proposal-scale, or bound the weights with " \
        "--l2" in line
    assert not (tmp_path / "o").exists()
    # the Gaussian prior bounds the weights, as the message says
    assert cli.main([*fit, "--l2", "10", "--proposal-scale", "0.5", "--out",
                     str(tmp_path / "o")]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["partition"] == "importance" and summary["estimator"] == "relent"
    assert summary["seed"] == 1 and summary["num_samples"] == 1000 and summary["l2"] == 10
    assert summary["scale"] == 0.5
    assert 0 < max(summary["weights"][0]) < 1e3
    ess = np.array(summary["ess"])  # effective sample size per scene, in [1, 1000]
    assert ess.shape == (2,) and np.all((ess >= 1) & (ess <= 1000))
    assert np.all(np.isfinite(summary["per_demo_log_likelihood"]))


def test_a_laplace_fit_that_runs_off_to_infinity_is_refused_not_written(tmp_path, one_line_error):
    # Zero controls with effort the only feature: the likelihood rises forever with the effort
    # weight, whose gradient shrinks like 1 / w, so L-BFGS's gradient tolerance reported the
    # weight 5e5 (still doubling every few steps) as converged.
    model = TrajectoryModel(features=("effort",), dynamics="double_integrator")
    zeros = np.zeros
    scenes = Scene(zeros((2, 4)), zeros((2, 2)), zeros((2, 1, 4, 2)), zeros((2, 1)))
    save_trajectories(tmp_path / "still.npz", model, scenes, zeros((2, 3, 2)))
    line = one_line_error(["fit", "--trajectories", str(tmp_path / "still.npz"),
                                   "--method", "trajectory", "--out", str(tmp_path / "o")])
    assert "the fit diverged (largest |weight|" in line and "still growing" in line
    assert not (tmp_path / "o").exists()


def test_both_partitions_refuse_features_whose_maxent_distribution_is_improper(
        generated, tmp_path, one_line_error):
    # No feature penalises the heading control: no weights give a finite Laplace likelihood,
    # and the importance sampler's finite estimate used to be fitted and written regardless.
    with np.load(generated) as f:
        arrays = {k: f[k] for k in f.files if k != "true_weights"}
    arrays["feature_names"] = np.array(["goal", "effort_velocity"])
    np.savez(tmp_path / "improper.npz", **arrays)
    for partition in (["--partition", "laplace"],
                      ["--partition", "importance", "--proposal-scale", "0.3"]):
        line = one_line_error(["fit", "--trajectories", str(tmp_path / "improper.npz"),
                                       "--method", "trajectory", *partition, "--out",
                                       str(tmp_path / "o")])
        assert "the MaxEnt distribution is improper" in line
    assert not (tmp_path / "o").exists()
