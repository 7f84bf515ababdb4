"""`bcirl fit --method em` as a user runs it: a subprocess on small npz files."""

import json
import os
import subprocess
import sys

import jax
import numpy as np

from bcirl.inference import adjusted_rand_index
from bcirl.models import save_demos, save_mdp
from bcirl.tasks import block_gridworld

BCIRL = os.path.join(os.path.dirname(sys.executable), "bcirl")


def test_fit_em_writes_the_clusters(tmp_path):
    # Two clearly different behaviours on a 4x4 block world (12 demonstrations each).
    task = block_gridworld(jax.random.key(0), 2, size=4, block=2, reward_scale=3.0,
                           horizon=10)
    demos, labels = task.labelled_demonstrations(jax.random.key(7), 12)
    save_mdp(tmp_path / "mdp.npz", task.mdp, task.features)
    save_demos(tmp_path / "demos.npz", demos, labels=labels)
    out = tmp_path / "fit"
    proc = subprocess.run([BCIRL, "fit", "--mdp", str(tmp_path / "mdp.npz"), "--demos",
                           str(tmp_path / "demos.npz"), "--method", "em", "--max-clusters",
                           "6", "--alpha", "1.0", "--restarts", "2", "--max-iterations", "40",
                           "--refine-rounds", "1", "--out", str(out)],
                          capture_output=True, text=True,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    k = summary["num_clusters"]
    assert summary["method"] == "em" and k == 2
    assert np.asarray(summary["weights"]).shape == (k, task.features.num_features)
    assert np.asarray(summary["responsibilities"]).shape == (24, k)
    assert np.isclose(sum(summary["mixing"]), 1.0)
    assert len(summary["per_demo_log_likelihood"]) == 24
    assert adjusted_rand_index(labels, summary["assignments"]) >= 0.9
    # One round of refinement ran (at most one step) and says whether it replaced EM's answer.
    assert len(summary["refinement"]["steps"]) <= 1
    assert summary["score"] >= summary["refinement"]["em_score"]

    bad = subprocess.run([BCIRL, "fit", "--mdp", str(tmp_path / "mdp.npz"), "--demos",
                          str(tmp_path / "demos.npz"), "--method", "em", "--alpha", "0",
                          "--out", str(tmp_path / "bad")], capture_output=True, text=True)
    assert bad.returncode == 2 and "alpha" in bad.stderr and "Traceback" not in bad.stderr
