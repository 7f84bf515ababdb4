"""Benchmark: behaviour clustering wall time (EM and SVI), and what `vmap` over clusters buys.

Data: the Choi & Kim block gridworld with 3 experts (weights `3 * N(0, 1)` per block),
horizon 30 (the tests use 60, see tests/test_em.py), 20 demonstrations per expert (N = 60),
truncation K = 10; S = 64 (8x8 grid, 2x2 blocks, D = 16) and S = 4096 (64x64 grid, 8x8
blocks, D = 64).

For each size:

- `fit_em` (non-parametric, CRP) and `fit_svi` (AutoNormal after the annealed MAP phase,
  `init="anneal"`: SVI alone; the default also starts SVI from an EM fit, adding that fit and
  a second SVI run) end to end: the first call (compilation included) and a second call
  with another key (compiled code cached); the found number of clusters and the ARI against
  the experts, and the oracle ARI (demonstrations classified by the true rewards);
- one EM iteration's clustering work, the `(N, K)` E-step matrix plus `inner_steps` Adam
  steps of the responsibility-weighted M-step, done (a) for all K clusters at once with `vmap`
  (as the fits do) and (b) by a Python loop over the K clusters, each a jitted single-cluster
  log-likelihood and single-cluster Adam steps (what a loop of single-reward fits does); the
  ratio is (b) / (a), medians over repeats.

At S = 4096 the fits run one restart, 30 EM iterations with a merge test every 5 (its Occam
factors need K * D = 640 forward-mode passes), and shorter SVI phases (all stated in the
output), so the run stays in minutes. A second large world (S = 1024: 32x32 with 4x4 blocks,
D = 64, four behaviours, horizon 40) runs with the same budget.

    python benchmarks/bench_clustering.py            # S = 64 and S = 4096
    python benchmarks/bench_clustering.py --quick    # tiny sizes (smoke test)
    python benchmarks/bench_clustering.py --small-only   # only S = 64 (clustering_small.json)

Writes `benchmarks/results/clustering.json` (or `--out`) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bcirl.inference import adjusted_rand_index, fit_em, fit_svi
from bcirl.inference._em_seed import fit_weights
from bcirl.inference.base import make_problem
from bcirl.models import log_likelihood
from bcirl.models.mixture import cluster_log_likelihoods, cluster_responsibilities
from bcirl.tasks import block_gridworld

TARGET_EM_S64_S = 3.0   # issue 8: the S = 64 DP fit, second call
TARGET_LARGE_S = 60.0   # issue 8: the large worlds, within 0.05 of the oracle ARI
SCALE = 3.0


def oracle_ari(task, demos, labels) -> float:
    """The ARI of the demonstrations classified by the true rewards (each to its most likely
    expert): how separable the behaviours are at all, a ceiling no fit can beat by much."""
    true_ll = cluster_log_likelihoods(task.mdp, task.features, demos,
                                      jnp.asarray(task.true_weights))
    return adjusted_rand_index(labels, np.argmax(np.asarray(true_ll), axis=1))


def problem(size: int, block: int, per_expert: int, horizon: int, seed: int = 0,
            experts: int = 3):
    task = block_gridworld(jax.random.key(seed), experts, size=size, block=block,
                           reward_scale=SCALE, horizon=horizon)
    demos, labels = task.labelled_demonstrations(jax.random.key(1000 + seed), per_expert)
    return task, demos, labels


def overlap_components(task, demos, labels) -> dict:
    """How much the data can tell apart at all: the connected components of the graph that
    links two demonstrations when they visit a common feature (block).

    Demonstrations of different components visit no common block; their rewards are tied only
    through the values of blocks they could have reached (the soft-Bellman likelihood of a
    step depends on those), a weak tie, so with several components the oracle ARI of the true
    rewards, which are known everywhere, is hard to reach for a fit from these
    demonstrations. State-only features are assumed (action 0's features are read).
    Also reported: the components of each expert's own demonstrations (links within an
    expert only), which a fit must join through the conflicts with the other experts.
    """
    from scipy.sparse.csgraph import connected_components

    phi = np.asarray(task.features.values)[:, 0, :] != 0          # (S, D) state features
    states, lengths = np.asarray(demos.states), np.asarray(demos.lengths)
    visited = np.stack([phi[states[i, :lengths[i]]].any(axis=0) for i in range(len(lengths))])
    linked = (visited.astype(int) @ visited.T.astype(int)) > 0
    labels = np.asarray(labels)
    per_expert = [int(connected_components(linked[np.ix_(labels == e, labels == e)])[0])
                  for e in np.unique(labels)]
    return {"components": int(connected_components(linked)[0]),
            "expert_components": per_expert,
            "features_per_demo": float(visited.sum(axis=1).mean())}


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def time_fits(task, demos, labels, *, truncation, em_kw, svi_kw) -> dict:
    """EM and SVI, first and second call; where EM runs its default refinement, also EM
    alone (`em_alone`, `refine_rounds=0`)."""
    out = {}
    fits = [("em", fit_em, em_kw), ("svi", fit_svi, svi_kw)]
    if "refine_rounds" not in em_kw:
        fits.insert(1, ("em_alone", fit_em, dict(em_kw, refine_rounds=0)))
    for name, fit, kw in fits:
        args = (task.mdp, task.features, demos)
        _, first = _timed(fit, jax.random.key(0), *args, max_clusters=truncation,
                          prior_scale=SCALE, **kw)
        result, second = _timed(fit, jax.random.key(1), *args, max_clusters=truncation,
                                prior_scale=SCALE, **kw)
        out[name] = {"first_call_s": first, "seconds": second, "settings": kw,
                     "num_clusters": result.num_clusters,
                     "ari": adjusted_rand_index(labels, result.assignments),
                     "log_likelihood": result.log_likelihood}
    return out


def time_iteration(task, demos, *, truncation: int, inner_steps: int, repeats: int) -> dict:
    """One E-step matrix + M-step: all clusters with vmap vs a Python loop over clusters."""
    mdp, features = task.mdp, task.features
    d, n = features.num_features, demos.num_demos
    weights = 0.1 * jax.random.normal(jax.random.key(2), (truncation, d))
    resp = jax.nn.softmax(jax.random.normal(jax.random.key(3), (n, truncation)), axis=1)
    active = jnp.ones(truncation, bool)
    opt = optax.adam(0.1)
    unpadded = make_problem(mdp, features, demos, bucket=False)

    @jax.jit
    def batched(w, r):
        loglik = cluster_log_likelihoods(mdp, features, demos, w)
        resp = cluster_responsibilities(jnp.log(r.mean(axis=0)), loglik)
        w, _ = fit_weights(w, jax.vmap(opt.init)(w), resp, active, unpadded,
                           optimizer=opt, steps=inner_steps, prior_mean=0.0,
                           prior_scale=SCALE, temperature=1.0, lapse=0.0)
        return w, resp

    @jax.jit
    def single_ll(w):
        return log_likelihood(mdp, features.reward(w), demos)

    @jax.jit
    def single_fit(w, r_col):
        def loss(v):
            return -(jnp.sum(r_col * log_likelihood(mdp, features.reward(v), demos))
                     - jnp.sum(v**2) / (2 * SCALE**2))

        def body(carry, _):
            v, s = carry
            updates, s = opt.update(jax.grad(loss)(v), s, v)
            return (v + updates, s), None

        (v, _), _ = jax.lax.scan(body, (w, opt.init(w)), None, length=inner_steps)
        return v

    def looped(w, r):
        loglik = jnp.stack([single_ll(w[k]) for k in range(truncation)], axis=1)
        resp = cluster_responsibilities(jnp.log(r.mean(axis=0)), loglik)
        return jnp.stack([single_fit(w[k], resp[:, k]) for k in range(truncation)]), resp

    results = {}
    for name, fn in (("vmap", batched), ("python_loop", looped)):
        jax.block_until_ready(fn(weights, resp))  # compile
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(fn(weights, resp))
            times.append(time.perf_counter() - start)
        results[name] = float(np.median(times))
    wb, _ = batched(weights, resp)
    wl, _ = looped(weights, resp)
    results["max_abs_diff"] = float(jnp.max(jnp.abs(wb - wl)))
    results["ratio"] = results["python_loop"] / results["vmap"]
    results["inner_steps"] = inner_steps
    return results


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"
                                                / "clustering.json"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--small-only", action="store_true",
                        help="only the S = 64 world (writes results/clustering_small.json "
                             "unless --out is given)")
    args = parser.parse_args(argv)
    if args.small_only and args.out == parser.get_default("out"):
        args.out = str(Path(__file__).parent / "results" / "clustering_small.json")
    if args.quick:
        # A 4x4 world with short runs: every code path, little compilation (the small EM
        # problem of the other smoke tests, tests/conftest.py SMALL_EM).
        sizes = [dict(size=4, block=2, per_expert=4, horizon=8, truncation=4,
                      em_kw=dict(restarts=2, max_iterations=10, min_iterations=10,
                                 settle_iterations=5, refine_rounds=0),
                      svi_kw=dict(init="anneal", num_steps=40, vi_steps=20, restarts=2,
                                  num_samples=5))]
        args.repeats = min(args.repeats, 2)
    else:
        sizes = [dict(size=8, block=2, per_expert=20, horizon=30, truncation=10,
                      em_kw={}, svi_kw=dict(init="anneal")),
                 dict(size=64, block=8, per_expert=20, horizon=30, truncation=10,
                      em_kw=dict(restarts=1, max_iterations=30, min_iterations=30,
                                 merge_every=5, refine_rounds=0),
                      svi_kw=dict(init="anneal", num_steps=600, vi_steps=200,
                                  restarts=2, num_samples=20)),
                 # A second large world: 32x32, 4x4 blocks (D = 64), four behaviours. The
                 # large worlds run without refinement (the budget: its rounds would cost
                 # more than EM's 30 iterations there; not measured).
                 dict(size=32, block=4, per_expert=20, horizon=40, truncation=10, experts=4,
                      em_kw=dict(restarts=1, max_iterations=30, min_iterations=30,
                                 merge_every=5, refine_rounds=0),
                      svi_kw=dict(init="anneal", num_steps=600, vi_steps=200,
                                  restarts=2, num_samples=20))]
    if args.small_only:
        sizes = sizes[:1]
    rows = []
    for spec in sizes:
        task, demos, labels = problem(spec["size"], spec["block"], spec["per_expert"],
                                      spec["horizon"], experts=spec.get("experts", 3))
        row = {"states": task.mdp.num_states, "features": task.features.num_features,
               "experts": spec.get("experts", 3),
               "demos": demos.num_demos, "horizon": spec["horizon"],
               "truncation": spec["truncation"]}
        # How separable the behaviours are at all.
        row["oracle_ari"] = oracle_ari(task, demos, labels)
        row["overlap"] = overlap_components(task, demos, labels)
        row["iteration"] = time_iteration(task, demos, truncation=spec["truncation"],
                                          inner_steps=5, repeats=args.repeats)
        row.update(time_fits(task, demos, labels, truncation=spec["truncation"],
                             em_kw=spec["em_kw"], svi_kw=spec["svi_kw"]))
        rows.append(row)
        it = row["iteration"]
        print(f"S={row['states']:5d} D={row['features']:3d} N={row['demos']} "
              f"K={row['truncation']} oracle ARI {row['oracle_ari']:.2f} "
              f"({row['overlap']['components']} overlap components): "
              f"EM {row['em']['seconds']:.1f}s "
              f"(first {row['em']['first_call_s']:.1f}s, {row['em']['num_clusters']} clusters, "
              f"ARI {row['em']['ari']:.2f}) | SVI {row['svi']['seconds']:.1f}s "
              f"(first {row['svi']['first_call_s']:.1f}s, {row['svi']['num_clusters']} "
              f"clusters, ARI {row['svi']['ari']:.2f}) | iteration vmap {it['vmap'] * 1e3:.1f}"
              f" ms vs loop {it['python_loop'] * 1e3:.1f} ms = {it['ratio']:.1f}x", flush=True)
    out = {"quick": args.quick, "rows": rows, "target_em_s64_s": TARGET_EM_S64_S,
           "command": " ".join(["python", "benchmarks/bench_clustering.py",
                                 *(sys.argv[1:] if argv is None else argv)]),
           "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                       "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}}
    if not args.quick:
        out["em_s64_under_target"] = rows[0]["em"]["seconds"] < TARGET_EM_S64_S
        if "em_alone" in rows[0]:
            out["em_alone_s64_under_target"] = rows[0]["em_alone"]["seconds"] < TARGET_EM_S64_S
        out["large_worlds_met"] = [
            bool(r["em"]["seconds"] < TARGET_LARGE_S and r["em"]["ari"] >= r["oracle_ari"] - 0.05)
            for r in rows[1:]]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
