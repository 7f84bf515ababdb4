"""`bcirl demo`: the main job on the embedded data.

`--task highway` (default): behaviour clustering of highway-env drivers. Single-reward MaxEnt
and the Dirichlet-process mixture (EM) are fitted to the embedded demonstrations of
aggressive, evasive and "neither" drivers; a table of the clusters (size, the true
behaviours in each, weights per feature) and both models' log-likelihoods is printed and a
report folder written. `--task gridworld`: MaxEnt vs margin IRL on the colour gridworld.
"""

from __future__ import annotations

import os
from importlib import resources

import jax
import numpy as np

from bcirl.inference.em import fit_em
from bcirl.inference.margin import fit_margin
from bcirl.inference.maxent import fit_maxent
from bcirl.inference.metrics import adjusted_rand_index
from bcirl.models import (
    InputError,
    expected_return,
    load_demos,
    load_label_names,
    load_mdp,
    value_iteration,
)
from bcirl.models.jsonio import read_json, write_json
from bcirl.outputs import check_output, staged_output

__all__ = ["HIGHWAY_EM", "TASKS", "run_demo", "highway_demo", "gridworld_demo",
           "membership_table"]

#: the demo's EM budget: 2 restarts of 40 iterations with merges every 5 (the large-world
#: budget), weights' prior sd 5 (collision weights are large), no refinement (on the embedded
#: data its three rounds took 87 s after EM's 40 s, for one move worth 0.29 nats and the same
#: ARI). DP concentration 0.1: of {1, 0.1}, the one with the higher mean aggressive-vs-evasive
#: ARI on development seeds 0-3 (0.919 against 0.828; at 1 the evasive drivers split by
#: whether they had to wait for the right lane). Lapse 0 (the Boltzmann likelihood): of
#: {0, 0.02, 0.05, 0.1}, 0.02 had the highest mean on development seeds 0-3 (0.941 against
#: 0.919 at 0; 0.934, 0.940) but splits the embedded data's evasive drivers (ARI 0.765, by how
#: long they waited in the middle lane), so the demo keeps 0 and `bench_highway_env.py
#: --lapses 0 0.02` compares both on fresh seeds. See README, "The main job".
HIGHWAY_EM = dict(max_clusters=6, alpha=0.1, prior_scale=5.0, restarts=2, max_iterations=40,
                  min_iterations=30, merge_every=5, refine_rounds=0, lapse=0.0)


def membership_table(labels, assignments, num_labels: int, num_clusters: int) -> np.ndarray:
    """`(L, K)` counts of demonstrations of each true label assigned to each cluster (every
    label and cluster keeps its own row and column, occupied or not)."""
    table = np.zeros((num_labels, num_clusters), int)
    np.add.at(table, (np.asarray(labels), np.asarray(assignments)), 1)
    return table


def _data_path(name: str) -> str:
    return str(resources.files("bcirl.data") / name)


def highway_demo(out: str, seed: int = 0) -> int:
    """Cluster the embedded highway-env drivers (MaxEnt vs DP-mixture EM) and write a report.

    Args:
        out: the report folder (new, empty, or a previous `bcirl demo` output).
        seed: the EM fit's PRNG seed.

    Writes under `out`: `maxent/summary.json`, `em/summary.json`, `report.json` (the table
    below as data), `weights.png`, `assignments.png` + `assignments.csv` (the `(N, K)`
    responsibilities with the true labels), `trajectories.png` (a few per cluster),
    `likelihood.png` (log-likelihood per iteration of both fits).

    Raises:
        InputError: `out` cannot take the outputs (checked before fitting), or a fit diverged.
    """
    check_output(out, "demo")
    mdp, features = load_mdp(_data_path("highway/mdp.npz"))
    demos, labels = load_demos(_data_path("highway/demos.npz"))
    names = load_label_names(_data_path("highway/demos.npz"))
    with np.load(_data_path("highway/tracks.npz")) as archive:
        tracks = {name: archive[name] for name in ("x", "y", "points")}
    made = read_json(_data_path("highway/report.json"))
    counts = np.bincount(labels, minlength=len(names))
    print(f"highway-env: {demos.num_demos} demonstrations of {demos.max_length} s "
          f"({', '.join(f'{c} {n}' for c, n in zip(counts, names, strict=True))}; seed "
          f"{made['seed']}); abstraction: {mdp.num_states} states, {mdp.num_actions} "
          f"meta-actions, features {', '.join(features.names)}")
    print("fitting single-reward MaxEnt ...", flush=True)
    maxent = fit_maxent(mdp, features, demos, lapse=HIGHWAY_EM["lapse"])
    print("fitting the Dirichlet-process mixture by EM ...", flush=True)
    em = fit_em(jax.random.key(seed), mdp, features, demos, **HIGHWAY_EM)
    table = membership_table(labels, em.assignments, len(names), em.num_clusters)
    two = np.isin(labels, [names.index("aggressive"), names.index("evasive")])
    report = {
        "log_likelihood": {"maxent": maxent.log_likelihood, "em": em.log_likelihood},
        "runtime_s": {"maxent": round(maxent.runtime_s, 2), "em": round(em.runtime_s, 2)},
        "ari": adjusted_rand_index(labels, em.assignments),
        "ari_aggressive_evasive": adjusted_rand_index(labels[two], em.assignments[two]),
        "clusters": [
            {"size": float(em.responsibilities[:, k].sum()),
             "members": {n: int(table[i, k]) for i, n in enumerate(names)},
             "weights": dict(zip(features.names, em.weights[k].tolist(), strict=True))}
            for k in range(em.num_clusters)],
        "maxent_weights": dict(zip(features.names, maxent.weights[0].tolist(), strict=True)),
        "em_settings": HIGHWAY_EM, "seed": seed, "data": made,
    }
    _print_table(report, names, features.names)
    with staged_output(out, "demo") as folder:
        maxent.save(os.path.join(folder, "maxent"))  # refuses non-finite weights
        em.save(os.path.join(folder, "em"))
        write_json(os.path.join(folder, "report.json"), report)
        _write_figures(folder, maxent, em, labels, names, features.names, tracks)
    print(f"report written under {out}/ (summaries, report.json, weights.png, "
          f"assignments.png/.csv, trajectories.png, likelihood.png)")
    return 0


