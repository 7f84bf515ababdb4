"""Benchmark: the greedy refinement after EM on a large world, where EM stops short.

The second large world of `bench_clustering.py` (S = 1024: 32x32 grid with 4x4 blocks, D = 64,
four behaviours of 20 demonstrations, horizon 40, truncation 10; data seed 0): EM with that
benchmark's budget (one restart, 30 iterations, a merge test every 5, no refinement, key 0),
then `refine_partition` from EM's assignments with the fit's hyperparameters, up to
`--rounds` rounds, in three variants: screened moves (`shortlist=8`), screened moves with
merges (`merge=True`) and, with `--exhaustive`, every candidate scored in full. The true
partition's evidence (`partition_evidence`) says how far each stops from it. One run, one
seed: it shows what each search reaches here, not how often.

    python benchmarks/refine_large.py                # S = 1024
    python benchmarks/refine_large.py --quick        # the small EM problem (smoke test)

Writes `benchmarks/results/refine_large.json` (or `--out`) and prints a line per search.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from bcirl.inference import adjusted_rand_index, fit_em, partition_evidence, refine_partition

sys.path.insert(0, str(Path(__file__).parent))
from bench_clustering import SCALE, oracle_ari, problem  # noqa: E402


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the small EM problem")
    parser.add_argument("--rounds", type=int, default=10, help="refinement rounds at most")
    parser.add_argument("--exhaustive", action="store_true",
                        help="also the exhaustive search (every candidate scored in full)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"
                                                / "refine_large.json"))
    args = parser.parse_args(argv)
    if args.quick:  # tests/conftest.py SMALL_EM's shapes (its compiled programs)
        task, demos, labels = problem(4, 2, 4, 8, experts=3)
        em_kw = dict(max_clusters=4, restarts=2, max_iterations=10, min_iterations=10,
                     settle_iterations=5)
    else:
        task, demos, labels = problem(32, 4, 20, 40, experts=4)
        em_kw = dict(max_clusters=10, restarts=1, max_iterations=30, min_iterations=30,
                     merge_every=5)
    labels = np.asarray(labels)
    kw = dict(alpha=1.0, prior_scale=SCALE, max_clusters=em_kw["max_clusters"])
    oracle = oracle_ari(task, demos, labels)
    start = time.perf_counter()
    fit = fit_em(jax.random.key(0), task.mdp, task.features, demos, alpha=1.0,
                 prior_scale=SCALE, refine_rounds=0, **em_kw)
    em = {"seconds": time.perf_counter() - start, "num_clusters": fit.num_clusters,
          "ari": adjusted_rand_index(labels, fit.assignments), "score": fit.extras["score"]}
    truth = partition_evidence(task.mdp, task.features, demos, labels, **kw)
    out = {"quick": args.quick, "states": task.mdp.num_states,
           "features": task.features.num_features, "demos": demos.num_demos,
           "oracle_ari": oracle, "true_evidence": truth.score, "em": em, "searches": {},
           "rounds": args.rounds,
           "command": " ".join(["python", "benchmarks/refine_large.py",
                                *(sys.argv[1:] if argv is None else argv)])}
    print(f"S={task.mdp.num_states}: oracle ARI {oracle:.3f}, true partition's evidence "
          f"{truth.score:.2f}; EM {em['seconds']:.1f}s, {em['num_clusters']} clusters, ARI "
          f"{em['ari']:.3f}, score {em['score']:.2f}", flush=True)
    searches = {"screened": dict(shortlist=8), "screened_merges": dict(shortlist=8, merge=True)}
    if args.exhaustive:
        searches["exhaustive"] = {}
    for name, search in searches.items():
        start = time.perf_counter()
        found = refine_partition(task.mdp, task.features, demos, fit.assignments,
                                 rounds=args.rounds, **search, **kw)
        row = {"seconds": time.perf_counter() - start,
               "num_clusters": int(found.assignments.max()) + 1,
               "ari": adjusted_rand_index(labels, found.assignments),
               "start_score": found.start_score, "score": found.score, "steps": found.steps,
               "true_minus_score": float(truth.score) - found.score}
        out["searches"][name] = row
        print(f"  {name}: {row['seconds']:.1f}s, {len(found.steps)} steps, "
              f"{row['num_clusters']} clusters, ARI {row['ari']:.3f}, score {found.score:.2f} "
              f"({row['true_minus_score']:+.2f} to the truth)", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
