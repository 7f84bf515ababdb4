"""Reward-machine baselines on the Office world, side by side under one budget.

Learners (`bcirl.rm_comparison.LEARNERS`): cross-product Q-learning, Q-learning with
counterfactual experience (CRM), the actor-critic without a prior, with the reach-avoid prior
as critic initialisation, and with it as reward shaping. Each trains 16 runs on each of the
four Office tasks (`bcirl.tasks.office_world.TASKS`) for the same number of environment steps
per task, and its greedy policy is scored exactly every `--eval-every` steps (discounted
return from the start / optimal return, discount 0.9).

Reported per learner: steps until the normalised greedy return first reaches 0.9, per task
and for the mean over the four tasks (run i of every task together), median and 5 / 95 %
over the 16 runs (order statistics, `inverted_cdf`; `null` where a run never reached it:
the share of runs that did is given too).

Evaluation key: `EVAL_KEY` (2026), the same for every learner and task, split into the 16
runs; it was fixed before the first run. Development used keys 0, 5 and 11.

Usage:
    python benchmarks/bench_office.py [--quick] [--out benchmarks/results/office.json]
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

from bcirl.rm_comparison import AC_CONFIG, LEARNERS, run_learner, steps_to_90
from bcirl.tasks.office_world import TASKS, office_task

EVAL_KEY = 2026


def _quantiles(steps: np.ndarray) -> dict:
    q = np.quantile(steps, [0.05, 0.5, 0.95], method="inverted_cdf")
    as_json = [None if not np.isfinite(x) else float(x) for x in q]
    return dict(p5=as_json[0], median=as_json[1], p95=as_json[2],
                reached=float(np.isfinite(steps).mean()),
                per_run=[None if not np.isfinite(x) else float(x) for x in steps])


def run(tasks: list[str], learners: list[str], budget: int, seeds: int,
        eval_every: int) -> dict:
    built = {name: office_task(name) for name in tasks}
    out = {}
    for learner in learners:
        start = time.perf_counter()
        curves, per_task = [], {}
        for name, task in built.items():
            curve = run_learner(learner, task, jax.random.key(EVAL_KEY), budget=budget,
                                seeds=seeds, eval_every=eval_every)
            curves.append(curve)
            per_task[name] = _quantiles(steps_to_90(curve))
        mean = curves[0]._replace(normalised=np.mean([c.normalised for c in curves], axis=0))
        out[learner] = dict(all_tasks=_quantiles(steps_to_90(mean)), tasks=per_task,
                            final_mean_normalised=float(mean.normalised[:, -1].mean()),
                            budget_steps=int(curves[0].steps[-1]),
                            seconds=time.perf_counter() - start)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="coffee only, 4 runs, CRM and the prior actor-critic (smoke)")
    parser.add_argument("--learners", default=",".join(LEARNERS),
                        help="comma-separated subset of " + ",".join(LEARNERS))
    parser.add_argument("--budget", type=int, default=200_000, help="steps per task and run")
    parser.add_argument("--eval-every", type=int, default=4_096)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "office.json"))
    args = parser.parse_args(argv)
    tasks = ["coffee"] if args.quick else list(TASKS)
    budget = 16_384 if args.quick else args.budget
    learners = ["crm", "ac_init"] if args.quick else args.learners.split(",")
    unknown = sorted(set(learners) - set(LEARNERS))
    if unknown:
        parser.error(f"unknown learner {unknown[0]!r}; choose from {','.join(LEARNERS)}")
    seeds = 4 if args.quick else 16
    eval_every = 1_024 if args.quick else args.eval_every
    start = time.perf_counter()
    rows = run(tasks, learners, budget, seeds, eval_every)
    result = dict(
        benchmark="office", quick=args.quick, tasks={t: TASKS[t] for t in tasks},
        eval_key=EVAL_KEY, runs=seeds, budget_steps_per_task=budget, eval_every=eval_every,
        discount=0.9, actor_critic=AC_CONFIG, python=sys.version.split()[0],
        machine=platform.machine(), seconds=time.perf_counter() - start, learners=rows)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")

    def fmt(x):
        return "never" if x is None else f"{x:,.0f}"

    print(f"steps to 90% of the optimal return (greedy), {seeds} runs, key {EVAL_KEY}, "
          f"budget {budget:,} steps per task")
    print(f"{'learner':<12} {'median':>9} {'5%':>9} {'95%':>9} {'reached':>8} "
          + " ".join(f"{t:>9}" for t in tasks) + f" {'seconds':>8}")
    for learner, row in rows.items():
        a = row["all_tasks"]
        print(f"{learner:<12} {fmt(a['median']):>9} {fmt(a['p5']):>9} {fmt(a['p95']):>9} "
              f"{a['reached']:>8.2f} "
              + " ".join(f"{fmt(row['tasks'][t]['median']):>9}" for t in tasks)
              + f" {row['seconds']:>8.1f}")
    print(f"wrote {out} ({result['seconds']:.0f} s)")
    return result


if __name__ == "__main__":
    main()
