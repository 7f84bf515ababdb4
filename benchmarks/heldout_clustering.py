"""Held-out evaluation of behaviour clustering on the block world (issue 8's acceptance test).

The seeds 100-109 were fixed before any of them was run; development used seeds 0-9. After
seeds 101 and 103 failed and were diagnosed (2026-12-15), a second held-out set, seeds 110-119
(`--second`), was fixed before any of it was run, for the algorithm changes made after that
diagnosis; both sets are reported. A third set, seeds 120-129 (`--third`), was fixed
(2026-12-15, 12:06 UTC) before any was run, for the merge proposals ranked by `cross_fit`;
all three sets are reported. A fourth set, seeds 130-139 (`--fourth`), was fixed (2026-12-15,
18:49 UTC) before any was run, for `--refine`: each EM fit followed by `refine_partition`
(greedy dissolve/move search under EM's objective; the diagnosis of the misses of the first
three sets, `heldout_evidence.py`, motivated it). A fifth set, seeds 140-149 (`--fifth`), was
fixed (2026-12-15, 20:35 UTC) before any was run, to decide whether `fit_em` should refine by
default; the rule, set down before the run: it should if, on these ten seeds, the refined fits
are within tolerance on at least 9 and on more seeds than EM alone, and no seed's refined ARI
is below EM's. A sixth set, seeds 150-159 (`--sixth --refine --shortlist 8`), was fixed
(2026-12-22, 01:32 UTC) before any was run, to decide whether `fit_em`'s refinement should
screen its moves (`refine_partition(shortlist=8)`: 3-8x faster on eight development seeds
taken from the earlier sets, the same ARI on all eight); the rule, set down before the run:
it should if, on these ten seeds, the screened refinement is within tolerance on at least 9
and on at least as many seeds as the exhaustive one. Result: EM, exhaustive and screened
refinement all 8 of 10 (the same ARI on every seed; screened 2.2 s a seed on average against
13.6 s), so by that rule the default did not change: its first clause fails for all three,
whatever the screen does. A seventh set, seeds 160-169 (`--seventh --refine --shortlist 8`),
was fixed (2026-12-22, 01:39 UTC) before any was run, with a rule that compares only: the
refinement screens by default if, on these ten seeds, the screened refinement is within
tolerance on at least as many seeds as the exhaustive one and no seed's screened ARI is more
than 0.05 below the exhaustive one's. Result: screened 5, exhaustive 5 (the same ARI on every
seed), EM alone 6 of 10, so the refinement now screens by default (`fit_em`'s
`refine_shortlist=8`). On the two sets together the refinement (either search) is within
tolerance on 13 of 20 seeds and EM alone on 14: it lowered seed 167's ARI from 0.667 to
0.620. An eighth set, seeds 170-179 (`--eighth --refine --shortlist 8 --merge`), was fixed
(2026-12-22, 02:13 UTC) before any was run, for a third kind of candidate, *merges* (two groups
joined; `refine_partition(merge=True)`: on the S = 1024 world of bench_clustering it took EM's
answer from ARI 0.657 to 0.819 and to the true partition's evidence, where the moves and
dissolves alone stopped at 0.712, 14 nats short); the rule, set down before the run: merges
join the default search if, on these ten seeds, the screened search with merges is within
tolerance on at least as many seeds as without them and no seed's ARI is more than 0.05 below
it. Result: with merges 8, without 8 (the same ARI on every seed), exhaustive 7 and EM alone
7 of 10 (177: 0.705 -> 0.740 screened, against an oracle 0.776), so `fit_em`'s search now
includes merges. Data as
in tests/test_em.py: the 8x8 Choi & Kim block world, 3 experts with weights 3 N(0, 1) per 2x2
block, horizon 60, 20 soft-optimal demonstrations per expert (N = 60), the fit's base measure
N(0, 3^2), `fit_em` with its defaults but no refinement (`refine_rounds=0`, as when the sets
were run) and key = seed. For each seed it records EM's ARI against the experts, the oracle
ARI (each demonstration classified by the true rewards), the number of clusters and the wall
time.

    python benchmarks/heldout_clustering.py            # seeds 100-109
    python benchmarks/heldout_clustering.py --second   # seeds 110-119
    python benchmarks/heldout_clustering.py --third    # seeds 120-129
    python benchmarks/heldout_clustering.py --fourth --refine   # 130-139, EM and refined
    python benchmarks/heldout_clustering.py --fifth --refine    # 140-149, EM and refined
    python benchmarks/heldout_clustering.py --sixth --refine --shortlist 8
                                                       # 150-159, EM, exhaustive, screened
    python benchmarks/heldout_clustering.py --seventh --refine --shortlist 8   # 160-169
    python benchmarks/heldout_clustering.py --eighth --refine --shortlist 8 --merge
    python benchmarks/heldout_clustering.py --quick    # one small seed (smoke test)

Writes `benchmarks/results/heldout_clustering.json` (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from bcirl.inference import adjusted_rand_index, fit_em
from bcirl.inference.refine import refine_partition
from bcirl.tasks import block_gridworld

sys.path.insert(0, str(Path(__file__).parent))
from bench_clustering import oracle_ari  # noqa: E402

SEEDS = tuple(range(100, 110))
SECOND_SEEDS = tuple(range(110, 120))  # fixed 2026-12-15 before any was run
THIRD_SEEDS = tuple(range(120, 130))   # fixed 2026-12-15 12:06 UTC before any was run
FOURTH_SEEDS = tuple(range(130, 140))  # fixed 2026-12-15 18:49 UTC before any was run
FIFTH_SEEDS = tuple(range(140, 150))   # fixed 2026-12-15 20:35 UTC before any was run
SIXTH_SEEDS = tuple(range(150, 160))   # fixed 2026-12-22 01:32 UTC before any was run
SEVENTH_SEEDS = tuple(range(160, 170))  # fixed 2026-12-22 01:39 UTC before any was run
EIGHTH_SEEDS = tuple(range(170, 180))   # fixed 2026-12-22 02:13 UTC before any was run
# The sets by their flag (none: the first).
SEED_SETS = {"second": SECOND_SEEDS, "third": THIRD_SEEDS, "fourth": FOURTH_SEEDS,
             "fifth": FIFTH_SEEDS, "sixth": SIXTH_SEEDS,
             "seventh": SEVENTH_SEEDS, "eighth": EIGHTH_SEEDS}
SCALE, HORIZON, PER_EXPERT = 3.0, 60, 20
TOLERANCE = 0.05  # EM within this of the oracle ARI ...
REQUIRED = 9      # ... on at least this many of the ten seeds


def seed_data(seed: int, *, size: int = 8, horizon: int = HORIZON,
              per_expert: int = PER_EXPERT):
    """`(task, demos, labels, oracle_ari)`: a seed's block world, demonstrations, experts."""
    task = block_gridworld(jax.random.key(seed), 3, size=size, reward_scale=SCALE,
                           horizon=horizon)
    demos, labels = task.labelled_demonstrations(jax.random.key(1000 + seed), per_expert)
    return task, demos, np.asarray(labels), oracle_ari(task, demos, labels)


