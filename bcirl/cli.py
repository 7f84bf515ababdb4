"""The `bcirl` command line: fit, predict, demo, ltl, tasks.

Exit status 0: done. 2: a user error (bad arguments or files, inconsistent data, an unusable
`--out`, a fit that diverged), reported in one line on stderr. 1: a bug, with a traceback.
Outputs are written atomically (`bcirl.outputs`) as strict JSON (no NaN).
"""

from __future__ import annotations

import argparse
import inspect
import os
import shutil
import sys
import time

import numpy as np

from bcirl.argtypes import number as _number
from bcirl.argtypes import seed as _seed
from bcirl.inference._em_refits import REFIT_OPTIMIZERS
from bcirl.inference._laplace import OCCAM_CURVATURES
from bcirl.inference.methods import METHODS
from bcirl.models import InputError
from bcirl.outputs import check_output, staged_output, write_json

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, `bcirl fit: error: ... (see bcirl
    fit --help)`, exit 2; `add_subparsers` makes the sub-commands' parsers of this class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} "
                     f"(see {self.prog} --help)\n")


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


#: `fit` options that only some methods take: default None, refused (exit 2) for the others
#: (flags such as --allow-impossible: default False, refused when set)
_METHOD_OPTIONS = ("max_clusters", "alpha", "l2", "max_iterations", "restarts", "refine_rounds",
                   "occam", "refit", "prior_scale", "temperature", "temperature_scale",
                   "lapse", "num_chains", "num_warmup", "num_samples", "partition",
                   "proposal_scale", "allow_impossible")


def _default(method, name: str):
    """The default of option `name` in `method.fit`'s signature."""
    return inspect.signature(method.fit).parameters[name].default


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _fit_usage_error(args) -> str | None:
    """The inputs `fit` reads depend on `--method` (argparse cannot require them): an input
    of the other kind, or a missing one, is a usage error (the latter in argparse's words)."""
    method = METHODS[args.method]
    wanted = ("trajectories",) if method.data == "trajectories" else ("mdp", "demos")
    for name in ("mdp", "demos", "trajectories"):
        if name not in wanted and getattr(args, name) is not None:
            return (f"{_option(name)} is not an input of --method {args.method}, which reads "
                    f"{' and '.join(_option(w) for w in wanted)}")
    missing = [_option(name) for name in wanted if getattr(args, name) is None]
    return f"the following arguments are required: {', '.join(missing)}" if missing else None


def _cmd_fit(args) -> int:
    import jax

    from bcirl.models import load_demos, load_mdp

    method = METHODS[args.method]
    refused = [name for name in _METHOD_OPTIONS if name not in method.options
               and getattr(args, name) is not None and getattr(args, name) is not False]
    if refused:  # an option the method would silently ignore
        takers = [m for m, entry in METHODS.items() if refused[0] in entry.options]
        raise InputError(f"{_option(refused[0])} is not an option of --method "
                         f"{args.method} (it applies to: {', '.join(takers) or 'none'})")
    if method.data == "trajectories":
        from bcirl.trajectory_command import fit_trajectories

        return fit_trajectories(args, method)
    check_output(args.out, "fit")  # before the data is read and the fit run
    mdp, features = load_mdp(args.mdp)
    demos, _labels = load_demos(args.demos)  # labels are for evaluation only, never fitted
    demos.check_mdp(mdp, allow_impossible=args.allow_impossible)
    # Options left at None take the method's own defaults.
    options = {name: getattr(args, name) for name in method.options
               if getattr(args, name, None) is not None}
    notes = {}
    if "max_clusters" in method.options:  # the library caps it too, with a warning
        requested = options.get("max_clusters", _default(method, "max_clusters"))
        if isinstance(requested, int) and requested > demos.num_demos:
            notes["max_clusters_requested"] = requested
            options["max_clusters"] = demos.num_demos
            print(f"bcirl fit: note: --max-clusters {requested} capped to "
                  f"{demos.num_demos}, the number of demonstrations", file=sys.stderr)
    start = time.perf_counter()
    result = method.fit(jax.random.key(args.seed), mdp, features, demos, **options)
    runtime = time.perf_counter() - start
    result.check_finite()
    summary = {**result.summary(), **notes, "runtime_s": runtime, "seed": args.seed}
    with staged_output(args.out, "fit") as folder:
        write_json(os.path.join(folder, "summary.json"), summary)
        # predict needs the model the fit was made on
        shutil.copyfile(args.mdp, os.path.join(folder, "mdp.npz"))
        if result.posterior is not None:
            result.to_arviz().to_netcdf(os.path.join(folder, "posterior.nc"))
    print(f"{args.method}: {summary['num_clusters']} cluster(s), log-likelihood "
          f"{summary['log_likelihood']:.3f}, {runtime:.2f} s -> {args.out}/summary.json")
    return 0


