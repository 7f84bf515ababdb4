"""Benchmark: NUTS on Bayesian IRL, effective samples per second, against NumPyro's NUTS on a
dense-transition version of the same model (issue 11).

Data: colour gridworlds of S = 100 (10 x 10) and S = 2500 (50 x 50) states, 4 colour regions
(D = 4 indicator features) with known weights, horizon `--horizon`, N demonstrations sampled
from the soft-optimal policy. The model is `bayesian_irl`: `weights ~ N(0, 3^2 I)`, the
finite-horizon soft-Bellman likelihood.

- **bcirl**: `fit_nuts(model="bayes")`, its sparse successor lists (K = 1 here), one
  module-level compiled program (a first call, compilation included, then a second call
  with another key: nothing compiles).
- The 3-behaviour block world (8 x 8, D = 16, N = 60, horizon 30) under `mixture_irl`
  with K = 3, by both samplers; both samplers' draws relabelled the same way
  (`relabel_draws` by responsibilities, as `fit_nuts` does) before the ESS.
- **NumPyro, dense**: the same model written as a user would with a dense `(S, A, S)`
  transition tensor (backups by `P @ v`), run by `numpyro.infer.MCMC(NUTS(model))` with the
  same chains, warmup and draws, NumPyro's vectorized chains and `init_to_uniform` (the same
  start rule as `fit_nuts`). `MCMC.run` compiles a new program for every `MCMC` object, as a
  second fit by a user does; its first and second runs are both timed. Separately, at
  S = 100, NumPyro's sampling alone: one `MCMC` object with `jit_model_args=True`, its
  second run (nothing compiles), `numpyro_dense_warm`.

Before timing, the dense log-likelihood is checked against `bcirl.models.log_likelihood` at
random weights (float32, relative 1e-5), so both samplers target the same posterior. For each:
wall time, the minimum bulk ESS over the weights (ArviZ, after the run), ESS per second of
wall time, and leapfrog steps (gradient evaluations) per second: the kept draws' steps over
the whole run's time (warmup steps are not returned by either sampler, so this is a lower
bound for both). Ratios bcirl / NumPyro are of the second calls, in one process. At S = 2500
the dense backups cost 31M multiply-adds each, so both samplers run 2 chains x 100 warmup x
100 draws there and NumPyro runs once (its first run is the timed one).

    python benchmarks/bench_nuts.py            # S = 100 and S = 2500
    python benchmarks/bench_nuts.py --quick    # tiny sizes (smoke test)

Writes `benchmarks/results/nuts.json` (`--quick`: `benchmarks/results/nuts_quick.json`, so a
smoke run never overwrites the measured results; or `--out`) and prints a table.
"""

from __future__ import annotations

import argparse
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

from bcirl.inference.nuts import fit_nuts
from bcirl.inference.relabel import relabel_draws
from bcirl.models import log_likelihood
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


def _ess(draws: np.ndarray) -> float:
    """Minimum bulk ESS over the weights of `(C, S, D)` draws."""
    return float(np.min(np.asarray(arviz.ess(draws))))


def _row(seconds: float, draws: np.ndarray, leapfrog_steps: int) -> dict:
    ess = _ess(draws)
    return {"seconds": seconds, "ess_bulk_min": ess, "ess_per_s": ess / seconds,
            "leapfrog_steps": int(leapfrog_steps),
            "gradient_evaluations_per_s": leapfrog_steps / seconds,
            "posterior_mean": draws.reshape(-1, draws.shape[-1]).mean(axis=0).tolist()}


def run_bcirl(task, demos, key, sampler: dict) -> tuple[float, dict]:
    start = time.perf_counter()
    fit = fit_nuts(key, task.mdp, task.features, demos, model="bayes",
                   prior_scale=PRIOR_SCALE, **sampler)
    seconds = time.perf_counter() - start
    post = fit.posterior
    draws = np.asarray(post["posterior"]["weights"].values)[:, :, 0, :]  # (C, S, D)
    steps = int(np.asarray(post["sample_stats"]["n_steps"].values).sum())
    return seconds, _row(seconds, draws, steps)


