"""The `bcirl` command line: fit, predict, demo, ltl.

User errors (bad files, bad arguments, inconsistent data) exit with status 2 and one line on
stderr; tracebacks are for bugs only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

import numpy as np

from bcirl.inference.methods import METHODS
from bcirl.models import InputError

__all__ = ["main", "build_parser"]


def _enable_compilation_cache(args) -> None:
    """Turn on JAX's persistent compilation cache, so a second `bcirl` run on data of similar
    shapes loads its programs instead of compiling them. Off with `--no-cache` or
    `BCIRL_NO_CACHE=1`; the folder is `$BCIRL_CACHE_DIR`, else `$XDG_CACHE_HOME/bcirl/jax`,
    else `~/.cache/bcirl/jax`."""
    if getattr(args, "no_cache", False) or os.environ.get("BCIRL_NO_CACHE", "") not in ("", "0"):
        return
    folder = os.environ.get("BCIRL_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "bcirl", "jax")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return  # an unusable cache folder only costs speed
    import jax

    jax.config.update("jax_compilation_cache_dir", folder)
    # Cache every program: a fit is many small programs that each compile in well under 1 s.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


SEED_MAX = 2**32 - 1


def _seed(text: str) -> int:
    """argparse `type=` of every `--seed`: an integer in [0, 2^32 - 1]. `jax.random.key`
    folds other seeds onto these (2^32 gives the key of 0, -1 that of 2^32 - 1), which would
    repeat a run silently, and overflows beyond 64 bits."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, {SEED_MAX}], "
                                         f"got {text!r:.40}")
    return value


def _cmd_fit(args) -> int:
    import jax

    from bcirl.models import load_demos, load_mdp

    if args.max_clusters < 1:
        raise InputError(f"--max-clusters must be >= 1, got {args.max_clusters}")
    if args.alpha <= 0:
        raise InputError(f"--alpha must be > 0, got {args.alpha}")
    mdp, features = load_mdp(args.mdp)
    demos, _labels = load_demos(args.demos)  # labels are for evaluation only, never fitted
    demos.check_mdp(mdp)
    method = METHODS[args.method]
    options = {name: getattr(args, name) for name in method.options}
    start = time.perf_counter()
    result = method.fit(jax.random.key(args.seed), mdp, features, demos, **options)
    runtime = time.perf_counter() - start
    summary = result.summary()
    summary["runtime_s"] = runtime
    summary["seed"] = args.seed
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    # predict needs the model the fit was made on
    shutil.copyfile(args.mdp, os.path.join(args.out, "mdp.npz"))
    if result.posterior is not None:
        result.to_arviz().to_netcdf(os.path.join(args.out, "posterior.nc"))
    print(f"{args.method}: {summary['num_clusters']} cluster(s), log-likelihood "
          f"{summary['log_likelihood']:.3f}, {runtime:.2f} s -> {args.out}/summary.json")
    return 0


def _cmd_predict(args) -> int:
    from bcirl.inference.prediction import predict_clusters
    from bcirl.models import load_demos, load_mdp

    summary_path = os.path.join(args.fit, "summary.json")
    if not os.path.exists(summary_path):
        raise InputError(f"no fit found: {summary_path} does not exist (run `bcirl fit` first)")
    with open(summary_path) as f:
        summary = json.load(f)
    mdp, features = load_mdp(os.path.join(args.fit, "mdp.npz"))
    demos, _ = load_demos(args.demos)
    demos.check_mdp(mdp)
    prediction = predict_clusters(mdp, features, demos, np.asarray(summary["weights"]),
                                  np.asarray(summary["mixing"]))
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "prediction.json"), "w") as f:
        json.dump({name: value.tolist() for name, value in prediction.items()}, f, indent=1)
    print(f"predicted {len(prediction['assignments'])} demonstration(s) -> "
          f"{args.out}/prediction.json")
    return 0


def _cmd_demo(args) -> int:
    from bcirl.demo import run_demo

    return run_demo(args.out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bcirl", description=__doc__.splitlines()[0])
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache (also: "
                             "BCIRL_NO_CACHE=1; folder: BCIRL_CACHE_DIR)")
    sub = parser.add_subparsers(dest="command", required=True)

    fit = sub.add_parser("fit", help="fit a reward model to demonstrations")
    fit.add_argument("--mdp", required=True, help="mdp.npz (see README: file formats)")
    fit.add_argument("--demos", required=True, help="demos.npz")
    fit.add_argument("--method", required=True, choices=list(METHODS),
                     help="; ".join(f"{name}: {m.description}" for name, m in METHODS.items()))
    fit.add_argument("--max-clusters", type=int, default=10,
                     help="truncation / number of clusters for mixtures (default 10)")
    fit.add_argument("--alpha", type=float, default=1.0, help="DP concentration (default 1)")
    fit.add_argument("--l2", type=float, default=0.0, help="Gaussian prior precision (maxent)")
    fit.add_argument("--max-iterations", type=int, default=200)
    fit.add_argument("--seed", type=_seed, default=0)
    fit.add_argument("--out", required=True, help="output directory")
    fit.set_defaults(run=_cmd_fit)

    predict = sub.add_parser("predict", help="cluster membership and likelihood of new demos")
    predict.add_argument("--fit", required=True, help="directory written by `bcirl fit`")
    predict.add_argument("--demos", required=True)
    predict.add_argument("--out", required=True)
    predict.set_defaults(run=_cmd_predict)

    demo = sub.add_parser("demo", help="run the main example on the embedded data")
    demo.add_argument("--out", default="bcirl-demo", help="output directory")
    demo.set_defaults(run=_cmd_demo)

    from bcirl import ltl_command

    ltl = sub.add_parser("ltl", help="LTL-accelerated actor-critic on a gridworld")
    ltl_command.add_arguments(ltl)
    ltl.set_defaults(run=ltl_command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _enable_compilation_cache(args)
    try:
        return int(args.run(args) or 0)
    except InputError as err:
        print(f"bcirl {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # unwritable output directory and the like
        print(f"bcirl {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
