"""Held-out check of EM's refit optimiser: the one-evaluation-site L-BFGS against optax's.

Every EM move, the final polish and the refinement's scores refit a cluster's reward by
L-BFGS (`_em_moves.refit_one`). Until this change it was `optax.lbfgs` with its zoom line
search, `merge_steps` iterations; it is now `_lbfgs.minimize_lbfgs`, `3 * merge_steps // 2`
evaluations, which compiles the likelihood's gradient once instead of three times (see
`bench_fit_overhead.py` for the compile times). Both reach the same optimum to float32
rounding on single refits (`tests/test_lbfgs.py`), but EM's accept/reject decisions compare
evidences, so a rounding-level difference can change a fit. This script runs the whole
default pipeline (`fit_em` defaults: EM, then the screened refinement with merges; Fisher
Occam factor) on the block world of `heldout_clustering.py` (same data, key = seed,
`max_clusters` 10) under each optimiser, each in its own process (compiled programs are cached
by configuration, not by the refit inside them).

The held-out set, seeds 220-239 (`--eleventh`), is fixed here before any of it is run, with
the rule set down before the run: the new optimiser stays if, on these twenty seeds, (a) it is
within 0.05 of the oracle ARI on at least as many seeds as optax's and (b) on at most one seed
its ARI is more than 0.05 below optax's. Otherwise `refit_one` goes back to `optax.lbfgs`.

    python benchmarks/heldout_refit.py --eleventh   # the held-out set, 220-239
    python benchmarks/heldout_refit.py --quick      # one small seed (smoke test)
    python benchmarks/heldout_refit.py --variant optax --seeds 220 221 --out part.json

Writes `benchmarks/results/heldout_refit_eleventh.json` (or `_quick.json`, or `--out`).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import optax

from bcirl.inference import adjusted_rand_index, fit_em

sys.path.insert(0, str(Path(__file__).parent))
from heldout_clustering import SCALE, TOLERANCE, seed_data  # noqa: E402

ELEVENTH_SEEDS = tuple(range(220, 240))  # fixed 2026-12-22 09:42 UTC before any was run
VARIANTS = ("lbfgs", "optax")
MAX_LOWER = 1  # rule (b)


def optax_refit_one(w0, resp_col, problem, config):
    """The previous `_em_moves.refit_one`: `config.merge_steps` iterations of `optax.lbfgs`
    (zoom line search) on the cluster's responsibility-weighted log-posterior."""
    from bcirl.inference._laplace import demo_log_likelihood
    from bcirl.models.mixture import log_gaussian_prior

    opt = optax.lbfgs()
    ll_of = demo_log_likelihood(problem, config.temperature)

    def loss(w):
        return -(jnp.sum(resp_col * ll_of(w)) + log_gaussian_prior(w, config.prior_mean,
                                                                   config.prior_scale))

    value_and_grad = optax.value_and_grad_from_state(loss)

    def body(carry, _):
        w, s = carry
        value, grad = value_and_grad(w, state=s)
        updates, s = opt.update(grad, s, w, value=value, grad=grad, value_fn=loss)
        return (w + updates, s), None

    (w, _), _ = jax.lax.scan(body, (w0, opt.init(w0)), None, length=config.merge_steps)
    return w


def use_optax_refit() -> None:
    """Swap `optax_refit_one` in wherever `refit_one` is called (this process only)."""
    from bcirl.inference import _em_moves, evidence, refine

    for module in (_em_moves, evidence, refine):
        module.refit_one = optax_refit_one


def fit_row(seed: int, *, data_kw=None, **kw) -> dict:
    task, demos, labels, oracle = seed_data(seed, **(data_kw or {}))
    start = time.perf_counter()
    fit = fit_em(jax.random.key(seed), task.mdp, task.features, demos, alpha=1.0,
                 prior_scale=SCALE, **{"max_clusters": 10, **kw})
    ari = adjusted_rand_index(labels, fit.assignments)
    return {"seed": seed, "oracle_ari": oracle, "ari": ari,
            "within_tolerance": bool(ari >= oracle - TOLERANCE),
            "num_clusters": fit.num_clusters, "score": fit.extras["score"],
            "seconds": time.perf_counter() - start}


QUICK = dict(data_kw=dict(size=4, horizon=8, per_expert=4), max_clusters=4,
             max_iterations=10, min_iterations=10, settle_iterations=5)


def run_variant(variant: str, seeds, quick: bool) -> list[dict]:
    if variant == "optax":
        use_optax_refit()
    rows = []
    for seed in seeds:
        rows.append(fit_row(seed, **(QUICK if quick else {})))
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
    if args.eleventh == args.quick:
        parser.error("give --eleventh or --quick (one of them)")
    name = "_eleventh" if args.eleventh else "_quick"
    out_path = Path(args.out or Path(__file__).parent / "results" / f"heldout_refit{name}.json")
    seeds = ELEVENTH_SEEDS if args.eleventh else (100,)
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
    out = {"seeds": list(seeds), "tolerance": TOLERANCE, "held_out": args.eleventh,
           "quick": args.quick, "decision": decision, "rows": rows}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
