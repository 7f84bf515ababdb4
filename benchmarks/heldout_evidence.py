"""Why EM misses the oracle on held-out block-world seeds: its objective, scored per partition.

A diagnosis of the misses of `heldout_clustering.py` (seeds 101, 103, 112, 115, 121 and 125:
every seed of the three held-out sets on which EM ended more than 0.05 below the oracle ARI),
not an evaluation: these seeds have been looked at. Data and fit as there (8x8 block world, 3
experts, 20 demonstrations each, horizon 60, `fit_em` with its defaults, key = seed). Each
partition is scored by `partition_evidence`, the Laplace log evidence EM maximises:

- EM's partition (its assignments) and the true one (the experts);
- the best partition one *dissolve* away from EM's: every demonstration of one cluster goes
  to the other cluster that explains it best (log mixing + log-likelihood under the fit);
- the best one *move* away: the m members of cluster k that cluster j explains best relative
  to k (largest `ll_nj - ll_nk`) go to j, over every k, j and m.

If the true partition scores below EM's, or below a partition one move away, the objective
itself prefers a wrong partition there, and no search under it reaches the oracle; if it
scores above all of them, EM's search failed.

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

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.inference import adjusted_rand_index, fit_em, partition_evidence
from bcirl.models.mixture import cluster_log_likelihoods
from bcirl.tasks import block_gridworld

#: every held-out seed (of 100-129) on which EM missed the oracle ARI by more than 0.05
MISSES = (101, 103, 112, 115, 121, 125)
SCALE, HORIZON, PER_EXPERT = 3.0, 60, 20


def dissolves(labels: np.ndarray, loglik: np.ndarray, log_mix: np.ndarray):
    """Each cluster's demonstrations handed to the best other cluster: `(k, labels)` pairs."""
    for k in np.unique(labels):
        others = np.array([j for j in range(loglik.shape[1]) if j != k])
        new = labels.copy()
        members = labels == k
        new[members] = others[np.argmax((log_mix[others] + loglik[:, others])[members], 1)]
        yield (int(k),), new


def moves(labels: np.ndarray, loglik: np.ndarray):
    """The top-m members of k by `ll_nj - ll_nk` moved to j: `((k, j, m), labels)` pairs."""
    for k in np.unique(labels):
        members = np.flatnonzero(labels == k)
        for j in np.unique(labels):
            if j == k:
                continue
            order = members[np.argsort(-(loglik[members, j] - loglik[members, k]))]
            for m in range(1, len(members)):
                new = labels.copy()
                new[order[:m]] = j
                yield (int(k), int(j), m), new


def diagnose(seed: int, *, size: int = 8, horizon: int = HORIZON, per_expert: int = PER_EXPERT,
             **em_kw) -> dict:
    task = block_gridworld(jax.random.key(seed), 3, size=size, reward_scale=SCALE,
                           horizon=horizon)
    demos, labels = task.labelled_demonstrations(jax.random.key(1000 + seed), per_expert)
    labels = np.asarray(labels)
    true_ll = cluster_log_likelihoods(task.mdp, task.features, demos,
                                      jnp.asarray(task.true_weights))
    oracle = adjusted_rand_index(labels, np.argmax(np.asarray(true_ll), axis=1))
    start = time.perf_counter()
    em_kw = {"max_clusters": 10, **em_kw}
    fit = fit_em(jax.random.key(seed), task.mdp, task.features, demos, alpha=1.0,
                 prior_scale=SCALE, **em_kw)
    ev_kw = dict(alpha=1.0, prior_scale=SCALE, max_clusters=em_kw["max_clusters"])

    def score(partition):
        return partition_evidence(task.mdp, task.features, demos, partition, **ev_kw)[0]

    assigned = np.asarray(fit.assignments)
    loglik = np.asarray(cluster_log_likelihoods(task.mdp, task.features, demos, fit.weights))
    log_mix = np.log(np.maximum(np.asarray(fit.mixing), 1e-30))
    row = {"seed": seed, "oracle_ari": oracle, "em_ari": adjusted_rand_index(labels, assigned),
           "num_clusters": fit.num_clusters, "em_score": fit.extras["score"],
           "em_partition_evidence": score(assigned), "true_evidence": score(labels)}
    for name, candidates in (("dissolve", dissolves(assigned, loglik, log_mix)),
                             ("move", moves(assigned, loglik))):
        best = max(((score(p), what, p) for what, p in candidates), key=lambda c: c[0],
                   default=None)
        row[f"best_{name}"] = None if best is None else {
            "evidence": best[0], "which": list(best[1]),
            "ari": adjusted_rand_index(labels, best[2]),
            "num_clusters": int(len(np.unique(best[2])))}
    reachable = max([row["em_partition_evidence"]] + [row[f"best_{n}"]["evidence"]
                                                      for n in ("dissolve", "move")
                                                      if row[f"best_{n}"] is not None])
    row["true_minus_best_reachable"] = row["true_evidence"] - reachable
    row["verdict"] = ("objective" if row["true_evidence"] <= reachable else "search")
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
            print(f"seed {seed}: oracle ARI {r['oracle_ari']:.3f}, EM {r['em_ari']:.3f} "
                  f"(K = {r['num_clusters']}); evidence EM {r['em_partition_evidence']:.2f}, "
                  f"truth {r['true_evidence']:.2f}, best dissolve "
                  f"{r['best_dissolve']['evidence']:.2f} (ARI {r['best_dissolve']['ari']:.3f}),"
                  f" best move {r['best_move']['evidence']:.2f} (ARI "
                  f"{r['best_move']['ari']:.3f}): {r['verdict']}; {r['seconds']:.0f} s",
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
