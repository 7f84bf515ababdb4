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
  to k (largest `ll_nj - ll_nk`) go to j, over every k, j and m;
- greedily on: from the best of those, the best dissolve or move again, while the evidence
  rises (at most `ROUNDS` rounds; the rankings use each group's MAP reward by `fit_maxent`).

Each score is of the clustering one polish (an E-step and refits) reaches from the given
partition, which can move demonstrations; every ARI reported is of that scored clustering.

If the true partition scores below EM's, or below a partition greedy search reaches from it,
the objective itself prefers a wrong partition there, and no search under it reaches the
oracle ("objective"); if it scores above all of them, EM's search failed ("search", as far
as these moves can tell).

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

from bcirl.inference import adjusted_rand_index, fit_em, fit_maxent, partition_evidence
from bcirl.models.mixture import cluster_log_likelihoods
from bcirl.tasks import block_gridworld

#: every held-out seed (of 100-129) on which EM missed the oracle ARI by more than 0.05
MISSES = (101, 103, 112, 115, 121, 125)
SCALE, HORIZON, PER_EXPERT = 3.0, 60, 20
ROUNDS = 3  # greedy rounds at most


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


def group_fit(task, demos, partition: np.ndarray):
    """`(N, G)` log-likelihoods under each group's MAP reward (prior N(0, SCALE^2), by
    `fit_maxent`) and the `(G,)` log group shares."""
    groups = np.unique(partition)
    weights = np.stack([fit_maxent(task.mdp, task.features,
                                   demos.take(np.flatnonzero(partition == g)),
                                   l2=1.0 / SCALE**2).weights[0] for g in groups])
    loglik = np.asarray(cluster_log_likelihoods(task.mdp, task.features, demos,
                                                jnp.asarray(weights)))
    return loglik, np.log(np.bincount(np.searchsorted(groups, partition)) / len(partition))


def diagnose(seed: int, *, size: int = 8, horizon: int = HORIZON, per_expert: int = PER_EXPERT,
             rounds: int = ROUNDS, **em_kw) -> dict:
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

    def scores(partitions):
        """Evidence and the scored clusterings' assignments (the polishing E-step can move
        demonstrations; the ARI reported is of where they went)."""
        out = partition_evidence(task.mdp, task.features, demos, np.stack(partitions), **ev_kw)
        return out.score, out.assignments

    assigned = np.unique(np.asarray(fit.assignments), return_inverse=True)[1]
    (em_evidence, true_evidence), (em_scored, true_scored) = scores([assigned, labels])
    row = {"seed": seed, "oracle_ari": oracle, "em_ari": adjusted_rand_index(labels, assigned),
           "num_clusters": fit.num_clusters, "em_score": fit.extras["score"],
           "em_partition_evidence": float(em_evidence), "true_evidence": float(true_evidence),
           "true_scored_ari": adjusted_rand_index(labels, true_scored), "greedy": []}
    # Greedy local search under EM's objective: the best dissolve or move of the current
    # partition, while it raises the evidence.
    current, best = np.unique(em_scored, return_inverse=True)[1], float(em_evidence)
    for _ in range(rounds):
        loglik, log_mix = group_fit(task, demos, current)
        candidates = [("dissolve", what, p) for what, p in dissolves(current, loglik, log_mix)]
        candidates += [("move", what, p) for what, p in moves(current, loglik)]
        values, scored = scores([p for *_, p in candidates])
        i = int(np.argmax(values))
        if values[i] <= best:
            break
        kind, what, _ = candidates[i]
        current = np.unique(scored[i], return_inverse=True)[1]
        best = float(values[i])
        row["greedy"].append({"kind": kind, "which": list(what), "evidence": best,
                              "ari": adjusted_rand_index(labels, current),
                              "num_clusters": int(current.max() + 1),
                              "candidates": len(candidates)})
    row["best_reachable_evidence"] = best
    row["best_reachable_ari"] = adjusted_rand_index(labels, current)
    row["true_minus_best_reachable"] = float(true_evidence) - best
    row["verdict"] = "objective" if true_evidence <= best else "search"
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
            steps = ", ".join(f"{g['kind']} {g['which']} -> {g['evidence']:.2f} (ARI "
                              f"{g['ari']:.3f}, K = {g['num_clusters']})" for g in r["greedy"])
            print(f"seed {seed}: oracle ARI {r['oracle_ari']:.3f}, EM {r['em_ari']:.3f} "
                  f"(K = {r['num_clusters']}); evidence EM {r['em_partition_evidence']:.2f}, "
                  f"truth {r['true_evidence']:.2f}; greedy: {steps or 'no move raises it'}; "
                  f"{r['verdict']}; {r['seconds']:.0f} s", flush=True)
    out = {"quick": args.quick, "command": " ".join(["python", "benchmarks/heldout_evidence.py",
                                                      *(sys.argv[1:] if argv is None
                                                        else argv)]),
           "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
