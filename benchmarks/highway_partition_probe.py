"""Probe: on fresh highway-env data, does EM's partition or the true one explain the drivers
better under the demo's model (issue 10's fresh-seed ARI)?

Per development seed (1-3 by default; the evaluation seeds of `bench_highway_env.py` are not
used) and weights' prior sd: record `generate_highway(seed, (20, 20, 10), exploration=100)`
and held-out drivers `generate_highway(seed + 10000, (10, 10, 5), exploration=0)`; fit

- the true partition: one MAP MaxEnt reward per true group (`l2 = 1 / sd^2`), then one
  E-step with the groups' shares (`predict_clusters`): its assignments and mixture
  log-likelihood;
- EM with the demo's budget (`bcirl.demo.HIGHWAY_EM`) at that prior sd: its clusters, their
  members by true behaviour, its mixture log-likelihood, ARI over aggressive vs evasive on the
  training data and on the held-out drivers (predicted under the fit).

The two log-likelihoods do not charge for clusters (EM's Laplace score does; it is not
compared here), so they compare like with like only where the cluster counts agree.

    python benchmarks/highway_partition_probe.py                 # seeds 1-3, sd 5 and 20
    python benchmarks/highway_partition_probe.py --seeds 1 --prior-scales 5
    python benchmarks/highway_partition_probe.py --prior-scales 5 --uniform-base
                        # the earlier transition estimate: a uniform Dirichlet base, 1
    python benchmarks/highway_partition_probe.py --prior-scales 5 --blocked-crash 0.5 \
        --alpha 1           # what-ifs: see with_dangerous_blocked_changes

Writes `benchmarks/results/highway_partition_probe.json` (or `--out`), one record per
(seed, sd), and prints each.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bcirl.demo import HIGHWAY_EM
from bcirl.inference import adjusted_rand_index, fit_em, fit_maxent
from bcirl.inference.prediction import predict_clusters
from bcirl.tasks.highway import generate_highway
from bcirl.tasks.highway.simulator import LANE_LEFT, LANE_RIGHT

HELD_OUT = 10_000  # held-out drivers of seed s: seed s + HELD_OUT, as bench_highway_env.py


def with_dangerous_blocked_changes(data, p_crash: float):
    """`data` (`HighwayData`) whose MDP crashes with probability `p_crash` on a lane change
    into a side that is not free (`left_free` / `right_free` of the state is 0), the other
    outcomes scaled to the rest. A what-if, not a measurement. (Measured on development seeds
    1-3, 14 of 65, 13 of 57 and 16 of 64 such changes of the exploring drivers crashed; the
    uniform base measure's estimate averaged P(crash) 0.089 over those pairs, 0.063 for changes
    into a free side; the pooled estimate, now the default, gives 0.155 and 0.040.)"""
    succ = np.asarray(data.mdp.next_states)
    probs = np.array(data.mdp.next_probs, dtype=np.float64)
    crash = data.abstraction.num_states - 1
    states = np.arange(crash)
    _, _, _, left_free, right_free = data.abstraction.decode(states)
    for action, free in ((LANE_LEFT, left_free), (LANE_RIGHT, right_free)):
        for s in states[free == 0]:
            row, crashes = probs[s, action], succ[s, action] == crash
            rest = row[~crashes].sum()
            if rest > 0:
                row[~crashes] *= (1.0 - p_crash) / rest
            row[crashes] = p_crash / crashes.sum()  # padding slots point at the crash too
    mdp = data.mdp.replace(next_probs=jnp.asarray(probs, data.mdp.next_probs.dtype))
    return dataclasses.replace(data, mdp=mdp)


def probe(data, held, prior_scale: float, seed: int, em_kw=None) -> dict:
    """One (seed, prior sd) record; `data`, `held`: `HighwayData` (training, held out), or
    anything with its `mdp`, `features`, `demos` and `labels` (three behaviours, aggressive
    and evasive first); `em_kw`: EM's options (default `HIGHWAY_EM`), the prior sd set; its
    `lapse` is also the truth's and the predictions' (one likelihood for all three)."""
    em_kw = dict(HIGHWAY_EM if em_kw is None else em_kw, prior_scale=prior_scale)
    lapse = em_kw.get("lapse", 0.0)
    labels = np.asarray(data.labels)
    two = labels < 2  # aggressive (0) and evasive (1)
    truth = np.stack([np.asarray(fit_maxent(
        data.mdp, data.features, data.demos.take(np.flatnonzero(labels == g)),
        l2=1.0 / prior_scale**2, lapse=lapse).weights).reshape(-1) for g in range(3)])
    shares = np.bincount(labels, minlength=3) / labels.size
    oracle = predict_clusters(data.mdp, data.features, data.demos, truth, shares, lapse=lapse)
    start = time.perf_counter()
    em = fit_em(jax.random.key(seed), data.mdp, data.features, data.demos, **em_kw)
    seconds = time.perf_counter() - start
    assigned = np.asarray(em.assignments)
    held_labels = np.asarray(held.labels)
    held_two = held_labels < 2
    predicted = predict_clusters(data.mdp, data.features, held.demos, em.weights, em.mixing,
                                 lapse=lapse)
    return {
        "seed": seed, "prior_scale": prior_scale,
        "truth_ari_aggressive_evasive": round(adjusted_rand_index(
            labels[two], np.asarray(oracle["assignments"])[two]), 3),
        "truth_log_likelihood": round(float(np.sum(oracle["log_likelihood"])), 1),
        "em_clusters": int(em.num_clusters),
        "em_log_likelihood": round(float(em.log_likelihood), 1),
        "em_ari_aggressive_evasive": round(adjusted_rand_index(labels[two], assigned[two]), 3),
        "em_ari": round(adjusted_rand_index(labels, assigned), 3),
        "held_out_ari_aggressive_evasive": round(adjusted_rand_index(
            held_labels[held_two], np.asarray(predicted["assignments"])[held_two]), 3),
        "members": [np.bincount(labels[assigned == k], minlength=3).tolist()
                    for k in range(int(em.num_clusters))],
        "em_seconds": round(seconds, 1),
    }


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--prior-scales", type=float, nargs="+", default=[5.0, 20.0])
    parser.add_argument("--uniform-base", action="store_true",
                        help="estimate the transitions with the uniform Dirichlet base and "
                             "pseudo-count 1 (the estimate before pooling)")
    parser.add_argument("--blocked-crash", type=float, default=None, metavar="P",
                        help="what-if: P(crash) of a lane change into a side that is not "
                             "free (see with_dangerous_blocked_changes)")
    parser.add_argument("--alpha", type=float, default=None,
                        help="EM's DP concentration (default the demo's, 0.1)")
    parser.add_argument("--lapse", type=float, default=None,
                        help="the likelihood's epsilon-Boltzmann lapse (default the demo's)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                             "highway_partition_probe.json"))
    args = parser.parse_args(argv)
    if args.blocked_crash is not None and not 0.0 <= args.blocked_crash <= 1.0:
        parser.error(f"--blocked-crash must be a probability in [0, 1], got {args.blocked_crash}")
    if args.alpha is not None and not args.alpha > 0.0:  # also refuses NaN
        parser.error(f"--alpha must be a positive number, got {args.alpha}")
    if args.lapse is not None and not 0.0 <= args.lapse < 1.0:  # also refuses NaN
        parser.error(f"--lapse must be a probability in [0, 1), got {args.lapse}")
    if any(not scale > 0.0 for scale in args.prior_scales):
        parser.error(f"--prior-scales must be positive numbers, got {args.prior_scales}")
    if any(seed < 0 for seed in args.seeds):
        parser.error(f"--seeds must be whole numbers >= 0, got {args.seeds}")
    records = []
    for seed in args.seeds:
        estimate = dict(smoothing=1.0, pooled=False) if args.uniform_base else {}
        data = generate_highway(seed, (20, 20, 10), exploration=100, **estimate)
        held = generate_highway(seed + HELD_OUT, (10, 10, 5), exploration=0)
        if args.blocked_crash is not None:
            data = with_dangerous_blocked_changes(data, args.blocked_crash)
        em_kw = HIGHWAY_EM if args.alpha is None else dict(HIGHWAY_EM, alpha=args.alpha)
        if args.lapse is not None:
            em_kw = dict(em_kw, lapse=args.lapse)
        for scale in args.prior_scales:
            records.append(probe(data, held, scale, seed, em_kw=em_kw)
                           | {"features": list(data.features.names),
                              "pooled": bool(data.report["pooled"]),
                              "blocked_crash": args.blocked_crash, "alpha": em_kw["alpha"],
                              "lapse": em_kw.get("lapse", 0.0)})
            print(json.dumps(records[-1]), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"command": " ".join(sys.argv), "records": records},
                                         indent=1))
    return records


if __name__ == "__main__":
    main()
