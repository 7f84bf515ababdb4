"""Benchmark: what a fit costs the first and the second time, split into compile and execute.

Three parts, each measured in this one process (the CLI part in subprocesses):

1. Per method (`maxent`, `margin`, `em`, `svi`): wall time of a first call and of a second call
   with the same shapes, each split into compilation (JAX's tracing, lowering and XLA
   compilation, counted by `bcirl.profiling.CompileCounter`) and the rest. Target: the second
   call spends under 10% of its time compiling. Data: the 8x8 colour gridworld (N = 200,
   horizon 30) for the single-reward fits; the 8x8 block world with 3 experts, 15
   demonstrations each (N = 45) of 20 steps, for EM and SVI. EM also runs its 3 restarts side
   by side (`parallel_restarts=True`) to measure what `vmap` buys on this machine, and both
   again with `refit="lbfgs"` (the refits' L-BFGS traced at one evaluation site).
2. MaxEnt side by side with the NumPy package irl-maxent (0.1.0, `pip install irl-maxent`; it
   uses `np.float`, removed in NumPy 1.24, which is aliased here) on its own example: the 5x5
   icy gridworld (slip 0.2), reward 1 at the terminal corner 24 and 0.65 at state 8, 200
   expert trajectories from the start 0 (its `generate_trajectories`, seeded), one-hot state
   features; irl-maxent's `irl` (MaxEnt, Ziebart 2008) and `irl_causal` (discount 0.7) with
   its example's optimiser, against bcirl's `fit_maxent` (causal, finite horizon = the
   longest trajectory, the corner terminal). Reported: time and the Pearson correlation of
   each learned state reward with the true one. Targets: bcirl's second call at least 10x
   faster than irl-maxent's `irl` (`speedup_second_call`: the maximum-likelihood fit), and
   its correlation at least that of both irl-maxent fits. bcirl fits twice: maximum
   likelihood (`l2=0`, timed first and second) and MAP under a Gaussian prior (`MAP_L2`,
   chosen on the development seeds; the other seeds were fixed before they were run; timed
   second only), the fit the correlation target is read on.
3. The CLI: `bcirl fit --method maxent` and `--method em` twice each on small files, with a
   fresh persistent compilation cache (cold) and then with it warm. Target: the warm small
   run under 10 s in all.

    python benchmarks/bench_fit_overhead.py           # full sizes
    python benchmarks/bench_fit_overhead.py --quick   # tiny sizes (smoke test)

Writes `benchmarks/results/fit_overhead.json` (or `--out`) and prints tables.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from bcirl.inference import fit_em, fit_margin, fit_maxent, fit_svi
from bcirl.models import Demonstrations, Features, TabularMDP
from bcirl.profiling import CompileCounter
from bcirl.tasks import block_gridworld, colour_gridworld

TARGET_COMPILE_SHARE = 0.10
TARGET_SPEEDUP = 10.0
TARGET_CLI_WARM_S = 10.0


def _measure(fn) -> dict:
    with CompileCounter() as counter:
        start = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - start
    return {"wall_s": wall, "compile_s": counter.seconds, "execute_s": wall - counter.seconds,
            "compiles": counter.compiles, "result": out}


def _first_and_second(name, fn) -> dict:
    first, second = _measure(fn), _measure(fn)
    row = {"method": name}
    for label, m in (("first", first), ("second", second)):
        row.update({f"{label}_{k}": v for k, v in m.items() if k != "result"})
    row["second_compile_share"] = second["compile_s"] / second["wall_s"]
    row["num_clusters"] = second["result"].num_clusters
    return row


def per_method(quick: bool) -> list[dict]:
    size = 4 if quick else 8
    colour = colour_gridworld(size, size, horizon=10 if quick else 30)
    demos = colour.demonstrations(jax.random.key(0), 20 if quick else 200)
    blocks = block_gridworld(jax.random.key(0), 3, size=size, block=2, reward_scale=3.0,
                             horizon=8 if quick else 20)
    mixed, _ = blocks.labelled_demonstrations(jax.random.key(1), 4 if quick else 15)
    em_kw = dict(max_clusters=4 if quick else 10, prior_scale=3.0)
    if quick:
        # The settings (and shapes: 12 demonstrations of 8 steps, 16 states, 4 features) of
        # the test suite's `small_em` fits, so its smoke test reuses their compiled programs.
        # No refinement after EM in the smoke test (it is tested in tests/test_refine.py, and
        # its second-call compilations in tests/test_base.py); the measured run keeps it.
        em_kw.update(restarts=2, max_iterations=10, min_iterations=10, settle_iterations=5,
                     refine_rounds=0)
    svi_kw = dict(max_clusters=10, prior_scale=3.0)
    rows = [
        _first_and_second("maxent", lambda: fit_maxent(colour.mdp, colour.features, demos)),
        _first_and_second("margin", lambda: fit_margin(colour.mdp, colour.features, demos)),
        _first_and_second("em", lambda: fit_em(jax.random.key(0), blocks.mdp, blocks.features,
                                               mixed, **em_kw)),
    ]
    if quick:  # the smoke test: every code path above, and little compilation
        return rows
    rows += [
        _first_and_second("em (parallel restarts)", lambda: fit_em(
            jax.random.key(0), blocks.mdp, blocks.features, mixed, parallel_restarts=True,
            **em_kw)),
        _first_and_second("svi", lambda: fit_svi(jax.random.key(0), blocks.mdp,
                                                 blocks.features, mixed, **svi_kw)),
        # The refits by `minimize_lbfgs` (one traced evaluation site) instead of optax's.
        _first_and_second("em (refit='lbfgs')", lambda: fit_em(
            jax.random.key(0), blocks.mdp, blocks.features, mixed, refit="lbfgs", **em_kw)),
        _first_and_second("em (parallel restarts, refit='lbfgs')", lambda: fit_em(
            jax.random.key(0), blocks.mdp, blocks.features, mixed, parallel_restarts=True,
            refit="lbfgs", **em_kw)),
    ]
    return rows


def _import_irl_maxent():
    if not hasattr(np, "float"):
        np.float = float  # irl-maxent 0.1.0 still uses the alias removed in NumPy 1.24
    try:
        from irl_maxent import gridworld, maxent, optimizer, solver, trajectory
    except ImportError:
        return None
    return gridworld, maxent, optimizer, solver, trajectory


#: Data seeds of the comparison: 0 and 1 were looked at during development (and `MAP_L2` was
#: chosen on them), 2 was fixed before the first full run, 3-10 before the run that added the
#: MAP fit (none of them had been run before).
SEEDS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10)
DEVELOPMENT_SEEDS = (0, 1)
#: bcirl's second MaxEnt fit, MAP under a Gaussian prior `l2 |w|^2 / 2` (sd ~3.2): the
#: maximum-likelihood fit leaves the weights of rarely visited states to the data alone
#: (seed 2: correlation 0.803). Chosen by one rule before seeds 3-10 were run: the largest
#: mean correlation over the development seeds among l2 in {0, 0.01, 0.03, 0.1, 0.3, 1, 3}
#: (0.958 and 0.954 at 0.1; 0.956 and 0.927 at 0).
MAP_L2 = 0.1


def versus_irl_maxent(quick: bool) -> dict:
    modules = _import_irl_maxent()
    if modules is None:
        return {"skipped": "irl-maxent is not installed (pip install irl-maxent==0.1.0, or "
                           "pip install -e '.[bench]')"}
    W, M, O, S, T = modules
    world = W.IcyGridWorld(size=5, p_slip=0.2)
    reward = np.zeros(world.n_states)
    reward[-1], reward[8] = 1.0, 0.65
    terminal = [24]
    features = W.state_features(world)
    value = S.value_iteration(world.p_transition, reward, 0.7)
    policy = S.stochastic_policy_from_value(world, value, w=lambda x: x**5)
    initial = np.zeros(world.n_states)
    initial[0] = 1.0
    n = 20 if quick else 200

    def corr(r):
        return float(np.corrcoef(np.asarray(r, float), reward)[0, 1])

    rows = []
    for seed in SEEDS[:1] if quick else SEEDS:
        np.random.seed(seed)  # irl-maxent samples with NumPy's global generator
        trajectories = list(T.generate_trajectories(
            n, world, T.stochastic_policy_adapter(policy), initial, terminal))
        row = {"seed": seed, "num_trajectories": n}
        for name, fit, extra in (("irl_maxent.irl", M.irl, ()),
                                 ("irl_maxent.irl_causal", M.irl_causal, (0.7,))):
            start = time.perf_counter()
            learned = fit(world.p_transition, features, terminal, trajectories,
                          O.ExpSga(lr=O.linear_decay(lr0=0.2)), O.Constant(1.0), *extra)
            row[name] = {"seconds": time.perf_counter() - start, "correlation": corr(learned)}
        # The same data in bcirl: transitions (S, A, S) from irl-maxent's (S, S, A) table;
        # each trajectory's (state, action) steps; the terminal corner ends a demonstration.
        dense = np.transpose(world.p_transition, (0, 2, 1))
        steps = [[(int(s), int(a)) for s, a, _ in t.transitions()] for t in trajectories]
        horizon = max(len(s) for s in steps)
        is_terminal = np.zeros(world.n_states, bool)
        is_terminal[terminal] = True
        mdp = TabularMDP.from_dense(dense, initial=initial, terminal=is_terminal,
                                    horizon=horizon)
        phi = Features.from_state(features, world.n_actions)
        demos = Demonstrations.from_lists(steps)
        first = _measure(functools.partial(fit_maxent, mdp, phi, demos))
        second = _measure(functools.partial(fit_maxent, mdp, phi, demos))
        learned = features @ second["result"].weights[0]
        row["bcirl.fit_maxent"] = {
            "first_s": first["wall_s"], "first_compile_s": first["compile_s"],
            "seconds": second["wall_s"], "second_compile_s": second["compile_s"],
            "correlation": corr(learned), "horizon": horizon,
            "iterations": second["result"].extras["iterations"]}
        fit_map = functools.partial(fit_maxent, mdp, phi, demos, l2=MAP_L2)
        _measure(fit_map)  # l2 is part of the compiled program
        again = _measure(fit_map)
        row["bcirl.fit_maxent_map"] = {
            "l2": MAP_L2, "seconds": again["wall_s"], "second_compile_s": again["compile_s"],
            "correlation": corr(features @ again["result"].weights[0]),
            "iterations": again["result"].extras["iterations"]}
        row["development_seed"] = seed in DEVELOPMENT_SEEDS
        baseline = row["irl_maxent.irl"]["seconds"]
        row["speedup_second_call"] = baseline / second["wall_s"]
        row["speedup_first_call"] = baseline / first["wall_s"]
        rows.append(row)
    return {"rows": rows}


def _cli(args, cache_dir) -> float:
    env = dict(os.environ, BCIRL_CACHE_DIR=cache_dir, JAX_PLATFORMS="cpu")
    env.pop("BCIRL_NO_CACHE", None)  # the test suite turns the cache off; this measures it
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "bcirl.cli", *args], check=True, env=env,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def cli_cache(quick: bool) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        size = 4 if quick else 8
        task = block_gridworld(jax.random.key(0), 3, size=size, block=2, reward_scale=3.0,
                               horizon=8 if quick else 20)
        demos, labels = task.labelled_demonstrations(jax.random.key(1), 4 if quick else 15)
        from bcirl.models import save_mdp

        save_mdp(os.path.join(tmp, "mdp.npz"), task.mdp, task.features)
        demos.save(os.path.join(tmp, "demos.npz"), labels=labels)
        cache = os.path.join(tmp, "cache")
        for method in ("maxent",) if quick else ("maxent", "em"):
            args = ["fit", "--mdp", os.path.join(tmp, "mdp.npz"), "--demos",
                    os.path.join(tmp, "demos.npz"), "--method", method,
                    *(["--max-clusters", "4" if quick else "10"] if method == "em" else []),
                    "--out", os.path.join(tmp, f"out_{method}")]
            cold = _cli(args, cache)
            warm = _cli(args, cache)
            # The smoke test skips this third run: like the cold one, it compiles everything.
            no_cache = None if quick else _cli(["--no-cache", *args], cache)
            rows.append({"method": method, "cold_s": cold, "warm_s": warm,
                         "no_cache_s": no_cache})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                             "fit_overhead.json"))
    args = parser.parse_args(argv)
    methods = per_method(args.quick)
    print(f"{'method':<38}  first (compile)        second (compile)  share  compiles")
    for r in methods:
        print(f"{r['method']:<38} {r['first_wall_s']:7.2f}s ({r['first_compile_s']:6.2f}s)"
              f"   {r['second_wall_s']:7.3f}s ({r['second_compile_s']:6.3f}s)"
              f"  {100 * r['second_compile_share']:4.1f}%  {r['second_compiles']}")
    versus = versus_irl_maxent(args.quick)
    if "skipped" in versus:
        print(versus["skipped"])
    for row in versus.get("rows", []):
        for name in ("irl_maxent.irl", "irl_maxent.irl_causal", "bcirl.fit_maxent",
                     "bcirl.fit_maxent_map"):
            print(f"seed {row['seed']}  {name:<24} {row[name]['seconds']:8.3f}s  "
                  f"corr {row[name]['correlation']:.3f}")
        print(f"seed {row['seed']}  bcirl second call {row['speedup_second_call']:.1f}x faster "
              f"than irl-maxent (first call {row['speedup_first_call']:.2f}x)")
    cli = cli_cache(args.quick)
    for r in cli:
        no_cache = "" if r["no_cache_s"] is None else f"  --no-cache {r['no_cache_s']:6.2f}s"
        print(f"bcirl fit --method {r['method']:<7} cold {r['cold_s']:6.2f}s  warm "
              f"{r['warm_s']:6.2f}s{no_cache}")
    out = {"machine": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
           "quick": args.quick, "targets": {"second_call_compile_share": TARGET_COMPILE_SHARE,
                                            "speedup_vs_irl_maxent": TARGET_SPEEDUP,
                                            "cli_warm_s": TARGET_CLI_WARM_S},
           "methods": methods, "versus_irl_maxent": versus, "cli": cli}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1, allow_nan=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
