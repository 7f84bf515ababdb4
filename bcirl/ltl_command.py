"""`bcirl ltl`: an LTL-accelerated actor-critic on a labelled gridworld, with and without the
heuristic value prior (Rajasekaran, part II).

    bcirl ltl --spec "F(r1 & F(r2 & F r3)) & G !o" [--grid FILE] [--steps N] [--seeds K]
              --out DIR

writes `DIR/curves.json` and `DIR/curves.png` and prints the environment steps to 90%
success of each variant. `--grid FILE` is a JSON layout (see `bcirl.tasks.ltl_layout`);
without it the thesis grid is used. This module only parses, calls `bcirl.experiments` and
serialises.
"""

from __future__ import annotations

import argparse
import os

import jax

from bcirl import experiments
from bcirl.argtypes import number, seed
from bcirl.models import InputError
from bcirl.outputs import check_output, staged_output, write_json
from bcirl.plots import plot_curves
from bcirl.tasks.ltl_experiment import build_experiment
from bcirl.tasks.ltl_layout import THESIS_SPEC, load_layout, thesis_grid

__all__ = ["add_arguments", "run"]

# Range checks at parse time, one line each. The learner counts environment steps in int32
# (2^31 - 1); seeds and environments are vmapped, their product sets the memory.
MAX_STEPS = 10**9
MAX_SEEDS = 1024
MAX_ENVS = 4096


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `ltl` command's arguments to `parser`."""
    parser.add_argument("--spec", default=THESIS_SPEC,
                        help=f"LTLf specification (default: {THESIS_SPEC!r})")
    parser.add_argument("--grid", default=None, metavar="FILE",
                        help="grid layout JSON: {shape, start, regions {atom: [[r, c], ...]}, "
                             "slip?, max_steps?} (default: the thesis grid)")
    parser.add_argument("--steps", type=number(True, 1, MAX_STEPS), default=1_000_000, metavar="N",
                        help=f"environment steps per seed and variant, in [1, {MAX_STEPS:.0e}] "
                             "(default 1000000)")
    parser.add_argument("--seeds", type=number(True, 1, MAX_SEEDS), default=16, metavar="K",
                        help=f"independent seeds per variant, in [1, {MAX_SEEDS}] (default 16)")
    parser.add_argument("--envs", type=number(True, 1, MAX_ENVS), default=64,
                        help=f"environments per seed, in [1, {MAX_ENVS}] (default 64)")
    parser.add_argument("--network", choices=("tabular", "mlp"), default="tabular")
    parser.add_argument("--prior-mode", choices=("init", "shaping"), default="init",
                        help="critic initialisation (init) or potential-based shaping")
    parser.add_argument("--seed", type=seed, default=0, help="PRNG seed, in [0, 2^32 - 1]")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")


def run(args: argparse.Namespace) -> int:
    """Run the comparison; write `curves.json` and `curves.png`; print steps to 90% success.

    Raises:
        InputError: bad specification, grid file or numbers (the CLI prints it, exit 2).
    """
    if args.steps < 1 or args.seeds < 1 or args.envs < 1:
        raise InputError("--steps, --seeds and --envs must be >= 1")
    layout = load_layout(args.grid) if args.grid else thesis_grid()
    experiment = build_experiment(args.spec, layout)
    config = experiments.actor_critic_config(experiment, steps=args.steps, seeds=args.seeds,
                                             envs=args.envs, network=args.network,
                                             prior=args.prior_mode)
    check_output(args.out, "ltl")  # before the runs, which take minutes
    results = experiments.compare(jax.random.key(args.seed), experiment, config)
    summary = experiments.summarise(results)
    ratio = experiments.speedup(summary)
    record = {"spec": args.spec, "grid": {"shape": list(layout.shape),
                                          "start": list(layout.start),
                                          "regions": {a: [list(c) for c in cells]
                                                      for a, cells in layout.regions.items()},
                                          "slip": layout.slip, "max_steps": layout.max_steps},
              "automaton_states": experiment.dfa.num_states,
              "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
              "threshold": 0.9, "variants": summary, "speedup_median": ratio}
    with staged_output(args.out, "ltl") as folder:  # strict JSON, written atomically
        write_json(os.path.join(folder, "curves.json"), record)
        plot_curves(summary, os.path.join(folder, "curves.png"), title=args.spec)
    for name in experiments.VARIANTS:
        s = summary[name]
        median = s["median_steps_to_threshold"]
        text = (f"{median:,.0f}" if median is not None
                else f"> {config.num_updates * config.steps_per_update:,}")
        print(f"{name:>8}: median env steps to 90% success {text} "
              f"({s['reached']}/{s['seeds']} seeds reached it)")
    if ratio is not None:
        print(f"speed-up with the prior: {ratio:.1f}x")
    return 0