def run_numpyro(dense, demos, key, sampler: dict, mcmc: MCMC | None = None
                ) -> tuple[float, dict]:
    """One `MCMC.run` of the dense model (a new `MCMC` object unless `mcmc` is given)."""
    P, phi = dense
    args = (P, phi, jnp.asarray(demos.states), jnp.asarray(demos.actions),
            jnp.asarray(demos.lengths))
    if mcmc is None:
        mcmc = MCMC(NUTS(dense_model), num_warmup=sampler["num_warmup"],
                    num_samples=sampler["num_samples"], num_chains=sampler["num_chains"],
                    chain_method="vectorized", progress_bar=False)
    start = time.perf_counter()
    mcmc.run(key, *args, extra_fields=("num_steps",))
    draws = np.asarray(mcmc.get_samples(group_by_chain=True)["weights"])
    seconds = time.perf_counter() - start
    steps = int(np.asarray(mcmc.get_extra_fields()["num_steps"]).sum())
    return seconds, _row(seconds, draws, steps)


def run_numpyro_warm(dense, demos, sampler: dict) -> dict:
    """NumPyro's sampling alone: one `MCMC` object with `jit_model_args=True` (the data are
    arguments of its compiled program), run once to compile, then timed on a second key."""
    mcmc = MCMC(NUTS(dense_model), num_warmup=sampler["num_warmup"],
                num_samples=sampler["num_samples"], num_chains=sampler["num_chains"],
                chain_method="vectorized", progress_bar=False, jit_model_args=True)
    run_numpyro(dense, demos, jax.random.key(0), sampler, mcmc)
    return run_numpyro(dense, demos, jax.random.key(1), sampler, mcmc)[1]


def _relabelled_ess(task, demos, weights, mixing) -> tuple[float, int]:
    """Minimum bulk ESS over the kept clusters' weights after relabelling `(C, S, K, D)` draws
    (`relabel_draws` by responsibilities, as `fit_nuts` does); also the clusters kept."""
    ll = jax.vmap(jax.vmap(lambda w: cluster_log_likelihoods(task.mdp, task.features, demos,
                                                             w)))(jnp.asarray(weights))
    resp = jax.vmap(jax.vmap(cluster_responsibilities))(jnp.log(jnp.asarray(mixing)), ll)
    out = relabel_draws(np.asarray(weights, float), np.asarray(mixing, float),
                        np.asarray(resp, float), min_mass=0.05 * demos.num_demos)
    return _ess(out.weights.reshape(out.weights.shape[:2] + (-1,))), int(out.weights.shape[2])


