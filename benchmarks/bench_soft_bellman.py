"""Benchmark: soft-Bellman log-likelihood + gradient on square gridworlds, and a dense baseline.

For each grid side n (S = n * n states, 5 actions, horizon T, N demonstrations sampled from the
soft-optimal policy of the colour gridworld) it times one jitted
`jax.value_and_grad` of the summed log-likelihood with respect to the linear reward weights
(through the features), after a warm-up call, as the median of a few repeats (wall clock and
process CPU time). It then fits the log-log slope of time against S.

On the sizes a dense `(S, A, S)` tensor fits (`--dense-max`), it also times a plain-NumPy
implementation of the same computation in the same process: dense soft value iteration by
matrix-vector products, the likelihood, and its gradient by the forward-visitation formula
(empirical minus expected feature counts from the demonstrations' start states; exact here,
since the moves are deterministic and the demonstrations run the full horizon), and checks that
both agree with a float64 run of the dense code (JAX runs in float32; so does the timed dense
run, whose own gradient is less accurate: empirical minus expected counts cancels in float32).
The dense baseline uses single-threaded BLAS unless `OPENBLAS_NUM_THREADS` is set: on a
shared 2-core machine threaded gemv ran ~10x slower (spinning threads), and the jitted JAX
code also ran on about one core (its CPU time is about its wall time).

    python benchmarks/bench_soft_bellman.py              # 10x10 .. 1000x1000
    python benchmarks/bench_soft_bellman.py --quick      # tiny sizes (smoke test)
    python benchmarks/bench_soft_bellman.py --sizes 10 100 --repeats 5

Writes `benchmarks/results/soft_bellman.json` (or `--out`) and prints a table.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy loads BLAS (see above)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bcirl.models import log_likelihood  # noqa: E402
from bcirl.tasks import colour_gridworld  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "soft_bellman.json"
DEFAULT_SIZES = (10, 20, 30, 40, 100, 200, 400, 700, 1000)
QUICK_SIZES = (4, 8)


# ---------------------------------------------------------------------------------------------
# Dense NumPy baseline.
# ---------------------------------------------------------------------------------------------


def _np_logsumexp(x: np.ndarray) -> np.ndarray:
    m = x.max(axis=1)
    return m + np.log(np.exp(x - m[:, None]).sum(axis=1))


def dense_value_and_grad(P, phi, w, states, actions, lengths):
    """Summed log-likelihood and its gradient w.r.t. `w`, dense NumPy, temperature 1.

    Args:
        P: `(S, A, S)` transition tensor (deterministic dynamics for an exact gradient).
        phi: `(S, A, D)` features.
        w: `(D,)` weights.
        states, actions: `(N, T)`; lengths `(N,)` (all equal to T for an exact gradient).

    Returns:
        `(value, grad (D,))`.
    """
    num_states, num_actions, _ = P.shape
    horizon = states.shape[1]
    flat = P.reshape(num_states * num_actions, num_states)
    reward = phi @ w
    mask = np.arange(horizon)[None, :] < lengths[:, None]
    v_next = np.zeros(num_states, P.dtype)
    log_pi = np.empty((horizon, num_states, num_actions), P.dtype)
    for t in reversed(range(horizon)):
        q = reward + (flat @ v_next).reshape(num_states, num_actions)
        v = _np_logsumexp(q)
        log_pi[t] = q - v[:, None]
        v_next = v
    steps = np.broadcast_to(np.arange(horizon), states.shape)
    value = float(log_pi[steps[mask], states[mask], actions[mask]].sum())
    # Gradient: empirical minus expected feature counts (forward visitation from the starts).
    empirical = phi[states[mask], actions[mask]].sum(axis=0)
    d = np.bincount(states[:, 0], minlength=num_states).astype(P.dtype)
    visits = np.zeros((num_states, num_actions), P.dtype)
    for t in range(horizon):
        occupancy = d[:, None] * np.exp(log_pi[t])
        visits += occupancy
        d = occupancy.reshape(-1) @ flat
    expected = np.einsum("sa,sad->d", visits, phi)
    return value, empirical - expected


# ---------------------------------------------------------------------------------------------
# Timing.
# ---------------------------------------------------------------------------------------------


def _loss(w, mdp, features, demos):
    return log_likelihood(mdp, features.reward(w), demos).sum()


_value_and_grad = jax.jit(jax.value_and_grad(_loss))


def _time(fn, repeats: int) -> tuple[float, float, float, object]:
    """(median wall s, min wall s, median process CPU s, last result) over `repeats` calls."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.min(walls)), float(np.median(cpus)), out


def _peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kB on Linux


