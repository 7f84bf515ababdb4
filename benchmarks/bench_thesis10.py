"""The thesis experiment at its original size: the 10 x 10 grid (`ltl_layout.thesis_grid_10`),
`F(r1 & F(r2 & F r3)) & G !o`, +10 / -5, the tabular actor-critic with and without the
reach-avoid prior (critic initialisation), 16 runs to a fixed budget of environment steps.

Reported: steps to a 90% rolling success rate (median, 5 / 95 % over the runs, order
statistics; `null` for runs that never reached it) for both learners, and for the learner
without the prior the success rate it reached within the budget (mean of the last 4 updates'
rolling rate, per run, and the best rolling rate seen). Also the exact success probability of
a uniformly random policy within the 100-step episodes and the optimal path length.

Evaluation key: `EVAL_KEY` (2027), fixed before the first run; the 8 x 8 results in the README
used keys 0-3.

Usage:
    python benchmarks/bench_thesis10.py [--quick] [--steps N] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bcirl import experiments
from bcirl.inference import actor_critic as ac
from bcirl.tasks import ltl_gridworld as env_lib
from bcirl.tasks.ltl_experiment import build_experiment
from bcirl.tasks.ltl_layout import THESIS_SPEC, thesis_grid_10

EVAL_KEY = 2027


def _quantiles(steps) -> dict:
    steps = np.asarray([np.inf if s is None else s for s in steps], float)
    q = np.quantile(steps, [0.05, 0.5, 0.95], method="inverted_cdf")
    return {k: (float(v) if np.isfinite(v) else None) for k, v in zip(("p5", "median", "p95"),
                                                                       q, strict=True)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 runs, 200k steps (smoke)")
    parser.add_argument("--steps", type=int, default=5_000_000, help="steps per run")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                             "thesis10.json"))
    args = parser.parse_args(argv)
    seeds, steps = (4, 200_000) if args.quick else (16, args.steps)
    experiment = build_experiment(THESIS_SPEC, thesis_grid_10())
    config = experiments.actor_critic_config(experiment, steps=steps, seeds=seeds)
    start = time.perf_counter()
    results = experiments.compare(jax.random.key(EVAL_KEY), experiment, config)
    seconds = time.perf_counter() - start
    summary = experiments.summarise(results)
    num_obs, num_actions = int(experiment.env.num_observations), int(experiment.env.num_actions)
    uniform = jnp.full((num_obs, num_actions), 1.0 / num_actions)
    random_success = float(env_lib.success_probability(experiment.params, uniform))
    layout = experiment.layout
    start_q = experiment.dfa.step(experiment.dfa.initial,
                                  int(experiment.labels[layout.start_index]))
    best = float(env_lib.optimal_values(experiment.params, experiment.discount)[
        start_q, layout.start_index])
    moves = 1 + round(math.log(best / 10.0) / math.log(experiment.discount))
    out = dict(benchmark="thesis10", quick=args.quick, spec=THESIS_SPEC, grid="10x10",
               eval_key=EVAL_KEY, runs=seeds, steps_per_run=int(config.num_updates
                                                               * config.steps_per_update),
               discount=experiment.discount, random_policy_success=random_success,
               optimal_moves=moves, seconds=seconds, python=sys.version.split()[0],
               machine=platform.machine(), learners={})
    for name, res in results.items():
        rate = ac.rolling_success_rate(jax.tree.map(np.asarray, res.metrics), 4)
        row = summary[name]
        out["learners"][name] = dict(
            steps_to_90=_quantiles(row["steps_to_threshold"]), reached=row["reached"],
            per_run=row["steps_to_threshold"],
            final_success_rate=rate[:, -4:].mean(axis=1).tolist(),
            best_success_rate=rate.max(axis=1).tolist())
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"10x10 thesis grid, {seeds} runs x {out['steps_per_run']:,} steps, key {EVAL_KEY} "
          f"({seconds:.0f} s); random policy succeeds with p = {random_success:.2e}; optimal "
          f"path {moves} moves")
    for name, row in out["learners"].items():
        q = row["steps_to_90"]
        final = np.asarray(row["final_success_rate"])
        print(f"{name:>9}: steps to 90% median {q['median']}, 5% {q['p5']}, 95% {q['p95']}; "
              f"reached {row['reached']}/{seeds}; final success rate mean {final.mean():.3f} "
              f"(min {final.min():.3f}, max {final.max():.3f})")
    return out


if __name__ == "__main__":
    main()
