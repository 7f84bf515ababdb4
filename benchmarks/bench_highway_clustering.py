"""Benchmark: DP-mixture EM on the 3072-state Choi & Kim (2012) highway (issue 10, item 2).

Data: `choi_kim_task` (3 lanes, 2 speeds, 8 cells per lane, S = 3072, A = 5, D = 6), the
fast, safe and demolition drivers (the source's weights times `reward_scale` 10), horizon 40,
20 demonstrations per driver (N = 60), truncation K = 10. EM is `fit_em` with its defaults
and `prior_scale` 10 (the weights' scale). Seeds 0, 1 and 2 were fixed before the first run:
seed s draws the demonstrations from `key(1000 + s)` and fits with `key(s)`; the second call
fits with `key(100 + s)` (compiled code cached, so it is the warm time).

Per seed: clusters found, ARI against the drivers, the oracle ARI (each demonstration
classified by the true weights: `cluster_log_likelihoods` + argmax), first-call and
second-call wall time. Target (issue 10): 3 clusters and ARI >= 0.9 on every seed.

    python benchmarks/bench_highway_clustering.py            # seeds 0, 1, 2
    python benchmarks/bench_highway_clustering.py --quick    # tiny run (smoke test)

Writes `benchmarks/results/highway_clustering.json` (or `--out`) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.inference import adjusted_rand_index, fit_em
from bcirl.models.mixture import cluster_log_likelihoods
from bcirl.tasks import choi_kim_task

SEEDS = (0, 1, 2)          # chosen before the first run
SCALE = 10.0
TARGET_ARI = 0.9


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def run_seed(task, seed: int, *, per_driver: int, truncation: int, em_kw: dict) -> dict:
    demos, labels = task.labelled_demonstrations(jax.random.key(1000 + seed), per_driver)
    true_ll = cluster_log_likelihoods(task.mdp, task.features, demos,
                                      jnp.asarray(task.true_weights))
    oracle = adjusted_rand_index(labels, np.argmax(np.asarray(true_ll), axis=1))
    args = (task.mdp, task.features, demos)
    kw = dict(max_clusters=truncation, prior_scale=SCALE, **em_kw)
    result, first = _timed(fit_em, jax.random.key(seed), *args, **kw)
    second_result, second = _timed(fit_em, jax.random.key(100 + seed), *args, **kw)
    sizes = np.bincount(np.asarray(result.assignments), minlength=1)
    return {"seed": seed, "demos": demos.num_demos, "oracle_ari": oracle,
            "num_clusters": result.num_clusters,
            "ari": adjusted_rand_index(labels, result.assignments),
            "cluster_sizes": sorted((int(n) for n in sizes if n), reverse=True),
            "log_likelihood": result.log_likelihood,
            "first_call_s": first, "second_call_s": second,
            "second_call_num_clusters": second_result.num_clusters,
            "second_call_ari": adjusted_rand_index(labels, second_result.assignments)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny run (smoke test)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"
                                                / "highway_clustering.json"))
    args = parser.parse_args(argv)
    if args.quick:
        # Every code path with the cheapest EM program (parametric, 2 iterations): compiling
        # an EM program for S = 3072 still costs about 10 s, the runs well under 1 s.
        spec = dict(horizon=5, per_driver=2, truncation=3, seeds=(0,),
                    em_kw=dict(nonparametric=False, restarts=1, max_iterations=2,
                               min_iterations=2, settle_iterations=1, check_every=1))
    else:
        # The large-world budget of bench_clustering.py (one restart, 30 iterations, a merge
        # test every 5): with fit_em's defaults (4 restarts, merges every iteration) the
        # first seed had not finished after 10 minutes on this 2-core CPU. No refinement:
        # at this size its rounds cost more than EM (on the demo's highway data, 87 s after
        # EM's 40 s).
        spec = dict(horizon=40, per_driver=20, truncation=10, seeds=SEEDS,
                    em_kw=dict(restarts=1, max_iterations=30, min_iterations=30,
                               merge_every=5, refine_rounds=0))
    task = choi_kim_task(horizon=spec["horizon"], reward_scale=SCALE)
    rows = []
    print(f"{'seed':>4} {'N':>4} {'oracle':>6} {'K':>3} {'ARI':>5} {'first s':>8} "
          f"{'second s':>8}  sizes", flush=True)
    for seed in spec["seeds"]:
        row = run_seed(task, seed, per_driver=spec["per_driver"],
                       truncation=spec["truncation"], em_kw=spec["em_kw"])
        rows.append(row)
        print(f"{seed:>4} {row['demos']:>4} {row['oracle_ari']:>6.2f} {row['num_clusters']:>3}"
              f" {row['ari']:>5.2f} {row['first_call_s']:>8.1f} {row['second_call_s']:>8.1f}"
              f"  {row['cluster_sizes']}", flush=True)
    out = {"quick": args.quick, "states": task.mdp.num_states,
           "actions": task.mdp.num_actions, "features": task.features.num_features,
           "horizon": spec["horizon"], "per_driver": spec["per_driver"],
           "truncation": spec["truncation"], "prior_scale": SCALE,
           "reward_scale": SCALE, "em_settings": spec["em_kw"], "rows": rows,
           "command": " ".join(["python", "benchmarks/bench_highway_clustering.py",
                                *(argv or [])]),
           "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                       "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}}
    if not args.quick:
        out["target"] = f"3 clusters and ARI >= {TARGET_ARI} on every seed"
        out["target_met"] = all(r["num_clusters"] == 3 and r["ari"] >= TARGET_ARI
                                for r in rows)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
