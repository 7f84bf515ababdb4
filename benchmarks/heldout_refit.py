"""Held-out check of EM's refit optimisers: `refit="lbfgs"` (one evaluation site) against
`refit="optax"` (the default).

Every EM move, the final polish and the refinement's scores refit a cluster's reward by
L-BFGS (`_em_refits.refit_one`): by default `optax.lbfgs` with its zoom line search,
`merge_steps` iterations; with `fit_em(refit="lbfgs")` `_lbfgs.minimize_lbfgs`, at most
`2 * merge_steps` evaluations, which compiles the likelihood's gradient once instead of three
times (`bench_fit_overhead.py` has the compile times). Both reach the same optimum to float32
rounding on single refits (`tests/test_lbfgs.py`), but EM's accept/reject decisions compare
evidences, so a rounding-level difference can change a fit. This script runs the whole
default pipeline (`fit_em` defaults: EM, then the screened refinement with merges; Fisher
Occam factor) on the block world of `heldout_clustering.py` (same data, key = seed,
`max_clusters` 10) under each optimiser, one process each, side by side.

The eleventh set, seeds 220-239 (`--eleventh`), was fixed before any of it was run, with the
rule set down before the run: `"lbfgs"` becomes the default if it is within 0.05 of the
oracle ARI on at least as many seeds as `"optax"` and on at most one seed its ARI is more than
0.05 below. With the first version of `minimize_lbfgs` (a fixed budget of `3 * merge_steps //
2` evaluations; its step cap also applied after the bare-gradient first step) both were
within tolerance on 19 of 20, none lower, the same ARI on 19, so it became the default; then
the highway demo (`bcirl demo`) with it stopped in a worse partition on both of its restarts
(score -1040.8 and ARI 0.617 against -1034.6 and 0.898; 1 of 4 restarts finds the better one),
and the default went back to `"optax"`, `"lbfgs"` an option. The twelfth set, seeds 240-259
(`--twelfth`), fixed before any of it was run, reports the same comparison for the current
version (the step cap only after a quasi-Newton step that backed off, at most
`2 * merge_steps` evaluations, stopping once converged); it informs the option and does not
change the default. (A review afterwards changed what a stalled search does, from stopping
to restarting along the gradient; these sets were not rerun for it.)

The committed `heldout_refit_eleventh.json` holds the first version's run (made by swapping
`optax.lbfgs` out of `refit_one` in the child process; its rows have no `refit` key): running
`--eleventh` again overwrites it with the current version's. `keep_lbfgs` in a file's decision
is the rule's verdict on that set, not the default.

    python benchmarks/heldout_refit.py --eleventh   # the held-out set, 220-239
    python benchmarks/heldout_refit.py --twelfth    # the held-out set, 240-259
    python benchmarks/heldout_refit.py --quick      # one small seed (smoke test)
    python benchmarks/heldout_refit.py --variant optax --seeds 220 221 --out part.json

Writes `benchmarks/results/heldout_refit_eleventh.json`, `_twelfth.json` (or `_quick.json`, or
`--out`).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax

from bcirl.inference import adjusted_rand_index, fit_em

sys.path.insert(0, str(Path(__file__).parent))
from heldout_clustering import SCALE, TOLERANCE, seed_data  # noqa: E402

ELEVENTH_SEEDS = tuple(range(220, 240))  # fixed 2026-12-22 09:42 UTC before any was run
TWELFTH_SEEDS = tuple(range(240, 260))  # fixed 2026-12-22 10:25 UTC before any was run
VARIANTS = ("lbfgs", "optax")
MAX_LOWER = 1  # rule (b)


def fit_row(seed: int, refit: str, *, data_kw=None, **kw) -> dict:
    task, demos, labels, oracle = seed_data(seed, **(data_kw or {}))
    start = time.perf_counter()
    fit = fit_em(jax.random.key(seed), task.mdp, task.features, demos, alpha=1.0,
                 prior_scale=SCALE, refit=refit, **{"max_clusters": 10, **kw})
    ari = adjusted_rand_index(labels, fit.assignments)
    return {"seed": seed, "oracle_ari": oracle, "ari": ari,
            "within_tolerance": bool(ari >= oracle - TOLERANCE),
            "num_clusters": fit.num_clusters, "score": fit.extras["score"],
            "refit": fit.extras["refit"],
            "seconds": time.perf_counter() - start}


QUICK = dict(data_kw=dict(size=4, horizon=8, per_expert=4), max_clusters=4,
             max_iterations=10, min_iterations=10, settle_iterations=5)


def run_variant(variant: str, seeds, quick: bool) -> list[dict]:
    rows = []
    for seed in seeds:
        rows.append(fit_row(seed, variant, **(QUICK if quick else {})))
        r = rows[-1]
        print(f"{variant} seed {seed}: oracle {r['oracle_ari']:.3f} ARI {r['ari']:.3f} "
              f"({r['num_clusters']} clusters, {r['seconds']:.1f} s)", flush=True)
    return rows


def decide(rows: dict) -> dict:
    """The pre-registered rule (module docstring) applied to `{variant: rows}`."""
    within = {v: sum(r["within_tolerance"] for r in rows[v]) for v in VARIANTS}
    lower = sum(new["ari"] < old["ari"] - TOLERANCE
                for new, old in zip(rows["lbfgs"], rows["optax"], strict=True))
    clauses = {"at_least_as_many_within_tolerance": within["lbfgs"] >= within["optax"],
               "at_most_one_lower": lower <= MAX_LOWER}
    return {"within_tolerance": within, "lbfgs_lower_seeds": lower,
            "seconds": {v: sum(r["seconds"] for r in rows[v]) for v in VARIANTS},
            "same_ari_seeds": sum(abs(a["ari"] - b["ari"]) < 1e-9
                                  for a, b in zip(rows["lbfgs"], rows["optax"], strict=True)),
            "clauses": clauses, "keep_lbfgs": all(clauses.values())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eleventh", action="store_true", help="the held-out set, 220-239")
    parser.add_argument("--twelfth", action="store_true", help="the held-out set, 240-259")
    parser.add_argument("--quick", action="store_true", help="one small seed (smoke test)")
    parser.add_argument("--variant", choices=VARIANTS, help="run one optimiser only")
    parser.add_argument("--seeds", nargs="*", type=int, default=None)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.variant:  # a child process: one optimiser, rows to --out
        seeds = args.seeds if args.seeds is not None else ELEVENTH_SEEDS
        rows = run_variant(args.variant, seeds, args.quick)
        Path(args.out).write_text(json.dumps(rows, allow_nan=False))
        return 0
    if args.eleventh + args.twelfth + args.quick != 1:
        parser.error("give --eleventh, --twelfth or --quick (one of them)")
    name = "_eleventh" if args.eleventh else "_twelfth" if args.twelfth else "_quick"
    out_path = Path(args.out or Path(__file__).parent / "results" / f"heldout_refit{name}.json")
    seeds = ELEVENTH_SEEDS if args.eleventh else TWELFTH_SEEDS if args.twelfth else (100,)
    # Both optimisers at once, one process each (their ARIs do not depend on the load; their
    # wall times, reported but not part of the rule, do).
    parts = {v: out_path.with_suffix(f".{v}.part") for v in VARIANTS}
    children = [subprocess.Popen([sys.executable, __file__, "--variant", v, "--out",
                                  str(parts[v]), "--seeds", *map(str, seeds)]
                                 + (["--quick"] if args.quick else [])) for v in VARIANTS]
    if any(child.wait() for child in children):
        print("a variant failed", file=sys.stderr)
        return 1
    rows = {v: json.loads(parts[v].read_text()) for v in VARIANTS}
    for part in parts.values():
        part.unlink()
    decision = decide(rows)
    print(json.dumps(decision))
    out = {"seeds": list(seeds), "tolerance": TOLERANCE,
           "held_out": args.eleventh or args.twelfth,
           "quick": args.quick, "decision": decision, "rows": rows}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