def _print_table(report: dict, label_names, feature_names) -> None:
    ll = report["log_likelihood"]
    print(f"\n{'model':22s} {'clusters':>8s} {'log-likelihood':>15s} {'time':>8s}")
    print(f"{'MaxEnt (one reward)':22s} {1:8d} {ll['maxent']:15.1f} "
          f"{report['runtime_s']['maxent']:7.1f}s")
    print(f"{'DP mixture (EM)':22s} {len(report['clusters']):8d} {ll['em']:15.1f} "
          f"{report['runtime_s']['em']:7.1f}s")
    head = " ".join(f"{n[:10]:>10s}" for n in label_names)
    width = max(11, *(len(n) for n in feature_names))  # whole feature names
    weights = " ".join(f"{n:>{width}s}" for n in feature_names)
    print(f"\n{'cluster':>7s} {'size':>6s} {head} | {weights}")
    for k, c in enumerate(report["clusters"]):
        members = " ".join(f"{c['members'][n]:10d}" for n in label_names)
        w = " ".join(f"{c['weights'][n]:{width}.2f}" for n in feature_names)
        print(f"{k:7d} {c['size']:6.1f} {members} | {w}")
    w = " ".join(f"{report['maxent_weights'][n]:{width}.2f}" for n in feature_names)
    print(f"{'MaxEnt':>7s} {'':6s} {'':{len(head)}s} | {w}")
    print(f"\nadjusted Rand index against the true behaviours: {report['ari']:.3f} (all), "
          f"{report['ari_aggressive_evasive']:.3f} (aggressive vs evasive)")


def _write_figures(folder, maxent, em, labels, label_names, feature_names, tracks) -> None:
    from bcirl import plots

    K = em.num_clusters
    table = membership_table(labels, em.assignments, len(label_names), K)
    cluster_names = [f"cluster {k}: {em.responsibilities[:, k].sum():.0f} demos, mostly "
                     f"{label_names[int(np.argmax(table[:, k]))]}" for k in range(K)]
    plots.plot_cluster_weights(np.vstack([em.weights, maxent.weights]), feature_names,
                               os.path.join(folder, "weights.png"),
                               labels=cluster_names + ["MaxEnt (one reward)"],
                               title="learned reward weights", apart=("collision",))
    plots.plot_assignments(em.responsibilities, labels, label_names,
                           os.path.join(folder, "assignments.png"),
                           title="responsibilities (rows: demonstrations by true behaviour)")
    header = "label," + ",".join(f"cluster_{k}" for k in range(K))
    rows = np.column_stack([labels, em.responsibilities])
    np.savetxt(os.path.join(folder, "assignments.csv"), rows, delimiter=",", header=header,
               comments="", fmt=["%d"] + ["%.6f"] * K)
    plots.plot_tracks(tracks["x"], tracks["y"], tracks["points"], em.assignments,
                      cluster_names, os.path.join(folder, "trajectories.png"),
                      title="a few demonstrations per cluster")
    plots.plot_history({"MaxEnt": maxent.history, "DP mixture (EM)": em.history},
                       os.path.join(folder, "likelihood.png"),
                       title="log-likelihood of the demonstrations")


def gridworld_demo(out: str) -> int:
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


#: `bcirl demo --task NAME`
TASKS = {"highway": highway_demo, "gridworld": gridworld_demo}


def run_demo(out: str, task: str = "highway") -> int:
    """Run the demo of `task` (`TASKS`), writing under `out`.

    Raises:
        InputError: an unknown task, or the task's own errors.
    """
    if task not in TASKS:
        raise InputError(f"unknown demo task {task!r}; expected one of {sorted(TASKS)}")
    return TASKS[task](out)
