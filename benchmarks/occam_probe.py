"""Probe: would an exact-Hessian Occam factor make EM's objective prefer the true partition?

A diagnosis on held-out block-world seeds already run (not an evaluation). `fit_em`'s Laplace
evidence charges each cluster `0.5 log det(I + s^2 F)` with F the empirical Fisher (the sum of
the per-demonstration gradient outer products at the cluster's MAP). For EM's partition and
the true one of each seed (data and fit as `heldout_clustering.py`), every group's MAP is
refitted on its hard members (100 L-BFGS iterations from the prior mean) and the hard
partition is scored twice, with F and with the exact Hessian H of the group's negative
log-likelihood (`jax.hessian`), each plus the group's log-likelihood, log prior and Ewens
term. Reported: truth minus EM under each; positive means that score prefers the truth.

    python benchmarks/occam_probe.py 151 163 166 169 167 115 150 162 173 175 112 121
    python benchmarks/occam_probe.py --quick    # one small seed (smoke test)

Writes `benchmarks/results/occam_probe.json` (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import sys
from math import lgamma, log
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from bcirl.inference import adjusted_rand_index
from bcirl.inference._em_refits import refit_one
from bcirl.inference._em_step import EMConfig
from bcirl.inference._laplace import (
    demo_gradients,
    demo_log_likelihood,
    fisher_curvature,
    hessian_curvature,
    occam_log_det,
)
from bcirl.inference.base import make_problem
from bcirl.models.mixture import log_gaussian_prior

sys.path.insert(0, str(Path(__file__).parent))
from heldout_clustering import SCALE, seed_fit  # noqa: E402


def hard_scores(problem, labels: np.ndarray, config: EMConfig) -> dict:
    """`{"fisher": ..., "exact": ...}`: the hard partition `labels (N,)`'s Laplace evidence
    with the empirical-Fisher and with the exact-Hessian Occam factor."""
    ll_of, t = demo_log_likelihood(problem, config.temperature, config.lapse), config.temperature
    d, s2 = problem.features.num_features, config.prior_scale**2
    out = {"fisher": 0.0, "exact": 0.0}
    for g in np.unique(labels):
        members = np.zeros(problem.demo_mask.shape[0], np.float32)
        members[: labels.size] = labels == g
        r = jnp.asarray(members)
        w = refit_one(jnp.full(d, config.prior_mean), r, problem, config)
        prior = float(log_gaussian_prior(w, config.prior_mean, config.prior_scale))
        fit = (float(jnp.sum(r * ll_of(w))) + prior + log(config.alpha)
               + lgamma(int((labels == g).sum())))
        one = jnp.array([True])
        grads = demo_gradients(problem, w[None], t, config.lapse, one)
        fisher = fisher_curvature(r[:, None], grads)
        hessian = hessian_curvature(problem, w[None], r[:, None], one, t, config.lapse)
        # The fits' log-determinants (the Hessian's from clamped eigenvalues).
        out["fisher"] += fit - 0.5 * float(occam_log_det(fisher, s2, exact=False)[0])
        out["exact"] += fit - 0.5 * float(occam_log_det(hessian, s2, exact=True)[0])
    return out


def probe(seed: int, **kw) -> dict:
    task, demos, labels, oracle, fit, _ = seed_fit(seed, **kw)
    problem = make_problem(task.mdp, task.features, demos)
    config = EMConfig(alpha=1.0, prior_scale=SCALE, merge_steps=100,
                      num_slots=kw.get("max_clusters", 10))
    em = np.unique(np.asarray(fit.assignments), return_inverse=True)[1]
    truth, found = (hard_scores(problem, np.asarray(p), config) for p in (labels, em))
    return {"seed": seed, "oracle_ari": oracle, "em_ari": adjusted_rand_index(labels, em),
            "em_clusters": int(em.max()) + 1,
            "truth_minus_em_fisher": truth["fisher"] - found["fisher"],
            "truth_minus_em_exact": truth["exact"] - found["exact"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="*", type=int, help="held-out seeds already run")
    parser.add_argument("--quick", action="store_true", help="one small seed (smoke test)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"
                                                / "occam_probe.json"))
    args = parser.parse_args(argv)
    if args.quick:  # the small EM problem of the smoke tests (tests/conftest.py SMALL_EM)
        rows = [probe(100, size=4, horizon=8, per_expert=4, max_clusters=4,
                      max_iterations=10, min_iterations=10, settle_iterations=5)]
    else:
        if not args.seeds:
            parser.error("name the seeds")
        rows = []
        for seed in args.seeds:
            rows.append(probe(seed))
            r = rows[-1]
            print(f"seed {seed}: EM ARI {r['em_ari']:.3f} ({r['em_clusters']} clusters), truth "
                  f"minus EM: Fisher {r['truth_minus_em_fisher']:+.2f}, exact Hessian "
                  f"{r['truth_minus_em_exact']:+.2f}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"quick": args.quick, "rows": rows}, indent=1,
                                         allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
