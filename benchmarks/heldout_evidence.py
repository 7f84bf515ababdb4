"""Why EM misses the oracle on held-out block-world seeds: its objective, scored per partition.

A diagnosis of the misses of `heldout_clustering.py` (seeds 101, 103, 112, 115, 121 and 125:
every seed of the three held-out sets on which EM ended more than 0.05 below the oracle ARI),
not an evaluation: these seeds have been looked at. Data and fit as there (8x8 block world, 3
experts, 20 demonstrations each, horizon 60, `fit_em` with its defaults but
`refine_rounds=0`, key = seed). Each partition is scored by `partition_evidence`, the Laplace
log evidence EM maximises:

- EM's partition (its assignments) and the true one (the experts);
- the best partition one *dissolve* away from EM's: every demonstration of one cluster goes
  to the other cluster that explains it best (log mixing + log-likelihood under the fit);
- the best one *move* away: the m members of cluster k that cluster j explains best relative
  to k (largest `ll_nj - ll_nk`) go to j, over every k, j and m;
- greedily on: from the best of those, the best dissolve or move again, while the evidence
  rises (`refine_partition`, at most `ROUNDS` rounds; the rankings use the rewards of the
  clustering `partition_evidence` scored).

Each score is of the clustering one polish (an E-step and refits) reaches from the given
partition, which can move demonstrations; every ARI reported is of that scored clustering.

Verdicts: "search" when the greedy search reaches a clustering within 0.05 of the oracle ARI
(EM stopped short of a partition its own objective prefers); "objective" when it does not and
the true partition scores no higher than what it reached (the objective prefers a miss, and
no search under it reaches the oracle); "unresolved" otherwise.

    python benchmarks/heldout_evidence.py            # the six misses
    python benchmarks/heldout_evidence.py 101 125    # chosen seeds
    python benchmarks/heldout_evidence.py --quick    # one small seed (smoke test)

Writes `benchmarks/results/heldout_evidence.json` (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from bcirl.inference import adjusted_rand_index, partition_evidence
from bcirl.inference.refine import refine_partition

sys.path.insert(0, str(Path(__file__).parent))  # the held-out data and fit: one recipe
from heldout_clustering import SCALE, TOLERANCE, seed_fit  # noqa: E402

#: every held-out seed (of 100-129) on which EM missed the oracle ARI by more than 0.05
MISSES = (101, 103, 112, 115, 121, 125)
ROUNDS = 3  # greedy rounds at most


def verdict(oracle_ari: float, reached_ari: float, true_evidence: float,
            reached_evidence: float) -> str:
    """"search" when the search reaches a clustering within `TOLERANCE` of the oracle (EM
    stopped short of it); otherwise "objective" when the truth scores no higher than what the
    search reached (the objective prefers a miss), else "unresolved" (the truth scores higher,
    and these moves do not reach it)."""
    if reached_ari >= oracle_ari - TOLERANCE:
        return "search"
    return "objective" if true_evidence <= reached_evidence else "unresolved"


def diagnose(seed: int, *, rounds: int = ROUNDS, **kw) -> dict:
    start = time.perf_counter()
    task, demos, labels, oracle, fit, _ = seed_fit(seed, **kw)
    ev_kw = dict(alpha=1.0, prior_scale=SCALE, max_clusters=kw.get("max_clusters", 10))

    assigned = np.unique(np.asarray(fit.assignments), return_inverse=True)[1]
    # Greedy local search under EM's objective: the best dissolve or move of the current
    # partition, while it raises the evidence; it scores EM's partition first (start_score).
    refined = refine_partition(task.mdp, task.features, demos, assigned, rounds=rounds,
                               **ev_kw)
    # The truth, scored (the polishing E-step can move demonstrations; the ARI reported is of
    # where they went).
    truth = partition_evidence(task.mdp, task.features, demos, labels, **ev_kw)
    true_evidence = truth.score
    row = {"seed": seed, "oracle_ari": oracle, "em_ari": adjusted_rand_index(labels, assigned),
           "num_clusters": fit.num_clusters, "em_score": fit.extras["score"],
           "em_partition_evidence": refined.start_score, "true_evidence": true_evidence,
           "true_scored_ari": adjusted_rand_index(labels, truth.assignments), "greedy": []}
    best, current = refined.score, refined.assignments
    for step in refined.steps:
        row["greedy"].append({"kind": step["kind"], "which": step["which"],
                              "evidence": step["score"], "num_clusters": step["num_clusters"],
                              "candidates": step["candidates"]})
    # (Each step's ARI is not kept by `refine_partition`; the final one is below.)
    row["best_reachable_evidence"] = best
    row["best_reachable_ari"] = adjusted_rand_index(labels, current)
    row["true_minus_best_reachable"] = float(true_evidence) - best
    row["verdict"] = verdict(oracle, row["best_reachable_ari"], float(true_evidence), best)
    row["seconds"] = time.perf_counter() - start
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="*", type=int, help=f"seeds (default {MISSES})")
    parser.add_argument("--quick", action="store_true", help="one small seed (smoke test)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"
                                             / "heldout_evidence.json"))
    args = parser.parse_args(argv)
    if args.quick:
        # The small EM problem of the other smoke tests (tests/conftest.py SmallEM).
        rows = [diagnose(100, size=4, horizon=8, per_expert=4, max_clusters=4,
                         max_iterations=10, min_iterations=10, settle_iterations=5)]
    else:
        rows = []
        for seed in args.seeds or MISSES:
            rows.append(diagnose(seed))
            r = rows[-1]
            steps = ", ".join(f"{g['kind']} {g['which']} -> {g['evidence']:.2f} "
                              f"(K = {g['num_clusters']})" for g in r["greedy"])
            print(f"seed {seed}: oracle ARI {r['oracle_ari']:.3f}, EM {r['em_ari']:.3f} "
                  f"(K = {r['num_clusters']}); evidence EM {r['em_partition_evidence']:.2f}, "
                  f"truth {r['true_evidence']:.2f}; greedy: {steps or 'no move raises it'}; final "
                  f"ARI {r['best_reachable_ari']:.3f}; {r['verdict']}; {r['seconds']:.0f} s",
                  flush=True)
    out = {"quick": args.quick, "command": " ".join(["python", "benchmarks/heldout_evidence.py",
                                                      *(sys.argv[1:] if argv is None
                                                        else argv)]),
           "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
