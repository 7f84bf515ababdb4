"""The `bcirl` command line as a user runs it: subprocesses on npz files."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from bcirl.models import save_demos
from bcirl.tasks import colour_gridworld

BCIRL = os.path.join(os.path.dirname(sys.executable), "bcirl")


def run(*args, cwd=None):
    return subprocess.run([BCIRL, *args], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """An MDP in the dense `transitions` + `(S, D)` features form, and demos with labels."""
    d = tmp_path_factory.mktemp("cli")
    task = colour_gridworld(6, 6, regions={"red": (0, 4, 2, 6), "yellow": (2, 0, 4, 3)})
    np.savez(d / "mdp.npz", transitions=np.asarray(task.mdp.to_dense()),
             features=np.asarray(task.features.values[:, 0, :]),
             feature_names=np.array(task.features.names), horizon=np.array(task.mdp.horizon))
    demos = task.demonstrations(jax.random.key(0), 60)
    save_demos(d / "demos.npz", demos, labels=np.zeros(60, int))
    return d


@pytest.mark.parametrize("method", ["maxent", "margin"])
def test_fit_writes_contract_summary(files, tmp_path, method):
    out = tmp_path / method
    proc = run("fit", "--mdp", str(files / "mdp.npz"), "--demos", str(files / "demos.npz"),
               "--method", method, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == method and summary["num_clusters"] == 1
    assert summary["feature_names"] == ["red", "yellow"]
    assert np.array(summary["weights"]).shape == (1, 2)
    assert np.array(summary["responsibilities"]).shape == (60, 1)
    assert len(summary["per_demo_log_likelihood"]) == 60 and summary["assignments"] == [0] * 60
    assert np.isclose(summary["log_likelihood"], sum(summary["per_demo_log_likelihood"]),
                      rtol=1e-5)
    w = np.array(summary["weights"][0])
    assert w[0] > 0 > w[1]  # red attracts, yellow repels

    pred_out = tmp_path / f"{method}-pred"
    proc = run("predict", "--fit", str(out), "--demos", str(files / "demos.npz"),
               "--out", str(pred_out))
    assert proc.returncode == 0, proc.stderr
    pred = json.loads((pred_out / "prediction.json").read_text())
    np.testing.assert_allclose(pred["log_likelihood"], summary["per_demo_log_likelihood"],
                               rtol=1e-4)


def test_gridworld_demo_runs_on_embedded_data(tmp_path):
    proc = run("demo", "--task", "gridworld", "--out", str(tmp_path / "demo"))
    assert proc.returncode == 0, proc.stderr
    assert "maxent" in proc.stdout and "margin" in proc.stdout
    summary = json.loads((tmp_path / "demo" / "maxent" / "summary.json").read_text())
    w = np.array(summary["weights"][0])
    assert np.dot(w / np.linalg.norm(w), np.array([5.0, -1.0]) / np.hypot(5, 1)) > 0.99


@pytest.mark.parametrize(
    "args, message",
    [
        (["fit", "--mdp", "missing.npz", "--demos", "d.npz", "--method", "maxent", "--out", "o"],
         "MDP file not found"),
        (["fit", "--mdp", "{mdp}", "--demos", "{bad_demos}", "--method", "maxent", "--out", "o"],
         "state index 99"),
        (["fit", "--mdp", "{mdp}", "--demos", "{demos}", "--method", "maxent",
          "--max-clusters", "0", "--out", "o"], "max-clusters"),
        (["fit", "--mdp", "{mdp}", "--demos", "{demos}", "--method", "maxent", "--alpha", "0",
          "--out", "o"], "alpha"),
        (["fit", "--mdp", "{demos}", "--demos", "{demos}", "--method", "maxent", "--out", "o"],
         "lacks the array"),
        (["predict", "--fit", "nowhere", "--demos", "{demos}", "--out", "o"], "no fit found"),
    ],
)
def test_user_errors_exit_2_with_one_line(files, tmp_path, args, message):
    np.savez(tmp_path / "bad.npz", states=np.array([[0, 99]]), actions=np.array([[0, 0]]),
             lengths=np.array([2]))
    paths = {"mdp": files / "mdp.npz", "demos": files / "demos.npz",
             "bad_demos": tmp_path / "bad.npz"}
    proc = run(*[a.format(**paths) for a in args], cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_unknown_method_is_a_usage_error(files, tmp_path):
    proc = run("fit", "--mdp", str(files / "mdp.npz"), "--demos", str(files / "demos.npz"),
               "--method", "telepathy", "--out", str(tmp_path))
    assert proc.returncode == 2 and "invalid choice" in proc.stderr
