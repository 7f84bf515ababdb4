"""Analysis: what separates the two parts of a split behaviour on the highway seeds EM misses.

On fresh evaluation seeds (`bench_highway_env.py`) EM's misses split one behaviour, so far
always the evasive drivers, into a large and a small cluster. This script refits the given
seeds exactly as the benchmark does (`run_seed`: the same data, key and settings) and, for
every cluster holding drivers of a split behaviour, describes those drivers from their
recorded abstract states and actions: mean speed index, headway bin and lane (0 = left),
the share of steps in the right lane and at the lowest speed, the share of each action, and
how much better each part's drivers are explained by their own cluster's reward than by the
other parts' (mean per-driver log-likelihood gap; in-sample, so some gap is guaranteed).
Whether a split is EM's objective's own choice or a search that stopped short: the Laplace
evidence EM maximises (`partition_evidence`, the fit's hyperparameters) of EM's partition,
of the same partition with the split behaviour's parts merged, and of the true behaviours.

    python benchmarks/highway_splits.py --seeds 606 608 610

Writes `benchmarks/results/highway_splits.json` (or `--out`) and prints one line per cluster.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bcirl.demo import HIGHWAY_EM
from bcirl.inference import partition_evidence
from bcirl.inference.prediction import predict_clusters
from bcirl.tasks.highway import BEHAVIOURS, SimulatorConfig
from bcirl.tasks.highway.abstraction import NO_OPS
from bcirl.tasks.highway.simulator import FASTER, IDLE, LANE_LEFT, LANE_RIGHT, SLOWER

sys.path.insert(0, str(Path(__file__).parent))  # the benchmark's data and fit: one recipe
from bench_highway_env import run_seed  # noqa: E402

ACTIONS = {"left": LANE_LEFT, "idle": IDLE, "right": LANE_RIGHT, "faster": FASTER,
           "slower": SLOWER}


def describe(data, rows: np.ndarray) -> dict:
    """Driving statistics of the demonstrations `rows` (indices into `data.demos`)."""
    ab, demos = data.abstraction, data.demos
    states = np.asarray(demos.states)[rows]
    actions = np.asarray(demos.actions)[rows]
    live = (np.arange(demos.max_length) < np.asarray(demos.lengths)[rows, None]) \
        & (states != ab.crashed)
    lane, speed, headway, _, _ = ab.decode(states[live])
    taken = actions[live]
    return {"drivers": int(len(rows)), "steps": int(live.sum()),
            "mean_speed_index": float(speed.mean()), "mean_headway_bin": float(headway.mean()),
            "mean_lane": float(lane.mean()),
            "right_lane_share": float(np.mean(lane == ab.lanes - 1)),
            "action_share": {n: float(np.mean(taken == a)) for n, a in ACTIONS.items()},
            "lowest_speed_share": float(np.mean(speed == 0))}


def evidence(row: dict, em_kw: dict) -> dict | None:
    """`partition_evidence` of EM's partition, of it with every split behaviour's parts
    merged into the part holding most of them, and of the true labels; None if no split."""
    data, em = row["_data"], row["_em"]
    labels, assign = data.labels, np.asarray(em.assignments)
    merged = assign.copy()
    for b in range(len(BEHAVIOURS)):
        parts = assign[labels == b]
        if len(np.unique(parts)) > 1:
            merged[labels == b] = np.bincount(parts).argmax()
    if (merged == assign).all():
        return None
    keys = ("alpha", "prior_scale", "lapse", "max_clusters")
    scored = partition_evidence(data.mdp, data.features, data.demos,
                                np.stack([assign, merged, labels]),
                                **{k: em_kw[k] for k in keys}, allow_impossible=True)
    return {"seed": row["seed"], "em_score": float(em.extras["score"]),
            **{f"{name}_evidence": float(v) for name, v in
               zip(("em_partition", "merged", "true"), scored.score, strict=True)}}


def split_report(row: dict) -> list[dict]:
    data, em = row["_data"], row["_em"]
    labels, assign = data.labels, np.asarray(em.assignments)
    per_cluster = np.asarray(predict_clusters(
        data.mdp, data.features, data.demos, em.weights, em.mixing,
        lapse=row["lapse"])["cluster_log_likelihood"])  # (N, K)
    out = []
    for b, name in enumerate(BEHAVIOURS):
        clusters = np.unique(assign[labels == b])
        if len(clusters) < 2:
            continue
        drivers = np.flatnonzero(labels == b)
        for k in clusters:
            members = drivers[assign[drivers] == k]
            others = [int(j) for j in clusters if j != k]
            gap = per_cluster[members, k][:, None] - per_cluster[members][:, others]
            out.append({"seed": row["seed"], "behaviour": name, "cluster": int(k),
                        **describe(data, members),
                        "log_likelihood_gain_over_other_parts": float(gap.mean()),
                        "weights": dict(zip(data.features.names,
                                            np.asarray(em.weights[k]).round(2).tolist(),
                                            strict=True))})
    return out


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--no-ops", choices=NO_OPS, default="mask")
    parser.add_argument("--quick", action="store_true",
                        help="4-step episodes, 2 + 2 + 1 drivers, a 2-cluster EM (smoke test)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                             "highway_splits.json"))
    args = parser.parse_args(argv)
    if args.quick:
        sizes = SimulatorConfig(duration=4), (2, 2, 1), (1, 1, 1), 2
        em_kw, workers = dict(HIGHWAY_EM, max_clusters=2, restarts=1, max_iterations=2,
                              min_iterations=2, settle_iterations=1), 1
    else:
        sizes, em_kw, workers = (SimulatorConfig(), (20, 20, 10), (10, 10, 5), 100), \
            HIGHWAY_EM, 2
    report, scores = [], []
    for seed in args.seeds:
        for row in run_seed(seed, *sizes, em_kw, workers, no_ops=args.no_ops):
            report += split_report(row)
            scores.append(evidence(row, em_kw))
    scores = [x for x in scores if x is not None]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"no_ops": args.no_ops, "clusters": report,
                                          "evidence": scores}, indent=1))
    for x in scores:
        print(f"seed {x['seed']}: Laplace evidence of EM's partition "
              f"{x['em_partition_evidence']:.1f} (EM's own score {x['em_score']:.1f}), "
              f"merged {x['merged_evidence']:.1f}, true {x['true_evidence']:.1f}")
    for r in report:
        a = r["action_share"]
        print(f"seed {r['seed']} {r['behaviour']} cluster {r['cluster']}: {r['drivers']} drivers,"
              f" speed {r['mean_speed_index']:.2f}, headway {r['mean_headway_bin']:.2f}, lane "
              f"{r['mean_lane']:.2f}, right {r['right_lane_share']:.2f}, lowest speed "
              f"{r['lowest_speed_share']:.2f}; left {a['left']:.2f} idle {a['idle']:.2f} right "
              f"{a['right']:.2f} faster {a['faster']:.2f} slower {a['slower']:.2f}; "
              f"LL gain {r['log_likelihood_gain_over_other_parts']:.1f}; {r['weights']}")
    return report


if __name__ == "__main__":
    main()
