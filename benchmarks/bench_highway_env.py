"""Benchmark: behaviour clustering of highway-env drivers, end to end (issue 10).

1. Generation throughput: the same episodes with 1 and with 2 simulator processes
   (`run_episodes(..., workers=w)`), steps per second.
2. Per evaluation seed (`SEEDS`, 601-610: fixed on 2026-12-25 before any was run, for the
   masked no-op actions (`Abstraction.estimate_mdp(no_ops="mask")`, `TabularMDP.action_mask`);
   501-510 were fixed the same way, earlier that day, for the tied no-op transitions
   (`no_ops="tie"`), developed on seeds 0-3; the set before it, 401-410, was fixed the same
   way for the lapse likelihood and run once without the tying; 301-310 (2026-12-24) for the
   pooled transition estimate, the speed^2 feature and the keep-right drivers; 101-103 were
   run on earlier versions): record fresh data, `generate_highway(seed, (20, 20, 10),
   exploration=100)` (its own MDP estimate), fit single-reward MaxEnt and the DP mixture by
   EM (`bcirl.demo.HIGHWAY_EM`, the demo's budget and lapse; MaxEnt and the predictions use
   the same lapse) on it, then score both on held-out demonstrations of the same seed's
   simulator (`generate_highway(seed + 10000, (10, 10, 5), exploration=0)`, scored under the
   training MDP). Reported: clusters, ARI over all and over aggressive vs evasive (training
   fit and held-out prediction), where the *neither* drivers went, the aggressive and evasive
   clusters' speed and headway weights, log-likelihoods (training and held-out), and first-
   and second-call EM wall time (the second seed's fit reuses the compiled programs).
3. SVI on the first seed's data (`fit_svi` from the EM fit, with the EM budget's truncation
   and prior sd and SVI's own DP concentration, 1), wall time and ARI.

`--lapses 0 0.02` fits every seed's one data set under each lapse (MaxEnt, EM, predictions
alike): a paired comparison of the likelihoods on the same drivers. `--no-ops tie` keeps the
no-op actions as duplicates of IDLE (the estimate of 501-510), `--no-ops separate` estimates
them apart (the estimate before 2026-12-25): the same seeds give the same episodes, so runs
with different `--no-ops` are paired.

    python benchmarks/bench_highway_env.py            # seeds 601-610 (about 25 min here)
    python benchmarks/bench_highway_env.py --seeds 301 302 303 304 305 306 307 308 309 310
    python benchmarks/bench_highway_env.py --seeds 301 302 --no-svi
    python benchmarks/bench_highway_env.py --quick    # a tiny run, no SVI (smoke test)

Writes `benchmarks/results/highway_env.json` (or `--out`) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

from bcirl.demo import HIGHWAY_EM
from bcirl.inference import adjusted_rand_index, fit_em, fit_maxent, fit_svi
from bcirl.inference.prediction import predict_clusters
from bcirl.tasks.highway import BEHAVIOURS, SimulatorConfig, generate_highway, run_episodes
from bcirl.tasks.highway.abstraction import NO_OPS

SEEDS = tuple(range(601, 611))   # chosen before the first run (see the docstring)
HELD_OUT = 10_000         # held-out data of seed s: seed s + HELD_OUT


def throughput(config: SimulatorConfig, episodes: int, workers_list=(1, 2)) -> list[dict]:
    drivers = [BEHAVIOURS[i % 3] for i in range(episodes)]
    rows = []
    for workers in workers_list:
        run = run_episodes(drivers, seed=7, config=config, workers=workers)
        rows.append({"workers": workers, "steps": int(run.steps.sum()),
                     "seconds": round(run.seconds, 2),
                     "steps_per_second": round(run.steps_per_second, 1)})
    return rows


def _cluster_of(labels, assignments, behaviour: int) -> int:
    return int(np.bincount(assignments[labels == behaviour]).argmax())


def run_seed(seed: int, config: SimulatorConfig, per_behaviour, held_out, exploration,
             em_kw, workers: int = 2, lapses=None, no_ops: str = "mask") -> list[dict]:
    """One row per lapse (default: `em_kw`'s), all on the seed's one data set."""
    data = generate_highway(seed, per_behaviour, exploration, config, workers=workers,
                            no_ops=no_ops)
    test = generate_highway(seed + HELD_OUT, held_out, 0, config, workers=workers,
                            no_ops=no_ops)
    lapses = [em_kw.get("lapse", 0.0)] if lapses is None else lapses
    return [fit_seed(seed, data, test, dict(em_kw, lapse=lapse)) for lapse in lapses]


def fit_seed(seed: int, data, test, em_kw) -> dict:
    args = (data.mdp, data.features, data.demos)
    lapse = em_kw.get("lapse", 0.0)
    maxent = fit_maxent(*args, lapse=lapse)
    start = time.perf_counter()
    em = fit_em(jax.random.key(seed), *args, **em_kw)
    em_s = time.perf_counter() - start
    pair = [BEHAVIOURS.index("aggressive"), BEHAVIOURS.index("evasive")]
    labels, two = data.labels, np.isin(data.labels, pair)
    agg = _cluster_of(labels, em.assignments, 0)
    eva = _cluster_of(labels, em.assignments, 1)
    mix = predict_clusters(data.mdp, data.features, test.demos, em.weights, em.mixing,
                           allow_impossible=True, lapse=lapse)
    one = predict_clusters(data.mdp, data.features, test.demos, maxent.weights, [1.0],
                           allow_impossible=True, lapse=lapse)
    t_two = np.isin(test.labels, pair)
    neither = em.responsibilities[labels == 2]
    names = list(data.features.names)
    return {
        "seed": seed, "lapse": lapse, "demos": data.demos.num_demos,
        "held_out": test.demos.num_demos,
        "num_clusters": em.num_clusters,
        "cluster_sizes": np.bincount(em.assignments, minlength=em.num_clusters).tolist(),
        "members": [np.bincount(labels[em.assignments == k], minlength=len(BEHAVIOURS)).tolist()
                    for k in range(em.num_clusters)],
        "ari": adjusted_rand_index(labels, em.assignments),
        "ari_aggressive_evasive": adjusted_rand_index(labels[two], em.assignments[two]),
        "held_out_ari_aggressive_evasive": adjusted_rand_index(test.labels[t_two],
                                                               mix["assignments"][t_two]),
        "neither_membership_of_the_two_big": float(neither[:, [agg, eva]].sum(1).mean())
        if agg != eva else None,
        "aggressive_weights": dict(zip(names, em.weights[agg].tolist(), strict=True)),
        "evasive_weights": dict(zip(names, em.weights[eva].tolist(), strict=True)),
        "log_likelihood": {"maxent": maxent.log_likelihood, "em": em.log_likelihood},
        "held_out_log_likelihood": {"maxent": float(one["log_likelihood"].sum()),
                                    "em": float(mix["log_likelihood"].sum())},
        "em_seconds": round(em_s, 2),
        "generation": {k: data.report[k] for k in ("steps", "seconds", "steps_per_second",
                                                   "demonstration_crashes",
                                                   "outside_neighbourhood")},
        "_data": data, "_em": em,
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help=f"evaluation seeds (default {SEEDS[0]}-{SEEDS[-1]})")
    parser.add_argument("--lapses", type=float, nargs="+", default=None,
                        help="fit each seed's data under each of these likelihood lapses "
                             "(default the demo's, HIGHWAY_EM['lapse'])")
    parser.add_argument("--no-svi", action="store_true", help="skip the SVI row")
    parser.add_argument("--no-ops", choices=NO_OPS, default="mask",
                        help="the no-op actions: unavailable (mask, default), duplicates of "
                             "IDLE (tie, the estimate of seeds 501-510) or estimated apart "
                             "(separate, before 2026-12-25)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                             "highway_env.json"))
    args = parser.parse_args(argv)
    if args.quick:
        config, seeds, per, held, explore = SimulatorConfig(duration=4), SEEDS[:1], (2, 2, 1), \
            (1, 1, 1), 2
        em_kw = dict(HIGHWAY_EM, max_clusters=2, restarts=1, max_iterations=2,
                     min_iterations=2, settle_iterations=1)
        svi_kw = None  # the smoke test skips SVI (its compilation alone would double it)
        episodes, workers = 3, 1
    else:
        config, seeds, per, held, explore = SimulatorConfig(), SEEDS, (20, 20, 10), \
            (10, 10, 5), 100
        em_kw, svi_kw, episodes, workers = HIGHWAY_EM, {}, 12, 2
    if args.seeds is not None:
        if any(s < 0 for s in args.seeds):
            parser.error(f"--seeds must be whole numbers >= 0, got {args.seeds}")
        seeds = tuple(args.seeds)
    if args.lapses is not None and any(not 0.0 <= x < 1.0 for x in args.lapses):
        parser.error(f"--lapses must be probabilities in [0, 1), got {args.lapses}")
    if args.no_svi:
        svi_kw = None
    speed = throughput(config, episodes, (1, 2) if workers == 2 else (1,))
    rows = [row for s in seeds
            for row in run_seed(s, config, per, held, explore, em_kw, workers, args.lapses,
                                args.no_ops)]
    first = rows[0]
    svi_row = None
    if svi_kw is not None:
        start = time.perf_counter()
        svi = fit_svi(jax.random.key(0), first["_data"].mdp, first["_data"].features,
                      first["_data"].demos, max_clusters=HIGHWAY_EM["max_clusters"],
                      prior_scale=HIGHWAY_EM["prior_scale"], init=first["_em"],
                      lapse=first["lapse"], **svi_kw)
        svi_row = {"seed": first["seed"], "seconds": round(time.perf_counter() - start, 2),
                   "num_clusters": svi.num_clusters,
                   "ari": adjusted_rand_index(first["_data"].labels, svi.assignments)}
    for row in rows:
        row.pop("_data"), row.pop("_em")
    result = {"benchmark": "highway_env", "quick": args.quick, "duration": config.duration,
              "no_ops": args.no_ops,
              "em_settings": em_kw, "throughput": speed, "rows": rows, "svi": svi_row,
              "machine": f"{platform.machine()}, {jax.device_count()} {jax.default_backend()} "
                         f"device(s), Python {sys.version.split()[0]}"}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    for s in speed:
        print(f"generation, {s['workers']} worker(s): {s['steps']} steps in {s['seconds']} s "
              f"= {s['steps_per_second']} steps/s")
    print(f"{'seed':>5s} {'lapse':>6s} {'K':>3s} {'ARI':>6s} {'ARI a/e':>8s} {'held a/e':>9s} "
          f"{'LL maxent':>10s} {'LL em':>9s} {'held maxent':>12s} {'held em':>9s} {'EM s':>6s}")
    for r in rows:
        print(f"{r['seed']:5d} {r['lapse']:6.3f} {r['num_clusters']:3d} {r['ari']:6.3f} "
              f"{r['ari_aggressive_evasive']:8.3f} {r['held_out_ari_aggressive_evasive']:9.3f} "
              f"{r['log_likelihood']['maxent']:10.1f} {r['log_likelihood']['em']:9.1f} "
              f"{r['held_out_log_likelihood']['maxent']:12.1f} "
              f"{r['held_out_log_likelihood']['em']:9.1f} {r['em_seconds']:6.1f}")
    if svi_row is not None:
        print(f"SVI (seed {svi_row['seed']}): {svi_row['num_clusters']} clusters, ARI "
              f"{svi_row['ari']:.3f}, {svi_row['seconds']} s")
    return result


if __name__ == "__main__":
    main()
