"""Benchmark: NUTS on Bayesian IRL, effective samples per second, against NumPyro's NUTS on a
dense-transition version of the same model (issue 11).

Data: colour gridworlds of S = 100 (10 x 10) and S = 2500 (50 x 50) states, 4 colour regions
(D = 4 indicator features; at S = 100 and 2500 a few cells have none) with known weights,
horizon `--horizon`, N demonstrations sampled from the soft-optimal policy. The model is
`bayesian_irl`: `weights ~ N(0, 3^2 I)`, the finite-horizon soft-Bellman likelihood. Also
the 3-behaviour block world (8 x 8, D = 16, N = 60, horizon 30) under `mixture_irl` with
K = 3 (`mixing ~ Dirichlet(1)`).

Every sampler runs the same chains, warmup and draws, and is called with `jax.random.key(seed)`
(`--seed`: its first call, compilation included) then `seed + 1` (the timed call):

- **bcirl**: `fit_nuts(model="bayes")` (`"mixture"`, `max_clusters=3`), its sparse successor
  lists (one successor per state and action here), one module-level compiled program: the
  second call compiles nothing. Its entry also records `sampling_s`, the sampler's own time
  (`fit_nuts`'s `extras`), and ESS per second of it (`sampling_ess_per_s`).
- **numpyro_dense**: the same model written as a user would with a dense `(S, A, S)`
  transition tensor (backups by `P @ v`), run by `numpyro.infer.MCMC(NUTS(model))`, NumPyro's
  vectorized chains and `init_to_uniform` (the same start rule as `fit_nuts`), a new `MCMC`
  object per call, as a second fit by a user: `MCMC.run` compiles a new program for each.
- **numpyro_dense_warm**: NumPyro's sampling alone: one `MCMC` object (`jit_model_args=True`)
  whose `run` is traced inside one `jax.jit`, compiled by the first call; the second compiles
  nothing. (`run` alone, even with `jit_model_args`, compiles its sampling loop again on every
  call in NumPyro 0.22 without a progress bar: at S = 16, 2 x 20 + 20 draws, 5.4 s of XLA
  compilation in a repeated run of 5.5 s.)
- **numpyro_bcirl_model** (one reward): NumPyro's sampler, warm as above, on bcirl's own
  `bayesian_irl` program (the library's sparse soft-Bellman likelihood) on the bucketed
  problem `fit_nuts` samples, the padding masked out as `fit_nuts` does. Against bcirl's
  `sampling_s` it compares the two samplers on one likelihood; against numpyro_dense_warm,
  the two likelihoods under one sampler.

Mixture draws of every sampler are relabelled the same way (`relabel_draws` by
responsibilities, clusters of 5% of N kept, as `fit_nuts` does) before the ESS.

Before timing, the dense log-likelihoods are checked against the library's at random weights
(`log_likelihood` for one reward, `cluster_log_likelihoods` for the mixture's `(K, D)`;
float32, relative 1e-5), so all samplers target the same posterior. For each:
the wall time of both calls (`first_call_s`, `seconds`), the minimum bulk ESS over the weights
(ArviZ, after the run), ESS per second of the timed call, leapfrog steps (gradient
evaluations) per second: the kept draws' steps over the whole call's time (warmup steps are
not returned by either sampler, so this is a lower bound for both), and the draws' posterior
mean and sd. bcirl's time includes its post-processing (per-draw responsibilities and
log-likelihoods, relabelling, r_hat and ESS, the ArviZ tree); NumPyro's ends at its draws
(its mixture draws are relabelled after the clock stops), which favours NumPyro; the
`ratio_sampling_*` ratios use bcirl's `sampling_s` instead. Ratios bcirl / baseline are of the
timed calls, in one process. At S = 2500 the dense backups cost 31M multiply-adds each, so
every sampler runs 2 chains x 100 warmup x 100 draws there and numpyro_dense runs once (its
first call, with key `seed`, is the timed one; `second_call` false) and numpyro_dense_warm
not at all.

The results record the seed of every key: the data's (`seeds`) and each sampler's (`keys`).
Run without a persistent JAX compilation cache (recorded under `machine`): with one, NumPyro's
recompilations would be cache loads.

    python benchmarks/bench_nuts.py            # S = 100, the mixture, S = 2500
    python benchmarks/bench_nuts.py --rows small   # only S = 100 (also: mixture, large)
    python benchmarks/bench_nuts.py --quick    # tiny sizes (smoke test; no cold NumPyro mixture)
    python benchmarks/bench_nuts.py --rows mixture --mixture 6 10 15   # a smaller mixture world
                                       # (writes results/nuts_mixture_6_10_15.json)

Writes `benchmarks/results/nuts.json` (`--quick`: `benchmarks/results/nuts_quick.json`, so a
smoke run never overwrites the measured results; or `--out`) and prints a table.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import sys
import time
from pathlib import Path

import arviz
import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax.scipy.special import logsumexp
from numpyro.infer import MCMC, NUTS

from bcirl.inference._clustering import default_min_mass
from bcirl.inference.base import make_problem
from bcirl.inference.nuts import fit_nuts
from bcirl.inference.relabel import relabel_draws
from bcirl.models import bayesian_irl, log_likelihood
from bcirl.models.mixture import cluster_log_likelihoods, cluster_responsibilities
from bcirl.tasks import block_gridworld, colour_gridworld

PRIOR_SCALE = 3.0
WEIGHTS = {"red": 2.0, "green": 1.0, "blue": -1.0, "yellow": -2.0}


def task_of(side: int, horizon: int):
    """A `side x side` colour world with four regions (D = 4), one per quadrant-ish band."""
    half = side // 2
    regions = {"red": (0, half, half, side), "green": (half, half, side, side),
               "blue": (half, 0, side, half), "yellow": (0, 0, half // 2 + 1, half)}
    return colour_gridworld(side, side, regions=regions, weights=WEIGHTS, horizon=horizon)


def dense_tensors(task):
    """`(P (S, A, S), phi (S, A, D))` from the sparse successor lists."""
    mdp = task.mdp
    ns, pr = np.asarray(mdp.next_states), np.asarray(mdp.next_probs)
    s, a, k = ns.shape
    dense = np.zeros((s, a, s), np.float32)
    np.add.at(dense, (np.arange(s)[:, None, None], np.arange(a)[None, :, None], ns), pr)
    return jnp.asarray(dense), jnp.asarray(task.features.values, jnp.float32)


def dense_demo_log_likelihoods(P, phi, w, states, actions, lengths):
    """`(N,)` finite-horizon soft-Bellman log-likelihoods (temperature 1, no terminal states)
    with dense backups `q = r + P v`; `states, actions (N, T)`, `lengths (N,)`."""
    horizon = states.shape[1]
    reward = phi @ w

    def backup(v_next, _):
        q = reward + P @ v_next
        v = logsumexp(q, axis=1)
        return v, q - v[:, None]

    _, log_pi = jax.lax.scan(backup, jnp.zeros(P.shape[0], P.dtype), None, length=horizon)
    log_pi = log_pi[::-1]  # log_pi[t] acts with horizon - t steps to go
    steps = jnp.broadcast_to(jnp.arange(horizon), states.shape)
    mask = steps < lengths[:, None]
    return jnp.sum(jnp.where(mask, log_pi[steps, states, actions], 0.0), axis=1)


def dense_log_likelihood(P, phi, w, states, actions, lengths):
    """The summed log-likelihood of `dense_demo_log_likelihoods`."""
    return jnp.sum(dense_demo_log_likelihoods(P, phi, w, states, actions, lengths))


def dense_model(P, phi, states, actions, lengths):
    """One reward, `weights ~ N(0, 3^2 I)` (D,), on dense backups; `P (S, A, S)`,
    `phi (S, A, D)`, `states, actions (N, T)`, `lengths (N,)`."""
    weights = numpyro.sample("weights", dist.Normal(0.0, PRIOR_SCALE).expand([phi.shape[-1]])
                             .to_event(1))
    numpyro.factor("demonstrations", dense_log_likelihood(P, phi, weights, states, actions,
                                                          lengths))


def dense_mixture_model(P, phi, states, actions, lengths, num_clusters):
    """The finite mixture (`mixture_irl`'s prior: Dirichlet(1) mixing, N(0, 3^2) weights) with
    the assignments summed out by logsumexp, on dense backups."""
    mixing = numpyro.sample("mixing", dist.Dirichlet(jnp.ones(num_clusters)))
    with numpyro.plate("clusters", num_clusters):
        weights = numpyro.sample("weights", dist.Normal(0.0, PRIOR_SCALE)
                                 .expand([phi.shape[-1]]).to_event(1))

    loglik = jax.vmap(lambda w: dense_demo_log_likelihoods(P, phi, w, states, actions,
                                                           lengths), out_axes=1)(weights)
    numpyro.factor("demonstrations", jnp.sum(logsumexp(jnp.log(mixing) + loglik, axis=1)))


def dense_args(task, demos) -> tuple:
    """`(P, phi, states, actions, lengths)`: the arguments of `dense_model`."""
    return (*dense_tensors(task), jnp.asarray(demos.states), jnp.asarray(demos.actions),
            jnp.asarray(demos.lengths))


def bcirl_model(problem):
    """bcirl's own `bayesian_irl` program on a bucketed `IRLProblem`, as `fit_nuts` builds its
    potential: the same prior scale, the padding's factor terms zeroed by the mask."""
    return bayesian_irl(problem.mdp, problem.features, problem.demos, prior_scale=PRIOR_SCALE,
                        likelihood_scale=problem.demo_mask)


def _fit_draws(fit) -> np.ndarray:
    """`(C, S, K' D)` weight draws of a `fit_nuts` result (its kept clusters, relabelled)."""
    weights = np.asarray(fit.posterior["posterior"]["weights"].values)  # (C, S, K', D)
    return weights.reshape(weights.shape[:2] + (-1,))


def _site_draws(samples: dict) -> np.ndarray:
    """`(C, S, D)` draws of a one-reward NumPyro program's `weights` site."""
    return np.asarray(samples["weights"])


def _relabelled_draws(task, demos, samples: dict) -> np.ndarray:
    """`(C, S, K' D)` draws of a NumPyro mixture's kept clusters after relabelling its
    `(C, S, K, D)` weights the way `fit_nuts` does (`relabel_draws` by responsibilities, the
    kept clusters of at least `default_min_mass`)."""
    weights, mixing = samples["weights"], samples["mixing"]
    ll = jax.vmap(jax.vmap(lambda w: cluster_log_likelihoods(task.mdp, task.features, demos,
                                                             w)))(jnp.asarray(weights))
    resp = jax.vmap(jax.vmap(cluster_responsibilities))(jnp.log(jnp.asarray(mixing)), ll)
    out = relabel_draws(np.asarray(weights, float), np.asarray(mixing, float),
                        np.asarray(resp, float),
                        min_mass=default_min_mass(demos.num_demos, None))
    return out.weights.reshape(out.weights.shape[:2] + (-1,))


def _row(times: list[float], keys: tuple[int, ...], draws: np.ndarray, leapfrog_steps: int,
         num_features: int | None = None) -> dict:
    """One sampler's entry: `times` of its calls with `jax.random.key(k)` for k in `keys` (the
    first compiles; the last is the timed one), the timed call's ESS-ready `(C, S, D')` draws
    and leapfrog steps. `num_features`: a mixture's D, with `D' = K' D` (K' kept clusters)."""
    seconds = times[-1]
    ess = float(np.min(np.asarray(arviz.ess(draws))))
    flat = draws.reshape(-1, draws.shape[-1])
    row = {"keys": list(keys), "first_call_s": times[0], "second_call": len(times) > 1,
           "seconds": seconds, "ess_bulk_min": ess, "ess_per_s": ess / seconds,
           "leapfrog_steps": int(leapfrog_steps),
           "gradient_evaluations_per_s": leapfrog_steps / seconds,
           "posterior_mean": flat.mean(axis=0).tolist(),
           "posterior_sd": flat.std(axis=0, ddof=1).tolist()}
    if num_features is not None:
        row["kept_clusters"] = draws.shape[-1] // num_features
    return row


def run_bcirl(task, demos, sampler: dict, keys: tuple[int, ...], *, model: str = "bayes",
              draws=_fit_draws, num_features: int | None = None, **model_kw) -> dict:
    """`fit_nuts(model=model, **model_kw)` once per key; `draws(fit)` is ESS-ready `(C, S, D')`.
    One module-level compiled program: a second call of the same shapes compiles nothing."""
    times = []
    for seed in keys:
        start = time.perf_counter()
        fit = fit_nuts(jax.random.key(seed), task.mdp, task.features, demos, model=model,
                       prior_scale=PRIOR_SCALE, **model_kw, **sampler)
        times.append(time.perf_counter() - start)
    steps = int(np.asarray(fit.posterior["sample_stats"]["n_steps"].values).sum())
    row = _row(times, keys, draws(fit), steps, num_features)
    row["sampling_s"] = fit.extras["sampling_s"]  # the timed call's sampler alone
    row["sampling_ess_per_s"] = row["ess_bulk_min"] / row["sampling_s"]
    return row


def run_numpyro(model, args: tuple, sampler: dict, keys: tuple[int, ...], *,
                draws=_site_draws, warm: bool = False, num_features: int | None = None) -> dict:
    """`MCMC(NUTS(model)).run(key, *args)` once per key; `draws(samples)` turns the samples by
    chain into ESS-ready `(C, S, D')`. Cold: a new `MCMC` object per call (each compiles).
    Warm: one `MCMC` object with `jit_model_args=True`, its `run` traced inside one `jax.jit`
    (`run` alone compiles its sampling loop again every call): only the first call compiles."""

    def new_mcmc():
        return MCMC(NUTS(model), num_warmup=sampler["num_warmup"],
                    num_samples=sampler["num_samples"], num_chains=sampler["num_chains"],
                    chain_method="vectorized", progress_bar=False, jit_model_args=warm)

    def run(mcmc, key, *args):
        mcmc.run(key, *args, extra_fields=("num_steps",))
        return mcmc.get_samples(group_by_chain=True), mcmc.get_extra_fields()["num_steps"]

    compiled = jax.jit(functools.partial(run, new_mcmc())) if warm else None
    times = []
    for seed in keys:
        start = time.perf_counter()
        call = compiled or functools.partial(run, new_mcmc())
        samples, steps = jax.block_until_ready(call(jax.random.key(seed), *args))
        times.append(time.perf_counter() - start)
    return _row(times, keys, draws(samples), int(np.asarray(steps).sum()), num_features)


#: the baselines, and the suffix of bcirl's ratios to each
BASELINES = {"numpyro_dense": "", "numpyro_dense_warm": "_warm",
             "numpyro_bcirl_model": "_bcirl_model"}


def _ratios(row: dict) -> dict:
    """bcirl over every baseline in `row`, of the timed calls (ESS and gradient evaluations
    per second; ESS per second of bcirl's sampler alone), and the baseline's first call over
    bcirl's."""
    ours, out = row["bcirl"], {}
    for name, suffix in BASELINES.items():
        if name in row:
            theirs = row[name]
            out[f"ratio_ess_per_s{suffix}"] = ours["ess_per_s"] / theirs["ess_per_s"]
            out[f"ratio_gradient_evaluations_per_s{suffix}"] = (
                ours["gradient_evaluations_per_s"] / theirs["gradient_evaluations_per_s"])
            out[f"ratio_first_call{suffix}"] = theirs["first_call_s"] / ours["first_call_s"]
            out[f"ratio_sampling_ess_per_s{suffix}"] = (ours["sampling_ess_per_s"]
                                                        / theirs["ess_per_s"])
    return out


def check_mixture_target(task, demos, args: tuple, seeds: tuple[int, ...]) -> None:
    """The dense `(N, K)` per-cluster log-likelihoods equal `cluster_log_likelihoods` at
    random `(3, D)` weights (one key per seed), so the mixture's samplers share a target."""
    for seed in seeds:
        w = 2.0 * jax.random.normal(jax.random.key(seed), (3, task.features.num_features))
        ours = np.asarray(cluster_log_likelihoods(task.mdp, task.features, demos, w))
        theirs = np.asarray(jax.vmap(lambda v: dense_demo_log_likelihoods(
            args[0], args[1], v, *args[2:]), out_axes=1)(w))
        if not np.allclose(ours, theirs, rtol=1e-5, atol=1e-3):
            raise AssertionError(f"dense mixture log-likelihoods differ from bcirl's by "
                                 f"{np.abs(ours - theirs).max()}")


def bench_mixture(*, sampler: dict, keys: tuple[int, ...], size: int = 8, per_expert: int = 20,
                  horizon: int = 30, cold: bool = True) -> dict:
    """NUTS on the 3-behaviour block world (`mixture_irl`, K = 3): bcirl, NumPyro dense cold
    (unless `cold` is False: the quick run, whose size row covers the cold path) and warm;
    every sampler's draws relabelled the same way before the ESS."""
    seeds = {"task": 0, "demonstrations": 1000, "likelihood_check": [200, 201]}
    task = block_gridworld(jax.random.key(seeds["task"]), 3, size=size, block=2,
                           reward_scale=3.0, horizon=horizon)
    demos, _ = task.labelled_demonstrations(jax.random.key(seeds["demonstrations"]),
                                            per_expert)
    d = task.features.num_features
    args = dense_args(task, demos)
    check_mixture_target(task, demos, args, seeds["likelihood_check"])
    row = {"states": task.mdp.num_states, "features": d, "demos": demos.num_demos,
           "horizon": horizon, "clusters": 3, **sampler, "seeds": seeds}
    row["bcirl"] = run_bcirl(task, demos, sampler, keys, model="mixture", max_clusters=3,
                             num_features=d)
    # A static number of clusters: the warm program traces the arguments.
    model = functools.partial(dense_mixture_model, num_clusters=3)
    relabelled = functools.partial(_relabelled_draws, task, demos)
    runs = ([("numpyro_dense", False)] if cold else []) + [("numpyro_dense_warm", True)]
    for name, warm in runs:
        row[name] = run_numpyro(model, args, sampler, keys, draws=relabelled, warm=warm,
                                num_features=d)
    return row | _ratios(row)


def bench_size(side: int, *, horizon: int, num_demos: int, sampler: dict,
               keys: tuple[int, ...], dense_twice: bool = True) -> dict:
    """Bayesian IRL on the `side x side` colour world: bcirl, NumPyro dense (cold, and warm
    when `dense_twice`) and NumPyro on bcirl's program (warm)."""
    seeds = {"demonstrations": side, "likelihood_check": [100, 101, 102]}
    task = task_of(side, horizon)
    demos = task.demonstrations(jax.random.key(seeds["demonstrations"]), num_demos)
    args = dense_args(task, demos)
    # The same target: the dense likelihood equals the library's at random weights.
    for seed in seeds["likelihood_check"]:
        w = jax.random.normal(jax.random.key(seed), (task.features.num_features,))
        ours = float(jnp.sum(log_likelihood(task.mdp, task.features.reward(w), demos)))
        theirs = float(dense_log_likelihood(args[0], args[1], w, *args[2:]))
        if not np.isclose(ours, theirs, rtol=1e-5, atol=1e-3):
            raise AssertionError(f"dense likelihood {theirs} != bcirl's {ours} at S={side**2}")
    row = {"states": side * side, "features": task.features.num_features,
           "demos": num_demos, "horizon": horizon, **sampler, "seeds": seeds,
           "true_weights": [WEIGHTS[n] for n in task.features.names]}
    row["bcirl"] = run_bcirl(task, demos, sampler, keys)
    # Without a second dense run its first run is the timed one (a new `MCMC` object
    # compiles again, so a second run costs about as much).
    row["numpyro_dense"] = run_numpyro(dense_model, args, sampler,
                                       keys if dense_twice else keys[:1])
    if dense_twice:
        row["numpyro_dense_warm"] = run_numpyro(dense_model, args, sampler, keys, warm=True)
    row["numpyro_bcirl_model"] = run_numpyro(
        bcirl_model, (make_problem(task.mdp, task.features, demos),), sampler, keys, warm=True)
    return row | _ratios(row)


def _print_row(title: str, row: dict) -> None:
    """One line per sampler of `row`: times, ESS, gradient rate, bcirl's ratio to it."""
    print(title, flush=True)
    for name in ("bcirl", *BASELINES):
        if name in row:
            r = row[name]
            kept = f", {r['kept_clusters']} kept" if "kept_clusters" in r else ""
            ratio = "" if name == "bcirl" else \
                f" | bcirl's ESS/s {row['ratio_ess_per_s' + BASELINES[name]]:.2f}x"
            print(f"    {name:20s} {r['seconds']:7.2f}s (first {r['first_call_s']:6.1f}s) "
                  f"ESS {r['ess_bulk_min']:5.0f} = {r['ess_per_s']:7.1f}/s, "
                  f"{r['gradient_evaluations_per_s']:6.0f} grad/s{kept}{ratio}", flush=True)


def _size_row(side: int, horizon: int, num_demos: int, sampler: dict,
              keys: tuple[int, ...]) -> dict:
    """`bench_size`, printed; above S = 1000 fewer draws and NumPyro dense once (a dense
    backup at S = 2500 is 31M multiply-adds)."""
    large = side * side > 1000
    row = bench_size(side, horizon=horizon, num_demos=num_demos, keys=keys,
                     sampler=dict(num_chains=2, num_warmup=100, num_samples=100)
                     if large else sampler, dense_twice=not large)
    _print_row(f"S={row['states']}, one reward:", row)
    return row


#: the rows, in the order they run (the slow dense runs of the large world last)
ROWS = ("small", "mixture", "large")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, with `out` resolved (quick's default is not the measured file)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0,
                        help="every sampler's keys: SEED (first call), SEED + 1 (timed)")
    parser.add_argument("--mixture", nargs=3, type=int, metavar=("SIDE", "PER_EXPERT", "HORIZON"),
                        default=None, help="the mixture row's block world: side (even), "
                        "demonstrations per behaviour, horizon (default 8 20 30)")
    parser.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS),
                        help="which rows to run (default all; they run in this order)")
    parser.add_argument("--out", help="results file (default results/nuts.json; with --quick "
                        "results/nuts_quick.json, never the measured results)")
    args = parser.parse_args(argv)
    if args.mixture is not None:
        side, per_expert, horizon = args.mixture
        if side < 2 or side % 2 or per_expert < 1 or horizon < 1:
            parser.error(f"--mixture {side} {per_expert} {horizon}: SIDE must be even and >= 2 "
                         f"(blocks of 2), PER_EXPERT and HORIZON >= 1")
        if args.quick or "mixture" not in args.rows:
            parser.error("--mixture sizes the mixture row: use it with --rows mixture, "
                         "without --quick")
    if args.out is None:
        # A resized mixture row is not the default row: it never overwrites nuts.json.
        name = ("nuts_quick.json" if args.quick else "nuts.json" if args.mixture is None else
                "nuts_mixture_{}_{}_{}.json".format(*args.mixture))
        args.out = str(Path(__file__).parent / "results" / name)
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    # Quick: compilation, not sampling, is the time, so enough draws for its smoke test's
    # comparison of posterior means cost little.
    if args.quick:
        sizes, horizon, num_demos = [4], 6, 5
        sampler = dict(num_chains=2, num_warmup=100, num_samples=100)
    else:
        sizes, horizon, num_demos = [10, 50], args.horizon, args.demos
        sampler = dict(num_chains=4, num_warmup=300, num_samples=300)
    keys = (args.seed, args.seed + 1)
    out = {"quick": args.quick, "seed": args.seed, "rows": [], "mixture": None,
           "rows_run": args.rows,
           "command": " ".join(["python", "benchmarks/bench_nuts.py",
                                 *(sys.argv[1:] if argv is None else argv)]),
           "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                       "jax": jax.__version__, "numpyro": numpyro.__version__,
                       "devices": [str(d) for d in jax.devices()],
                       "compilation_cache": jax.config.jax_compilation_cache_dir}}

    def save():  # after every row, so a long run keeps what it has
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1))

    if "small" in args.rows:
        for side in sizes[:1]:
            out["rows"].append(_size_row(side, horizon, num_demos, sampler, keys))
            save()
    if "mixture" in args.rows:
        if args.quick:
            world = dict(size=4, per_expert=4, horizon=6, cold=False)
        elif args.mixture is not None:
            world = dict(zip(("size", "per_expert", "horizon"), args.mixture, strict=True))
        else:
            world = {}
        out["mixture"] = bench_mixture(sampler=sampler, keys=keys, **world)
        save()
        _print_row(f"mixture S={out['mixture']['states']} K=3:", out["mixture"])
    if "large" in args.rows:
        for side in sizes[1:]:
            out["rows"].append(_size_row(side, horizon, num_demos, sampler, keys))
            save()
    return out


if __name__ == "__main__":
    main()