def bench_mixture(*, sampler: dict, size: int = 8, per_expert: int = 20,
                  horizon: int = 30) -> dict:
    """NUTS on the 3-behaviour block world (`mixture_irl`, K = 3), both samplers; ESS after
    relabelling both samplers' draws the same way."""
    task = block_gridworld(jax.random.key(0), 3, size=size, block=2, reward_scale=3.0,
                           horizon=horizon)
    demos, _ = task.labelled_demonstrations(jax.random.key(1000), per_expert)
    P, phi = dense_tensors(task)
    args = (P, phi, jnp.asarray(demos.states), jnp.asarray(demos.actions),
            jnp.asarray(demos.lengths), 3)
    row = {"states": task.mdp.num_states, "features": task.features.num_features,
           "demos": demos.num_demos, "horizon": horizon, "clusters": 3, **sampler}
    for name in ("bcirl", "numpyro_dense"):
        times = []
        for key in (0, 1):
            start = time.perf_counter()
            if name == "bcirl":
                fit = fit_nuts(jax.random.key(key), task.mdp, task.features, demos,
                               model="mixture", max_clusters=3, prior_scale=PRIOR_SCALE,
                               **sampler)
                times.append(time.perf_counter() - start)
                post = fit.posterior
                ess = _ess(np.asarray(post["posterior"]["weights"].values).reshape(
                    post["posterior"]["weights"].shape[:2] + (-1,)))
                kept = int(post["posterior"]["weights"].shape[2])
                steps = int(np.asarray(post["sample_stats"]["n_steps"].values).sum())
            else:
                mcmc = MCMC(NUTS(dense_mixture_model), num_warmup=sampler["num_warmup"],
                            num_samples=sampler["num_samples"],
                            num_chains=sampler["num_chains"], chain_method="vectorized",
                            progress_bar=False)
                mcmc.run(jax.random.key(key), *args, extra_fields=("num_steps",))
                samples = mcmc.get_samples(group_by_chain=True)
                jax.block_until_ready(samples)
                times.append(time.perf_counter() - start)
                ess, kept = _relabelled_ess(task, demos, samples["weights"], samples["mixing"])
                steps = int(np.asarray(mcmc.get_extra_fields()["num_steps"]).sum())
        seconds = times[1]
        row[name] = {"first_call_s": times[0], "seconds": seconds, "ess_bulk_min": ess,
                     "ess_per_s": ess / seconds, "kept_clusters": kept,
                     "leapfrog_steps": steps, "gradient_evaluations_per_s": steps / seconds}
    row["ratio_ess_per_s"] = row["bcirl"]["ess_per_s"] / row["numpyro_dense"]["ess_per_s"]
    row["ratio_gradient_evaluations_per_s"] = (
        row["bcirl"]["gradient_evaluations_per_s"]
        / row["numpyro_dense"]["gradient_evaluations_per_s"])
    return row


def bench_size(side: int, *, horizon: int, num_demos: int, sampler: dict,
               dense_twice: bool = True) -> dict:
    task = task_of(side, horizon)
    demos = task.demonstrations(jax.random.key(side), num_demos)
    dense = dense_tensors(task)
    # The same target: the dense likelihood equals the library's at random weights.
    for i in range(3):
        w = jax.random.normal(jax.random.key(100 + i), (task.features.num_features,))
        ours = float(jnp.sum(log_likelihood(task.mdp, task.features.reward(w), demos)))
        theirs = float(dense_log_likelihood(*dense, w, jnp.asarray(demos.states),
                                            jnp.asarray(demos.actions),
                                            jnp.asarray(demos.lengths)))
        if not np.isclose(ours, theirs, rtol=1e-5, atol=1e-3):
            raise AssertionError(f"dense likelihood {theirs} != bcirl's {ours} at S={side**2}")
    row = {"states": side * side, "features": task.features.num_features,
           "demos": num_demos, "horizon": horizon, **sampler,
           "true_weights": [WEIGHTS[n] for n in task.features.names]}
    for name, fn, data in (("bcirl", run_bcirl, task), ("numpyro_dense", run_numpyro, dense)):
        first, timed = fn(data, demos, jax.random.key(0), sampler)
        if name == "bcirl" or dense_twice:
            _, timed = fn(data, demos, jax.random.key(1), sampler)
        # Without a second dense run its first run is the timed one (a new `MCMC` object
        # compiles again, so a second run costs about as much).
        row[name] = {"first_call_s": first, "second_call": name == "bcirl" or dense_twice,
                     **timed}
    if dense_twice:
        row["numpyro_dense_warm"] = run_numpyro_warm(dense, demos, sampler)
        row["ratio_ess_per_s_warm"] = (row["bcirl"]["ess_per_s"]
                                       / row["numpyro_dense_warm"]["ess_per_s"])
    ours, theirs = row["bcirl"], row["numpyro_dense"]
    row["ratio_ess_per_s"] = ours["ess_per_s"] / theirs["ess_per_s"]
    row["ratio_gradient_evaluations_per_s"] = (ours["gradient_evaluations_per_s"]
                                               / theirs["gradient_evaluations_per_s"])
    row["ratio_first_call"] = theirs["first_call_s"] / ours["first_call_s"]
    return row