def _read_posterior(path: str, num_clusters: int):
    """The draws of `posterior.nc` (`PosteriorDraws`), checked against the summary's K."""
    import arviz

    from bcirl.inference.prediction import posterior_draws

    try:
        tree = arviz.from_netcdf(path)
    except Exception as err:  # netCDF/HDF5 raise many kinds; all mean "not a posterior file"
        raise InputError(f"{path} is not a readable posterior (netCDF): "
                         f"{type(err).__name__}") from None
    draws = posterior_draws(tree)
    if draws.weights.shape[1] != num_clusters:
        raise InputError(f"{path} has {draws.weights.shape[1]} cluster(s) but summary.json has "
                         f"{num_clusters}; the fit folder is inconsistent")
    return draws


def _log_mean_exp(x: np.ndarray) -> np.ndarray:
    """`(N,)` `log mean_m exp(x[m])` of `(M, N)`."""
    from scipy.special import logsumexp

    return logsumexp(x, axis=0) - np.log(len(x))


def _cmd_predict(args) -> int:
    import jax

    from bcirl.inference.prediction import posterior_draws, predict_behaviours, prediction_model
    from bcirl.inference.results import load_summary
    from bcirl.models import load_demos, load_mdp

    check_output(args.out, "predict")
    summary_path = os.path.join(args.fit, "summary.json")
    if not os.path.isfile(summary_path):
        raise InputError(f"no fit found: {summary_path} does not exist (run `bcirl fit` first)")
    if not os.path.exists(os.path.join(args.fit, "mdp.npz")):
        from bcirl.models.jsonio import read_json

        fitted = read_json(summary_path)
        trajectory_methods = [name for name, m in METHODS.items() if m.data != "tabular"]
        if isinstance(fitted, dict) and fitted.get("method") in trajectory_methods:
            raise InputError(f"{args.fit} holds a --method {fitted['method']} fit of "
                             f"continuous trajectories; bcirl predict takes tabular fits only")
    mdp, features = load_mdp(os.path.join(args.fit, "mdp.npz"))
    summary = load_summary(summary_path, features)
    demos, _ = load_demos(args.demos)
    demos.check_mdp(mdp, allow_impossible=args.allow_impossible)
    posterior_path = os.path.join(args.fit, "posterior.nc")
    if os.path.isfile(posterior_path):
        draws = _read_posterior(posterior_path, summary["weights"].shape[0])
    elif summary.get("temperature_scale") is not None:
        # its draws carry the temperatures; a point estimate would score all at T0
        raise InputError(f"{args.fit} holds a fit that inferred its temperature "
                         f"(--temperature-scale) but no posterior.nc, whose draws prediction "
                         f"needs")
    else:
        draws = posterior_draws((summary["weights"], summary["mixing"]))
    model = prediction_model(summary)
    pred = predict_behaviours(jax.random.key(args.seed), mdp, features, demos, draws, model,
                              allow_impossible=args.allow_impossible)
    prediction = {name: getattr(pred, name) for name in (
        "responsibilities", "assignments", "log_likelihood", "cluster_log_likelihood")}
    prediction["inference"] = pred.inference
    if pred.interval is None:
        prediction["interval"] = None
        prediction["interval_note"] = (f"point estimate ({summary.get('method', 'fit')}, no "
                                       f"posterior.nc): no credible intervals")
    else:
        prediction["interval"] = list(pred.interval)
        prediction["responsibilities_low"] = pred.responsibilities_low
        prediction["responsibilities_high"] = pred.responsibilities_high
    if pred.new_behaviour_probability is not None:
        prediction["new_behaviour_probability"] = pred.new_behaviour_probability
        if pred.interval is not None:
            prediction["new_behaviour_low"] = pred.new_behaviour_low
            prediction["new_behaviour_high"] = pred.new_behaviour_high
        ev = pred.evidence
        if ev.log_evidence.ndim == 2:  # one per draw (an inferred temperature): per demo,
            # the evidence averaged over the draws, the smallest ESS, the largest error
            ev = ev._replace(log_evidence=_log_mean_exp(ev.log_evidence), ess=ev.ess.min(0),
                             relative_se=ev.relative_se.max(0))
        prediction["new_behaviour_log_evidence"] = ev.log_evidence
        prediction["new_behaviour_evidence_ess"] = ev.ess
        prediction["new_behaviour_evidence_relative_se"] = ev.relative_se
    for name, value in prediction.items():
        if isinstance(value, np.ndarray) and not np.all(np.isfinite(value)):
            raise InputError(f"the prediction produced non-finite {name}: the fit's weights "
                             f"(largest |w| {np.max(np.abs(draws.weights)):.3g}) are too "
                             f"large for this MDP; nothing was written")
    with staged_output(args.out, "predict") as folder:
        write_json(os.path.join(folder, "prediction.json"), prediction)
    print(f"predicted {len(prediction['assignments'])} demonstration(s) "
          f"({pred.inference}) -> {args.out}/prediction.json")
    return 0


