"""`bcirl demo`: the main job on the embedded data (colour gridworld, MaxEnt vs margin)."""

from __future__ import annotations

import os
from importlib import resources

import numpy as np

from bcirl.inference.margin import fit_margin
from bcirl.inference.maxent import fit_maxent
from bcirl.models import expected_return, load_demos, load_mdp, value_iteration
from bcirl.models.jsonio import read_json
from bcirl.outputs import check_output, staged_output


def _data_path(name: str) -> str:
    return str(resources.files("bcirl.data") / name)


def run_demo(out: str) -> int:
    """Fit MaxEnt and margin IRL to the embedded colour-gridworld demonstrations.

    Writes `out/maxent/summary.json`, `out/margin/summary.json` (atomically, see
    `bcirl.outputs`) and prints a comparison with the true weights: weights (normalised),
    reward correlation and expected value difference.

    Raises:
        InputError: `out` cannot take the outputs (checked before fitting), or a fit diverged.
    """
    check_output(out, "demo")
    mdp, features = load_mdp(_data_path("colour_gridworld_mdp.npz"))
    demos, _ = load_demos(_data_path("colour_gridworld_demos.npz"))
    truth = read_json(_data_path("colour_gridworld.json"))
    w_true = np.array([truth["true_weights"][n] for n in features.names])
    r_true = np.asarray(features.reward(w_true))
    best = float(expected_return(mdp, r_true, value_iteration(mdp, r_true).policy))
    print(f"colour gridworld {truth['shape'][0]}x{truth['shape'][1]}, {demos.num_demos} "
          f"demonstrations; true weights "
          f"{dict(zip(features.names, w_true.tolist(), strict=True))}")
    print(f"{'method':8s} {'weights (unit norm)':28s} {'corr':>6s} {'EVD':>8s} {'loglik':>10s} "
          f"{'time':>7s}")
    results = {name: fit(mdp, features, demos)
               for name, fit in (("maxent", fit_maxent), ("margin", fit_margin))}
    with staged_output(out, "demo") as folder:
        for name, result in results.items():
            result.save(os.path.join(folder, name))  # refuses non-finite weights
    for name, result in results.items():
        w = result.weights[0]
        r = np.asarray(features.reward(w))
        corr = float(np.corrcoef(r.ravel(), r_true.ravel())[0, 1])
        evd = best - float(expected_return(mdp, r_true, value_iteration(mdp, r).policy))
        unit = ", ".join(f"{x:+.3f}" for x in w / np.linalg.norm(w))
        print(f"{name:8s} {unit:28s} {corr:6.3f} {evd:8.4f} {result.log_likelihood:10.2f} "
              f"{result.runtime_s:6.2f}s")
    print(f"summaries written under {out}/")
    return 0
