"""Continuous trajectories on the command line: `bcirl fit --trajectories F --method
trajectory` (fit, called by `bcirl.cli`) and `bcirl tasks crossing generate` (draw crossing
scenes and soft-optimal demonstrations into `DIR/trajectories.npz`)."""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from bcirl.argtypes import number, seed

__all__ = ["fit_trajectories", "add_generate_arguments", "generate"]


def fit_trajectories(args, method) -> int:
    """`bcirl fit --trajectories F --method NAME`: fit, then write `DIR/summary.json`
    atomically; the options the method takes and the user gave are passed to it."""
    import jax

    from bcirl.models import load_trajectories
    from bcirl.outputs import check_output, staged_output, write_json

    check_output(args.out, "fit")  # before the data is read and the fit run
    data = load_trajectories(args.trajectories)  # true_weights / labels: never fitted
    options = {name: getattr(args, name) for name in method.options
               if getattr(args, name, None) is not None}
    start = time.perf_counter()
    result = method.fit(jax.random.key(args.seed), data, **options)
    runtime = time.perf_counter() - start
    result.check_finite()
    summary = {**result.summary(), "runtime_s": runtime, "seed": args.seed,
               "num_demos": data.num_demos, "horizon": data.scenes.horizon}
    if data.scenes.length is not None:  # padded trajectories: each one's steps
        summary["lengths"] = np.asarray(data.scenes.length).tolist()
    with staged_output(args.out, "fit") as folder:
        write_json(os.path.join(folder, "summary.json"), summary)
    weights = ", ".join(f"{name} {w:.3g}" for name, w in zip(
        summary["feature_names"], summary["weights"][0], strict=True))
    print(f"{args.method} ({summary['partition']}): weights {weights}; log-likelihood "
          f"{summary['log_likelihood']:.3f}, {'converged' if summary['converged'] else 'not '
          'converged'}, {runtime:.2f} s -> {args.out}/summary.json")
    return 0


def add_generate_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `bcirl tasks crossing generate`."""
    parser.add_argument("--scenes", type=number(True, 1, 100_000), default=16,
                        help="scenes, one demonstration each, in [1, 100000] (default 16)")
    parser.add_argument("--agents", type=number(True, 2, 4), default=3,
                        help="agents per scene, the ego included, in [2, 4] (default 3)")
    parser.add_argument("--horizon", type=number(True, 2, 1000), default=50,
                        help="steps of 0.1 s per trajectory, in [2, 1000] (default 50)")
    parser.add_argument("--min-length", type=number(True, 1, 1000), default=None,
                        help="draw each trajectory's length uniformly in [MIN_LENGTH, "
                             "HORIZON] (the file's lengths; default: all HORIZON steps)")
    parser.add_argument("--seed", type=seed, default=0,
                        help="seed, in [0, 2^32 - 1]; the same seed gives the same data")
    parser.add_argument("--out", required=True, help="output directory")


def generate(args) -> int:
    """`bcirl tasks crossing generate`: write `DIR/trajectories.npz` with the demonstrator's
    weights (`bcirl.tasks.crossing.TRUE_WEIGHTS`) as `true_weights`."""
    import jax

    from bcirl.models import InputError, save_trajectories
    from bcirl.outputs import check_output, staged_output
    from bcirl.tasks.crossing import crossing_task

    check_output(args.out, "tasks crossing generate")
    lengths = None
    if args.min_length is not None:
        if args.min_length > args.horizon:
            raise InputError(f"--min-length {args.min_length} exceeds --horizon "
                             f"{args.horizon}")
        # A generator of its own, so the scenes are the seed's full-length ones, cut.
        lengths = np.random.default_rng([args.seed, 1]).integers(
            args.min_length, args.horizon + 1, args.scenes)
    start = time.perf_counter()
    task = crossing_task(jax.random.key(args.seed), args.scenes, num_agents=args.agents,
                         horizon=args.horizon, lengths=lengths)
    seconds = time.perf_counter() - start
    with staged_output(args.out, "tasks crossing generate") as folder:
        save_trajectories(os.path.join(folder, "trajectories.npz"), task.model, task.scenes,
                          task.controls, true_weights=task.weights)
    w = ", ".join(f"{n} {x:g}" for n, x in zip(task.model.features, np.asarray(task.weights),
                                               strict=True))
    steps = (f"{args.horizon} steps" if lengths is None else
             f"{int(lengths.min())}-{int(lengths.max())} steps (padded to {args.horizon})")
    print(f"{args.scenes} crossing scene(s) of {args.agents} agents and {steps}, "
          f"one demonstration each from weights {w}, in {seconds:.1f} s -> "
          f"{args.out}/trajectories.npz")
    return 0
