"""`bcirl tasks highway generate`: record highway-env demonstrations and the abstraction's
MDP into `DIR/mdp.npz`, `DIR/demos.npz` (with `labels`, `label_names`), `DIR/tracks.npz`
(the demonstrations' road positions and speeds, for pictures) and `DIR/report.json` (how
the data was made)."""

from __future__ import annotations

import argparse
import os

import numpy as np

from bcirl.argtypes import number, seed

__all__ = ["add_arguments", "run", "split_episodes"]


def split_episodes(episodes: int) -> tuple[int, int, int]:
    """`episodes` demonstrations split 2 : 2 : 1 over aggressive, evasive, neither (the
    remainder goes to the first groups)."""
    base, extra = divmod(episodes, 5)
    counts = [2 * base, 2 * base, base]
    for i in range(extra):
        counts[i % 3] += 1
    return tuple(counts)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `bcirl tasks highway generate`."""
    parser.add_argument("--episodes", type=number(True, 1, 100_000), default=50,
                        help="demonstrations, split 2:2:1 over aggressive, evasive, neither, "
                             "in [1, 100000] (default 50)")
    parser.add_argument("--exploration", type=number(True, 0, 1_000_000), default=None,
                        help="exploring episodes for the transition estimate (default: twice "
                             "--episodes)")
    parser.add_argument("--duration", type=number(True, 1, 1000), default=20,
                        help="steps per episode (1 s each), the MDP's horizon (default 20)")
    parser.add_argument("--workers", type=number(True, 1, 64), default=min(2, os.cpu_count() or 1),
                        help="simulator processes (default: 2, or 1 on one core)")
    parser.add_argument("--seed", type=seed, default=0,
                        help="seed, in [0, 2^32 - 1]; the same seed gives the same data")
    parser.add_argument("--out", required=True, help="output directory")


def run(args) -> int:
    from bcirl.models import save_mdp
    from bcirl.outputs import check_output, staged_output, write_json
    from bcirl.tasks.highway import SimulatorConfig, generate_highway

    check_output(args.out, "tasks highway generate")
    exploration = 2 * args.episodes if args.exploration is None else args.exploration
    data = generate_highway(args.seed, split_episodes(args.episodes), exploration,
                            SimulatorConfig(duration=args.duration), workers=args.workers,
                            progress=True)
    with staged_output(args.out, "tasks highway generate") as folder:
        save_mdp(os.path.join(folder, "mdp.npz"), data.mdp, data.features)
        data.demos.save(os.path.join(folder, "demos.npz"), data.labels, data.label_names)
        write_json(os.path.join(folder, "report.json"), data.report)
        np.savez(os.path.join(folder, "tracks.npz"), **data.tracks())
    r = data.report
    print(f"{r['demonstrations']} demonstrations ({', '.join(f'{n} {b}' for n, b in zip(
        split_episodes(args.episodes), data.label_names, strict=True))}) and "
          f"{r['exploration']} exploring episodes: {r['steps']} steps in {r['seconds']:.1f} s "
          f"({r['steps_per_second']:.1f} steps/s, {r['workers']} worker(s)); "
          f"{r['demonstration_crashes']} demonstration crashes; {r['states']} states, "
          f"{r['pairs_observed']} (state, action) pairs observed")
    print(f"written {args.out}/mdp.npz, demos.npz, tracks.npz, report.json")
    return 0