def _size_row(side, horizon, num_demos, sampler, rows):
    # At S = 2500 a dense backup is 31M multiply-adds: fewer draws, and NumPyro once.
    large = side * side > 1000
    row = bench_size(side, horizon=horizon, num_demos=num_demos,
                     sampler=dict(num_chains=2, num_warmup=100, num_samples=100)
                     if large else sampler, dense_twice=not large)
    rows.append(row)
    ours, theirs = row["bcirl"], row["numpyro_dense"]
    print(f"S={row['states']:5d}: bcirl {ours['seconds']:.1f}s (first "
          f"{ours['first_call_s']:.1f}s) ESS {ours['ess_bulk_min']:.0f} = "
          f"{ours['ess_per_s']:.1f}/s, {ours['gradient_evaluations_per_s']:.0f} grad/s | "
          f"NumPyro dense {theirs['seconds']:.1f}s (first {theirs['first_call_s']:.1f}s) "
          f"ESS {theirs['ess_bulk_min']:.0f} = {theirs['ess_per_s']:.1f}/s, "
          f"{theirs['gradient_evaluations_per_s']:.0f} grad/s | ESS/s ratio "
          f"{row['ratio_ess_per_s']:.1f}x", flush=True)
    if "numpyro_dense_warm" in row:
        warm = row["numpyro_dense_warm"]
        print(f"    NumPyro dense, one MCMC object with jit_model_args (compiled once): "
              f"{warm['seconds']:.1f}s ESS {warm['ess_bulk_min']:.0f} = "
              f"{warm['ess_per_s']:.1f}/s, {warm['gradient_evaluations_per_s']:.0f} grad/s"
              f" | ESS/s ratio {row['ratio_ess_per_s_warm']:.1f}x", flush=True)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("--out", help="results file (default results/nuts.json; with --quick "
                        "results/nuts_quick.json, never the measured results)")
    args = parser.parse_args(argv)
    if args.out is None:
        args.out = str(Path(__file__).parent / "results"
                       / ("nuts_quick.json" if args.quick else "nuts.json"))
    if args.quick:
        sizes, horizon, num_demos = [4], 6, 5
        sampler = dict(num_chains=2, num_warmup=20, num_samples=20)
    else:
        sizes, horizon, num_demos = [10, 50], args.horizon, args.demos
        sampler = dict(num_chains=4, num_warmup=300, num_samples=300)
    out = {"quick": args.quick, "rows": [], "mixture": None,
           "command": " ".join(["python", "benchmarks/bench_nuts.py", *(argv or [])]),
           "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                       "jax": jax.__version__, "numpyro": numpyro.__version__,
                       "devices": [str(d) for d in jax.devices()]}}

    def save():  # after every row, so a long run keeps what it has
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1))

    # The small world, then the mixture, then the large world (the slow dense runs last).
    for side in sizes[:1]:
        _size_row(side, horizon, num_demos, sampler, out["rows"])
        save()
    mixture = bench_mixture(sampler=sampler, **(dict(size=4, per_expert=4, horizon=6)
                                                if args.quick else {}))
    out["mixture"] = mixture
    save()
    ours, theirs = mixture["bcirl"], mixture["numpyro_dense"]
    print(f"mixture S={mixture['states']} K=3: bcirl {ours['seconds']:.1f}s ESS "
          f"{ours['ess_bulk_min']:.0f} = {ours['ess_per_s']:.1f}/s ({ours['kept_clusters']} "
          f"kept) | NumPyro dense {theirs['seconds']:.1f}s ESS {theirs['ess_bulk_min']:.0f} = "
          f"{theirs['ess_per_s']:.1f}/s ({theirs['kept_clusters']} kept) | ESS/s ratio "
          f"{mixture['ratio_ess_per_s']:.1f}x", flush=True)
    for side in sizes[1:]:
        _size_row(side, horizon, num_demos, sampler, out["rows"])
        save()
    return out


if __name__ == "__main__":
    main()