def _cmd_demo(args) -> int:
    from bcirl.demo import run_demo

    return run_demo(args.out, args.task)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bcirl", description=__doc__.splitlines()[0])
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache (also: "
                             "BCIRL_NO_CACHE=1; folder: BCIRL_CACHE_DIR)")
    sub = parser.add_subparsers(dest="command", required=True)

    fit = sub.add_parser("fit", help="fit a reward model to demonstrations")
    fit.add_argument("--mdp", help="mdp.npz (see README: file formats); the tabular methods")
    fit.add_argument("--demos", help="demos.npz; the tabular methods")
    fit.add_argument("--trajectories", help="trajectories.npz (see README: file formats); "
                                            "--method trajectory")
    fit.add_argument("--method", required=True, choices=list(METHODS),
                     help="; ".join(f"{name}: {m.description}" for name, m in METHODS.items()))
    fit.add_argument("--max-clusters", type=_number(True, 1, 10**6),
                     help="truncation / number of clusters (em, svi, nuts), in [1, 1e6], "
                          "capped at the number of demonstrations (default 10)")
    fit.add_argument("--alpha", type=_number(False, 0, 1e6, open_low=True),
                     help="DP concentration (em, svi, nuts), in (0, 1e6] (default 1)")
    fit.add_argument("--l2", type=_number(False, 0, 1e6),
                     help="Gaussian prior precision (maxent, trajectory), in [0, 1e6] "
                          "(default 0)")
    fit.add_argument("--max-iterations", type=_number(True, 1, 10**5), default=None,
                     help="optimiser steps (maxent, default 200; trajectory, default 100) or "
                          "EM iterations before EM's 10 settling ones (em, default 100), in "
                          "[1, 100000]")
    fit.add_argument("--partition", choices=["laplace", "importance"],
                     help="the partition function of --method trajectory: the Laplace "
                          "expansion around each demonstration (default) or importance "
                          "sampling (1000 perturbations per demonstration; --seed)")
    fit.add_argument("--proposal-scale", type=_number(False, 0, 1e6, open_low=True),
                     help="sd of the perturbations of --partition importance, in (0, 1e6] "
                          "(default 1)")
    fit.add_argument("--restarts", type=_number(True, 1, 1024), default=None,
                     help="EM restarts, the best kept (em), in [1, 1024] (default 4)")
    fit.add_argument("--refine-rounds", type=_number(True, 0, 100), default=None,
                     help="rounds of greedy refinement of EM's clustering under its own "
                          "objective (em; for svi and nuts, of their EM start), in [0, 100]; "
                          "0 turns it off (default 3)")
    fit.add_argument("--occam", choices=OCCAM_CURVATURES, default=None,
                     help="the Occam factor of the Laplace evidence EM's moves and refinement "
                          "maximise (em; for svi and nuts, of their EM start): the empirical "
                          "Fisher (default) or the exact Hessian of each cluster's "
                          "log-likelihood (slower at many features)")
    fit.add_argument("--refit", choices=REFIT_OPTIMIZERS, default=None,
                     help="the optimiser of EM's L-BFGS refits (em; for svi and nuts, of their "
                          "EM start): optax's with a zoom line search (default) or bcirl's "
                          "one-evaluation-site L-BFGS, which compiles a fit about 30%% faster "
                          "and can reach another partition")
    fit.add_argument("--prior-scale", type=_number(False, 0, 1e6, open_low=True),
                     help="sd of the Gaussian prior over each cluster's weights (em, svi, "
                          "bayes, nuts), in (0, 1e6] (default 1)")
    fit.add_argument("--temperature", type=_number(False, 0, 1e6, open_low=True),
                     help="demonstrator temperature (em, svi, bayes, nuts), in (0, 1e6] "
                          "(default 1)")
    fit.add_argument("--temperature-scale", type=_number(False, 0, 100, open_low=True),
                     help="infer the temperature (bayes, nuts): the log-normal prior's sd of "
                          "log T, its median --temperature; the data identify weights / T "
                          "only, so the priors decide the split; in (0, 100] (default: the "
                          "temperature is fixed)")
    fit.add_argument("--lapse", type=_number(False, 0, 1, open_high=True),
                     help="probability that a demonstrated step is a uniformly random action, "
                          "the epsilon-Boltzmann likelihood (maxent, em, svi, bayes, nuts), in "
                          "[0, 1) (default 0)")
    fit.add_argument("--num-chains", type=_number(True, 1, 256),
                     help="NUTS chains, side by side (bayes, nuts), in [1, 256] (default 4)")
    fit.add_argument("--num-warmup", type=_number(True, 0, 10**5),
                     help="NUTS warmup iterations per chain (bayes, nuts), in [0, 100000] "
                          "(default 500)")
    fit.add_argument("--num-samples", type=_number(True, 1, 10**5),
                     help="NUTS draws kept per chain (bayes, nuts), in [1, 100000] "
                          "(default 500)")
    fit.add_argument("--seed", type=_seed, default=0,
                     help="PRNG seed, in [0, 2^32 - 1] (default 0)")
    fit.add_argument("--allow-impossible", action="store_true",
                     help="accept demonstrations with moves of probability 0 under the MDP "
                          "(refused by default)")
    fit.add_argument("--out", required=True, help="output directory")
    fit.set_defaults(run=_cmd_fit, usage_error=_fit_usage_error, parser=fit)

    predict = sub.add_parser("predict", help="cluster membership and likelihood of new demos")
    predict.add_argument("--fit", required=True, help="directory written by `bcirl fit`")
    predict.add_argument("--demos", required=True)
    predict.add_argument("--allow-impossible", action="store_true",
                         help="accept demonstrations with moves of probability 0 under the MDP "
                              "(refused by default)")
    predict.add_argument("--seed", type=_seed, default=0,
                         help="PRNG seed of the new-behaviour evidence's importance sampler, "
                              "in [0, 2^32 - 1] (default 0)")
    predict.add_argument("--out", required=True)
    predict.set_defaults(run=_cmd_predict)

    demo = sub.add_parser("demo", help="run the main example on the embedded data")
    demo.add_argument("--task", choices=["highway", "gridworld"], default="highway",
                      help="highway: cluster highway-env drivers (MaxEnt vs DP-mixture EM); "
                           "gridworld: MaxEnt vs margin IRL on a colour gridworld")
    demo.add_argument("--out", default="bcirl-demo", help="output directory")
    demo.set_defaults(run=_cmd_demo)

    from bcirl import ltl_command

    ltl = sub.add_parser("ltl", help="LTL-accelerated actor-critic on a gridworld")
    ltl_command.add_arguments(ltl)
    ltl.set_defaults(run=ltl_command.run)

    from bcirl import highway_command

    tasks = sub.add_parser("tasks", help="make data sets").add_subparsers(dest="task",
                                                                          required=True)
    highway = tasks.add_parser("highway", help="highway-env drivers").add_subparsers(
        dest="action", required=True)
    generate = highway.add_parser("generate", help="record demonstrations and the MDP")
    highway_command.add_arguments(generate)
    generate.set_defaults(run=highway_command.run)

    from bcirl import trajectory_command

    crossing = tasks.add_parser("crossing", help="continuous crossing scenes").add_subparsers(
        dest="action", required=True)
    generate = crossing.add_parser("generate", help="draw scenes and soft-optimal "
                                                    "demonstrations into trajectories.npz")
    trajectory_command.add_generate_arguments(generate)
    generate.set_defaults(run=trajectory_command.generate)
    return parser


def _command_name(args: argparse.Namespace) -> str:
    """`bcirl tasks crossing generate`: the sub-commands as typed, as argparse's own usage
    errors name them (not just `bcirl tasks`)."""
    parts = [args.command]
    if args.command == "tasks":  # the one command with sub-commands (`demo`'s task is an
        # argument, defaulted when not typed)
        parts += [getattr(args, "task", None), getattr(args, "action", None)]
    return " ".join(["bcirl", *(p for p in parts if p)])


def main(argv: list[str] | None = None) -> int:
    """Run `bcirl` with `argv` (default: the process arguments); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        problem = getattr(args, "usage_error", lambda _: None)(args)
        if problem:
            args.parser.error(problem)
    except SystemExit as done:  # --help (0) or a usage error, already printed in one line
        return done.code if isinstance(done.code, int) else 2
    _enable_compilation_cache(args)
    try:
        return int(args.run(args) or 0)
    except (InputError, OSError) as err:  # OSError: an output folder that cannot be written
        message = " ".join(str(err).split())  # one line, whatever the message holds
        print(f"{_command_name(args)}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
