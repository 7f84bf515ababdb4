"""Benchmark: trajectory MaxEnt IRL on crossing scenes (50 steps of 0.1 s, unicycle ego).

Measured in this one process:

1. Fit time against the number of scenes N (3 agents) and the number of agents (N = 16):
   `fit_trajectory_maxent` called first (compiles) and then on other data of the same shapes
   (compiles nothing), each split into compilation (`bcirl.profiling.CompileCounter`) and the
   rest (the second call is the fastest of 3, the objective rate the fastest of 5 batches:
   the machine is shared); the log-log slope of the second-call time against N says whether
   it is linear.
2. Gradient evaluations per second of the fit's objective (the Laplace NLL and its gradient,
   jitted) for each N, and the run time (compiled) of the one-off expansion (features,
   Jacobian, Hessians) per scene.
3. The feature-set study (`inference.trajectory_study`) on 16 scenes (seed 0): the table and
   a convergence plot (NLL and weight histories of the fits that converge).

Data seeds (fixed): scenes and demonstrations `jax.random.key(0)` (first calls) and
`key(1)` (second calls); the study `key(0)`.

    python benchmarks/bench_trajectory.py           # full sizes
    python benchmarks/bench_trajectory.py --quick   # tiny sizes (smoke test)

Writes `benchmarks/results/trajectory.json` (or `--out`), `trajectory_study.png` beside it,
and prints tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from bcirl.inference.trajectory_maxent import (
    fit_trajectory_maxent,
    make_trajectory_problem,
    trajectory_objective,
)
from bcirl.inference.trajectory_study import STUDY_SUBSETS, feature_set_study, study_table
from bcirl.profiling import CompileCounter
from bcirl.tasks.crossing import crossing_task

RESULTS = Path(__file__).resolve().parent / "results"
SECOND_REPEATS = 3


def _measure(fn) -> dict:
    with CompileCounter() as counter:
        start = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - start
    return {"wall_s": wall, "compile_s": counter.seconds, "compiles": counter.compiles,
            "out": out}


def _slice(task, n):
    return (jax.tree.map(lambda x: np.asarray(x)[:n], task.scenes),
            np.asarray(task.controls)[:n])


def _fit_row(task_a, task_b, n, agents) -> dict:
    scenes_a, controls_a = _slice(task_a, n)
    scenes_b, controls_b = _slice(task_b, n)
    first = _measure(lambda: fit_trajectory_maxent(task_a.model, scenes_a, controls_a))
    # The machine is shared: the second call is the fastest of `SECOND_REPEATS`.
    seconds = [_measure(lambda: fit_trajectory_maxent(task_b.model, scenes_b, controls_b))
               for _ in range(SECOND_REPEATS)]
    second = min(seconds, key=lambda m: m["wall_s"])
    second["all_wall_s"] = [m["wall_s"] for m in seconds]
    second["compiles"] = max(m["compiles"] for m in seconds)
    fit = second.pop("out")
    for m in seconds:
        m.pop("out", None)
    first.pop("out")
    w, truth = fit.weights[0], np.asarray(task_b.weights)
    return {"scenes": n, "agents": agents, "first": first, "second": second,
            "iterations": fit.extras["iterations"], "converged": bool(fit.converged),
            "cosine": float(w @ truth / np.linalg.norm(w) / np.linalg.norm(truth)),
            "weights": w.tolist()}


def _gradient_rate(task, n, repeats) -> dict:
    scenes, controls = _slice(task, n)
    # Compiled already by the fits of the same shapes: this is the expansion's run time.
    again = _measure(lambda: jax.block_until_ready(
        make_trajectory_problem(task.model, scenes, controls)))
    problem = again.pop("out")
    value_and_grad = jax.jit(jax.value_and_grad(trajectory_objective))
    w = task.weights
    jax.block_until_ready(value_and_grad(w, problem))
    batches = []
    for _ in range(5):  # the fastest of 5 batches (the machine is shared)
        start = time.perf_counter()
        for _ in range(repeats):
            out = value_and_grad(w, problem)
        jax.block_until_ready(out)
        batches.append((time.perf_counter() - start) / repeats)
    per_call = min(batches)
    return {"scenes": n, "gradients_per_s": 1.0 / per_call,
            "scene_gradients_per_s": n / per_call,
            "expansion_s": again["wall_s"],
            "expansion_per_scene_ms": 1e3 * again["wall_s"] / n}


def _plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fitted = [r for r in rows if np.all(np.isfinite(r.history)) and len(r.history)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for row in fitted:
        axes[0].plot(row.history, label=row.name)
    axes[0].set(xlabel="L-BFGS iteration", ylabel="mean NLL per scene",
                title="Convergence (improper subsets absent)")
    axes[0].legend()
    full = next((r for r in fitted if r.name == "all"), None)
    if full is not None:
        for k, name in enumerate(full.features):
            axes[1].plot(full.weight_history[:, k], label=name)
        axes[1].set(xlabel="L-BFGS iteration", ylabel="weight", title="Weights, all features")
        axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--out", default=str(RESULTS / "trajectory.json"))
    args = parser.parse_args(argv)
    quick = args.quick
    horizon = 10 if quick else 50
    sizes = [4, 8] if quick else [8, 16, 32, 64]
    agent_counts = [2, 3] if quick else [2, 3, 4]
    agent_n = 4 if quick else 16
    repeats = 5 if quick else 20

    key_a, key_b = jax.random.key(0), jax.random.key(1)
    by_scenes, by_agents, rates = [], [], []
    big_a = crossing_task(key_a, max(sizes), num_agents=3, horizon=horizon)
    big_b = crossing_task(key_b, max(sizes), num_agents=3, horizon=horizon)
    for n in sizes:
        by_scenes.append(_fit_row(big_a, big_b, n, 3))
        rates.append(_gradient_rate(big_b, n, repeats))
    for agents in agent_counts:
        task_a = crossing_task(key_a, agent_n, num_agents=agents, horizon=horizon)
        task_b = crossing_task(key_b, agent_n, num_agents=agents, horizon=horizon)
        by_agents.append(_fit_row(task_a, task_b, agent_n, agents))
    second = np.array([r["second"]["wall_s"] for r in by_scenes])
    per_iteration = second / np.array([max(r["iterations"], 1) for r in by_scenes])
    slope = float(np.polyfit(np.log(sizes), np.log(second), 1)[0])
    slope_iter = float(np.polyfit(np.log(sizes), np.log(per_iteration), 1)[0])

    study_task = crossing_task(key_a, agent_n, num_agents=3, horizon=horizon)
    # Quick: one subset that fits and one that is improper (both branches of the table and
    # the plot); the study's five subsets are tested in tests/test_trajectory_study.py.
    subsets = ({name: STUDY_SUBSETS[name] for name in ("all", "no_control")} if quick
               else None)
    rows = feature_set_study(study_task.scenes, study_task.controls, subsets=subsets)
    table = study_table(rows)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_path = out.with_name(out.stem + "_study.png")
    _plot(rows, plot_path)

    result = {
        "quick": quick, "horizon": horizon, "dt": 0.1,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "jax": jax.__version__, "device": str(jax.devices()[0])},
        "seeds": {"first_calls": 0, "second_calls": 1, "study": 0},
        "by_scenes": by_scenes, "by_agents": by_agents, "gradient_rate": rates,
        "loglog_slope_second_call_vs_scenes": slope,
        "loglog_slope_time_per_iteration_vs_scenes": slope_iter,
        "study": [{"name": r.name, "features": list(r.features), "weights": r.weights.tolist(),
                   "final_nll": r.final_nll if np.isfinite(r.final_nll) else None,
                   "converged": bool(r.converged), "status": r.status, "iterations": r.iterations,
                   "runtime_s": r.runtime_s} for r in rows],
        "study_table": table, "study_plot": plot_path.name,
    }
    out.write_text(json.dumps(result, indent=1))

    print("fit time against scenes (3 agents)")
    print(" N   first s  (compile)  second s  (compile)  iters  s/iter  cosine")
    for r in by_scenes + [None] + by_agents:
        if r is None:
            print(f"fit time against agents (N = {agent_n})")
            continue
        f, s = r["first"], r["second"]
        print(f"{r['scenes']:3d}/{r['agents']}  {f['wall_s']:7.2f}  ({f['compile_s']:5.2f})  "
              f"{s['wall_s']:8.2f}  ({s['compile_s']:5.2f})  {r['iterations']:5d}  "
              f"{s['wall_s'] / max(r['iterations'], 1):6.3f}  {r['cosine']:.4f}")
    print(f"log-log slope of the second call against N: {slope:.2f} "
          f"(per iteration: {slope_iter:.2f})")
    for r in rates:
        print(f"N={r['scenes']:3d}: {r['gradients_per_s']:8.1f} objective+gradient evals/s "
              f"({r['scene_gradients_per_s']:.0f} scene-gradients/s); expansion "
              f"{r['expansion_per_scene_ms']:.1f} ms/scene")
    print(table)
    return result


if __name__ == "__main__":
    main()
