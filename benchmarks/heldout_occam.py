"""Held-out comparison of the Laplace evidence's two Occam curvatures in the default `fit_em`.

`fit_em(occam="fisher")` charges each cluster `0.5 log det(I + s^2 F)` with F the empirical
Fisher of its demonstrations' gradients; `occam="hessian"` uses the exact Hessian of the
cluster's log-likelihood instead (`inference/_laplace.py`). `occam_probe.py` found, on six
block-world over-splits already seen, that the exact Hessian scores the true partition above
EM's four clusters where the Fisher does not. This script runs the whole default pipeline
(EM, then the screened refinement with merges) under each curvature on the block world of
`heldout_clustering.py` (same data, key = seed, `max_clusters` 10) and records each one's ARI
against the experts, the oracle ARI, the clusters and the wall time.

Seeds given on the command line are development runs (seeds already seen elsewhere). The
held-out set, seeds 180-199 (`--ninth`), is fixed here before any of it is run, with the rule
that decides the default, set down before the run: `fit_em`'s default becomes the Hessian if,
on these twenty seeds, (a) the Hessian is within 0.05 of the oracle ARI on more seeds than the
Fisher, (b) on at most one seed its ARI is more than 0.05 below the Fisher's, and (c) its
total wall time is at most 1.5 times the Fisher's.

Result of the ninth set: Hessian 17 of 20, Fisher 15, none lower, 1.12x the time, so the
Hessian became the default. That version recomputed every cluster's Hessian for each move's
candidate (at the E-step's responsibilities after the move); on the S = 1024 world of
`refine_large.py` (D = 64) it made EM 8.6x slower than the Fisher (257 s against 30 s). The
Hessian is now taken at the responsibilities each reward was fitted to and recomputed only for
the clusters a candidate refits. That changes the objective's numbers, so a tenth set, seeds
200-219 (`--tenth`), is fixed here before any of it is run, with the same rule: this version
stays the default if it passes; otherwise the default returns to the Fisher. Result: Hessian
16 of 20, Fisher 16, one seed lower (212), 0.93x the time; clause (a) fails, so the default
is the Fisher again and `occam="hessian"` an option.

    python benchmarks/heldout_occam.py 151 163 ...   # development seeds
    python benchmarks/heldout_occam.py --ninth       # the held-out set, 180-199
    python benchmarks/heldout_occam.py --tenth       # the held-out set, 200-219
    python benchmarks/heldout_occam.py --quick       # one small seed (smoke test)

Writes `benchmarks/results/heldout_occam.json` (development seeds; the committed
development run is `heldout_occam_development.json`, of the ninth set's version),
`heldout_occam_ninth.json`, `_tenth.json` or `_quick.json` (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

from bcirl.inference import adjusted_rand_index, fit_em

sys.path.insert(0, str(Path(__file__).parent))
from heldout_clustering import SCALE, TOLERANCE, seed_data  # noqa: E402

NINTH_SEEDS = tuple(range(180, 200))  # fixed 2026-12-22 04:28 UTC before any was run
TENTH_SEEDS = tuple(range(200, 220))  # fixed 2026-12-22 05:52 UTC before any was run
CURVATURES = ("fisher", "hessian")
MAX_LOWER = 1        # rule (b): seeds on which the Hessian may lose more than TOLERANCE
MAX_TIME_RATIO = 1.5  # rule (c)


def fit_row(task, demos, labels, oracle, seed, occam, **kw) -> dict:
    start = time.perf_counter()
    fit = fit_em(jax.random.key(seed), task.mdp, task.features, demos, alpha=1.0,
                 prior_scale=SCALE, occam=occam, **{"max_clusters": 10, **kw})
    ari = adjusted_rand_index(labels, fit.assignments)
    return {"ari": ari, "within_tolerance": bool(ari >= oracle - TOLERANCE),
            "num_clusters": fit.num_clusters, "score": fit.extras["score"],
            "occam": fit.extras["occam"],
            "refinement_accepted": fit.extras.get("refinement", {}).get("accepted"),
            "seconds": time.perf_counter() - start}


def evaluate(seed: int, *, data_kw=None, **kw) -> dict:
    task, demos, labels, oracle = seed_data(seed, **(data_kw or {}))
    row = {"seed": seed, "oracle_ari": oracle}
    for occam in CURVATURES:
        row[occam] = fit_row(task, demos, labels, oracle, seed, occam, **kw)
    return row


def decide(rows) -> dict:
    """The pre-registered rule (module docstring) applied to `rows`."""
    within = {c: sum(r[c]["within_tolerance"] for r in rows) for c in CURVATURES}
    lower = sum(r["hessian"]["ari"] < r["fisher"]["ari"] - TOLERANCE for r in rows)
    seconds = {c: sum(r[c]["seconds"] for r in rows) for c in CURVATURES}
    ratio = seconds["hessian"] / seconds["fisher"]
    clauses = {"more_within_tolerance": within["hessian"] > within["fisher"],
               "at_most_one_lower": lower <= MAX_LOWER,
               "time_ratio_ok": ratio <= MAX_TIME_RATIO}
    return {"within_tolerance": within, "hessian_lower_seeds": lower, "seconds": seconds,
            "time_ratio": ratio, "clauses": clauses, "hessian_default": all(clauses.values())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="*", type=int, help="development seeds")
    parser.add_argument("--ninth", action="store_true", help="the held-out set, 180-199")
    parser.add_argument("--tenth", action="store_true", help="the held-out set, 200-219")
    parser.add_argument("--quick", action="store_true", help="one small seed (smoke test)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if sum([bool(args.seeds), args.ninth, args.tenth, args.quick]) != 1:
        parser.error("give development seeds, --ninth, --tenth or --quick (one of them)")
    name = ("_ninth" if args.ninth else "_tenth" if args.tenth else "_quick" if args.quick
            else "")
    out_path = Path(args.out or Path(__file__).parent / "results" / f"heldout_occam{name}.json")
    if args.quick:
        # The small EM problem of the other smoke tests (tests/conftest.py SmallEM).
        rows = [evaluate(100, data_kw=dict(size=4, horizon=8, per_expert=4), max_clusters=4,
                         max_iterations=10, min_iterations=10, settle_iterations=5)]
    else:
        rows = []
        for seed in NINTH_SEEDS if args.ninth else TENTH_SEEDS if args.tenth else args.seeds:
            rows.append(evaluate(seed))
            r = rows[-1]
            print(f"seed {seed}: oracle {r['oracle_ari']:.3f}  " + "  ".join(
                f"{c} ARI {r[c]['ari']:.3f} ({r[c]['num_clusters']} clusters, "
                f"{r[c]['seconds']:.1f} s)" for c in CURVATURES), flush=True)
    decision = decide(rows)
    print(json.dumps(decision))
    out = {"seeds": [r["seed"] for r in rows], "tolerance": TOLERANCE,
           "held_out": args.ninth or args.tenth, "quick": args.quick, "decision": decision,
           "rows": rows}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