def seed_fit(seed: int, *, size: int = 8, horizon: int = HORIZON,
             per_expert: int = PER_EXPERT, **em_kw):
    """`(task, demos, labels, oracle_ari, fit, seconds)`: a seed's data, the oracle ARI of the
    true rewards and the EM fit (defaults, key = seed; `em_kw` overrides, `max_clusters` 10).
    EM alone (`refine_rounds=0`), as every set was run: `--refine` adds `refine_partition`
    after it, which `fit_em` now runs by default (its EM-score check aside)."""
    task, demos, labels, oracle = seed_data(seed, size=size, horizon=horizon,
                                            per_expert=per_expert)
    start = time.perf_counter()
    fit = fit_em(jax.random.key(seed), task.mdp, task.features, demos, alpha=1.0,
                 prior_scale=SCALE, **{"max_clusters": 10, "refine_rounds": 0, **em_kw})
    return task, demos, labels, oracle, fit, time.perf_counter() - start


def refined_row(task, demos, labels, oracle, assignments, **kw) -> dict:
    """`refine_partition` from `assignments` (the fit's hyperparameters, `kw` passed on):
    its ARI, tolerance check, clusters, score, steps and wall time."""
    start = time.perf_counter()
    refined = refine_partition(task.mdp, task.features, demos, assignments, alpha=1.0,
                               prior_scale=SCALE, **kw)
    ari = adjusted_rand_index(labels, refined.assignments)
    return {"ari": ari, "within_tolerance": bool(ari >= oracle - TOLERANCE),
            "num_clusters": int(refined.assignments.max()) + 1, "score": refined.score,
            "start_score": refined.start_score, "steps": refined.steps,
            "seconds": time.perf_counter() - start}