def bench_size(side: int, *, horizon: int, num_demos: int, slip: float, repeats: int,
               dense_max: int, seed: int) -> dict:
    task = colour_gridworld(side, side, horizon=horizon, slip=slip)
    demos = task.demonstrations(jax.random.key(seed), num_demos)
    w = jnp.asarray(task.true_weights, jnp.float32) * 0.5  # not the truth: a nonzero gradient
    args = (w, task.mdp, task.features, demos)

    t0 = time.perf_counter()
    compiled = _value_and_grad.lower(*args).compile()
    jax.block_until_ready(compiled(*args))  # warm-up
    first = time.perf_counter() - t0
    wall, wall_min, cpu, (value, grad) = _time(lambda: compiled(*args), repeats)
    row = dict(side=side, states=side * side, first_call_s=first, jax_s=wall, jax_min_s=wall_min,
               jax_cpu_s=cpu, value=float(value), grad=np.asarray(grad).tolist())
    memory = compiled.memory_analysis()
    if memory is not None:  # XLA's own account of the call: temporaries and arguments
        row["xla_temp_gib"] = memory.temp_size_in_bytes / 2**30
        row["xla_argument_gib"] = memory.argument_size_in_bytes / 2**30

    if side <= dense_max:
        P = np.asarray(task.mdp.to_dense(), np.float64)
        phi = np.asarray(task.features.values, np.float64)
        states, actions, lengths = (np.asarray(x) for x in (demos.states, demos.actions,
                                                            demos.lengths))
        w64 = np.asarray(w, np.float64)
        P32, phi32, w32 = P.astype(np.float32), phi.astype(np.float32), w64.astype(np.float32)
        dense_wall, _, dense_cpu, (_, g32) = _time(
            lambda: dense_value_and_grad(P32, phi32, w32, states, actions, lengths), repeats)
        v64, g64 = dense_value_and_grad(P, phi, w64, states, actions, lengths)  # reference

        def grad_err(g):
            return float(np.abs(np.asarray(g, np.float64) - g64).max()
                         / max(1.0, np.abs(g64).max()))

        row.update(dense_s=dense_wall, dense_cpu_s=dense_cpu, dense_over_jax=dense_wall / wall,
                   value_rel_err=abs(float(value) - v64) / max(1.0, abs(v64)),
                   grad_rel_err=grad_err(grad), dense32_grad_rel_err=grad_err(g32))
    row["peak_rss_gib"] = _peak_rss_gib()
    return row


def loglog_slope(states, times) -> float:
    """Least-squares slope of log(time) against log(S)."""
    if len(states) < 2:
        return float("nan")
    return float(np.polyfit(np.log(states), np.log(times), 1)[0])


def format_table(rows: list[dict]) -> str:
    head = (f"{'grid':>11} {'S':>9} {'jax s':>9} {'min s':>9} {'cpu s':>9} {'1st s':>7} "
            f"{'dense s':>9} {'dense/jax':>9} {'grad err':>9} {'XLA GiB':>8} {'RSS GiB':>8}")
    lines = [head, "-" * len(head)]
    for r in rows:
        dense = (f"{r['dense_s']:9.4f} {r['dense_over_jax']:9.1f} {r['grad_rel_err']:9.1e}"
                 if "dense_s" in r else f"{'-':>9} {'-':>9} {'-':>9}")
        lines.append(f"{r['side']:>5}x{r['side']:<5} {r['states']:>9} {r['jax_s']:9.4f} "
                     f"{r['jax_min_s']:9.4f} {r['jax_cpu_s']:9.4f} {r['first_call_s']:7.2f} "
                     f"{dense} {r.get('xla_temp_gib', float('nan')):8.2f} "
                     f"{r['peak_rss_gib']:8.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", help="grid sides (default 10..1000)")
    parser.add_argument("--horizon", type=int, default=100)
    parser.add_argument("--demos", type=int, default=300, help="number of demonstrations")
    parser.add_argument("--slip", type=float, default=0.0,
                        help="slip probability (the dense gradient is exact only for 0)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--dense-max", type=int, default=40,
                        help="largest grid side for the dense (S, A, S) baseline")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes, short horizon (a smoke test)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    if args.quick:
        sizes = args.sizes or QUICK_SIZES
        args.horizon, args.repeats = min(args.horizon, 8), 2
    else:
        sizes = args.sizes or DEFAULT_SIZES

    rows = []
    for side in sizes:
        row = bench_size(side, horizon=args.horizon, num_demos=args.demos, slip=args.slip,
                         repeats=args.repeats, dense_max=args.dense_max, seed=args.seed)
        rows.append(row)
        print(format_table([row]).splitlines()[-1], flush=True)

    states = np.array([r["states"] for r in rows], float)
    times = np.array([r["jax_s"] for r in rows])
    large = states >= 1e4
    result = dict(
        benchmark="soft_bellman value_and_grad (jit) on square colour gridworlds",
        command=" ".join(["python", "benchmarks/bench_soft_bellman.py",
                          *map(shlex.quote, sys.argv[1:] if argv is None else argv)]),
        quick=bool(args.quick), horizon=args.horizon, num_demos=args.demos, slip=args.slip,
        num_actions=5, repeats=args.repeats, dtype="float32",
        machine=dict(platform=platform.platform(), cpus=os.cpu_count(),
                     python=platform.python_version(), jax=jax.__version__,
                     device=str(jax.devices()[0])),
        loglog_slope_all=loglog_slope(states, times),
        loglog_slope_large=loglog_slope(states[large], times[large]) if large.sum() >= 2
        else None,
        rows=rows,
    )
    print()
    print(format_table(rows))
    print(f"log-log slope of time vs S: {result['loglog_slope_all']:.2f} (all sizes)"
          + (f", {result['loglog_slope_large']:.2f} (S >= 1e4)"
             if result["loglog_slope_large"] is not None else ""))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