def evaluate(seed: int, *, refine: bool = False, shortlist: int | None = None,
             merge: bool = False, **kw) -> dict:
    task, demos, labels, oracle, fit, seconds = seed_fit(seed, **kw)
    ari = adjusted_rand_index(labels, fit.assignments)
    row = {"seed": seed, "oracle_ari": oracle, "em_ari": ari, "gap": oracle - ari,
           "within_tolerance": bool(ari >= oracle - TOLERANCE),
           "num_clusters": fit.num_clusters, "seconds": seconds,
           "restart_scores": fit.extras["restart_scores"]}
    slots = kw.get("max_clusters", 10)
    if refine:
        row["refined"] = refined_row(task, demos, labels, oracle, fit.assignments,
                                     max_clusters=slots)
    if refine and shortlist is not None:
        row["screened"] = refined_row(task, demos, labels, oracle, fit.assignments,
                                      max_clusters=slots, shortlist=shortlist)
    if refine and shortlist is not None and merge:
        row["merged"] = refined_row(task, demos, labels, oracle, fit.assignments,
                                    max_clusters=slots, shortlist=shortlist, merge=True)
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one small seed (smoke test)")
    for name, seeds in SEED_SETS.items():
        parser.add_argument(f"--{name}", action="store_true",
                            help=f"the {name} held-out set, seeds {seeds[0]}-{seeds[-1]}")
    parser.add_argument("--refine", action="store_true",
                        help="also refine each EM fit by greedy search (refine_partition)")
    parser.add_argument("--shortlist", type=int, default=None,
                        help="with --refine, also refine with the moves screened to this "
                        "many (refine_partition's shortlist)")
    parser.add_argument("--merge", action="store_true",
                        help="with --shortlist, also the screened search with merges")
    parser.add_argument("--out", default=None, help="results file (default "
                        "benchmarks/results/heldout_clustering.json; _second.json with "
                        "--second, and so on; _refined added with --refine)")
    args = parser.parse_args(argv)
    chosen = [name for name in SEED_SETS if getattr(args, name)]
    if args.shortlist is not None and (not args.refine or args.shortlist < 1):
        parser.error("--shortlist needs --refine and an integer >= 1")
    if args.merge and args.shortlist is None:
        parser.error("--merge needs --shortlist")
    if len(chosen) > 1:
        parser.error(f"{', '.join('--' + n for n in chosen)} name different seed sets; give one")
    suffix = "".join(f"_{n}" for n in chosen) + ("_refined" if args.refine else "")
    if args.out is None:
        args.out = str(Path(__file__).parent / "results" / f"heldout_clustering{suffix}.json")
    if args.quick:
        # The small EM problem of the other smoke tests (tests/conftest.py SMALL_EM: 4x4,
        # horizon 8, 12 demonstrations, K = 4), so one compiled program serves them all.
        rows = [evaluate(100, size=4, horizon=8, per_expert=4, max_clusters=4,
                         max_iterations=10, min_iterations=10, settle_iterations=5,
                         refine=args.refine, shortlist=args.shortlist, merge=args.merge)]
    else:
        rows = []
        seeds = SEED_SETS[chosen[0]] if chosen else SEEDS
        for seed in seeds:
            rows.append(evaluate(seed, refine=args.refine, shortlist=args.shortlist,
                                 merge=args.merge))
            r = rows[-1]
            refined = "".join(f"  {name} ARI {r[name]['ari']:.3f} (clusters "
                              f"{r[name]['num_clusters']}, {r[name]['seconds']:.1f}s)"
                              for name in ("refined", "screened", "merged") if name in r)
            print(f"seed {seed}: oracle ARI {r['oracle_ari']:.3f}  EM ARI {r['em_ari']:.3f}  "
                  f"clusters {r['num_clusters']}  {r['seconds']:.1f}s{refined}", flush=True)
    passed = sum(r["within_tolerance"] for r in rows)
    out = {"seeds": [r["seed"] for r in rows], "tolerance": TOLERANCE, "required": REQUIRED,
           "within_tolerance": passed, "met": (not args.quick) and passed >= REQUIRED,
           "quick": args.quick, "rows": rows}
    print(f"EM within {TOLERANCE} of the oracle ARI on {passed} of {len(rows)} seeds")
    if args.refine:
        refined = sum(r["refined"]["within_tolerance"] for r in rows)
        out.update(refined_within_tolerance=refined,
                   refined_met=(not args.quick) and refined >= REQUIRED)
        print(f"refined: within {TOLERANCE} of the oracle ARI on {refined} of {len(rows)}")
    if args.shortlist is not None:
        screened = sum(r["screened"]["within_tolerance"] for r in rows)
        out.update(shortlist=args.shortlist, screened_within_tolerance=screened,
                   screened_met=(not args.quick) and screened >= REQUIRED)
        print(f"screened: within {TOLERANCE} of the oracle ARI on {screened} of {len(rows)}")
    if args.merge:
        merged = sum(r["merged"]["within_tolerance"] for r in rows)
        out.update(merged_within_tolerance=merged,
                   merged_met=(not args.quick) and merged >= REQUIRED)
        print(f"screened with merges: within {TOLERANCE} of the oracle ARI on {merged} of "
              f"{len(rows)}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
