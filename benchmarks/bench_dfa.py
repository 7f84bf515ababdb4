"""DFA construction time for goal sequences `F(g1 & F(g2 & ... F gn)) & G !o`.

For n = 2..24 goals (n + 1 atoms, an alphabet of 2 ** (n + 1) labels) it measures:

- `to_dfa` end to end (parse excluded; median and minimum of the repeats): symbolic
  progression with pruned, canonical residuals, guards as cubes, then Moore minimisation on
  decision diagrams (the symbolic alphabet);
- the previous, explicit construction (`to_dfa(explicit=True)` without building the `DFA`
  object): the same progression written into a `(Q, 2 ** n)` table, Moore refinement on the
  table (up to 15 goals: 16 atoms);
- without implication pruning (`simplify=False`), up to 12 goals;
- a per-label baseline: the progression evaluated once for every label of the alphabet (up
  to 8 goals);
- the state counts (residuals before minimisation, states of the minimal DFA: n + 2) and
  the number of guard cubes of the minimal DFA.

Usage:
    python benchmarks/bench_dfa.py [--quick] [--out benchmarks/results/dfa.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bcirl.tasks.ltl import parse, to_dfa
from bcirl.tasks.ltl._construct import minimal_explicit, symbolic_automaton
from bcirl.tasks.ltl._progression import Builder

TARGET_MS_AT_6 = 50.0
TARGET_MS_AT_20 = 1000.0
EXPLICIT_UP_TO = 15  # 16 atoms: the explicit construction's limit
UNPRUNED_UP_TO = 12


def goal_sequence(n: int) -> str:
    """`F(g1 & F(g2 & ... F(gn))) & G !o`."""
    inner = f"g{n}"
    for k in range(n - 1, 0, -1):
        inner = f"g{k} & F({inner})"
    return f"F({inner}) & G !o"


def per_label_construction(formula, atoms: tuple[str, ...]) -> int:
    """Explicit construction: progress every state through each label separately."""
    builder = Builder()
    states = [builder.normal(builder.nnf(formula))]
    ids = {states[0].key: 0}
    i = 0
    while i < len(states):
        symbolic = builder.progress(states[i])
        for label in range(1 << len(atoms)):
            g = symbolic
            for bit, name in enumerate(atoms):
                g = builder.cofactor(g, name, bool(label >> bit & 1))
            target = builder.normal(g)
            if target.key not in ids:
                ids[target.key] = len(states)
                states.append(target)
        i += 1
    return len(states)


def _times_ms(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
    return times


def _median_ms(fn, repeats: int) -> float:
    return statistics.median(_times_ms(fn, repeats))


def run(goals: list[int], repeats: int, baseline_up_to: int, explicit_up_to: int,
        unpruned_up_to: int) -> list[dict]:
    rows = []
    for n in goals:
        formula = parse(goal_sequence(n))
        atoms = tuple(sorted(formula.atoms()))
        to_dfa(formula)  # warm the imports
        dfa = to_dfa(formula)
        few = max(1, repeats // 4)
        row = dict(
            goals=n,
            atoms=len(atoms),
            labels=1 << len(atoms),
            dfa_states=dfa.num_states,
            guard_cubes=sum(len(r) for r in dfa.cubes),
            progression_states=len(symbolic_automaton(formula, atoms)[2]),
            progression_states_unpruned=None,
            to_dfa_ms=None,
            to_dfa_min_ms=None,
            explicit_ms=None,
            explicit_same_dfa=None,
            unpruned_ms=None,
            per_label_ms=None,
        )
        times = _times_ms(lambda f=formula: to_dfa(f), repeats)
        row["to_dfa_ms"], row["to_dfa_min_ms"] = statistics.median(times), min(times)
        if n <= explicit_up_to:
            # the previous pipeline: table rows, Moore on the table (no DFA object built)
            row["explicit_ms"] = _median_ms(
                lambda f=formula, a=atoms: minimal_explicit(f, a, True), few)
            old = to_dfa(formula, explicit=True)
            row["explicit_same_dfa"] = bool(
                old.num_states == dfa.num_states and (old.accepting == dfa.accepting).all()
                and (n > 12 or (old.delta == dfa.delta).all()))
        if n <= unpruned_up_to:
            row["progression_states_unpruned"] = len(
                symbolic_automaton(formula, atoms, simplify=False)[2])
            row["unpruned_ms"] = _median_ms(lambda f=formula: to_dfa(f, simplify=False), few)
        if n <= baseline_up_to:
            row["per_label_ms"] = _median_ms(
                lambda f=formula, a=atoms: per_label_construction(f, a), few)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2-4 goals, few repeats (smoke)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "dfa.json"))
    args = parser.parse_args(argv)
    goals = [2, 3, 4] if args.quick else list(range(2, 25))
    rows = run(goals, repeats=3 if args.quick else 11, baseline_up_to=4 if args.quick else 8,
               explicit_up_to=4 if args.quick else EXPLICIT_UP_TO,
               unpruned_up_to=4 if args.quick else UNPRUNED_UP_TO)
    at6 = [r for r in rows if r["goals"] == 6]
    at20 = [r for r in rows if r["goals"] == 20]
    states = [r["dfa_states"] for r in rows]
    result = dict(
        benchmark="dfa",
        spec="F(g1 & F(g2 & ... F gn)) & G !o",
        quick=args.quick,
        python=sys.version.split()[0],
        machine=platform.machine(),
        processor=platform.processor() or platform.platform(),
        target_ms_at_6_goals=TARGET_MS_AT_6,
        meets_target=bool(at6 and at6[0]["to_dfa_ms"] < TARGET_MS_AT_6) if at6 else None,
        target_ms_at_20_goals=TARGET_MS_AT_20,
        meets_target_at_20=bool(at20[0]["to_dfa_ms"] < TARGET_MS_AT_20) if at20 else None,
        linear_states=bool(states == [r["goals"] + 2 for r in rows]),
        rows=rows,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    header = (f"{'goals':>5} {'atoms':>5} {'labels':>9} {'DFA':>4} {'cubes':>5} {'resid':>5} "
              f"{'to_dfa ms':>10} {'(min)':>6} {'explicit ms':>12} {'unpruned ms':>12} "
              f"{'per-label ms':>13}")
    print(header)

    def fmt(x):
        return "-" if x is None else f"{x:.2f}"

    for r in rows:
        print(f"{r['goals']:>5} {r['atoms']:>5} {r['labels']:>9} {r['dfa_states']:>4} "
              f"{r['guard_cubes']:>5} {r['progression_states']:>5} "
              f"{r['to_dfa_ms']:>10.2f} {r['to_dfa_min_ms']:>6.2f} {fmt(r['explicit_ms']):>12} "
              f"{fmt(r['unpruned_ms']):>12} {fmt(r['per_label_ms']):>13}")
    growth = np.diff(np.log([r["to_dfa_ms"] for r in rows]))
    print(f"states linear in goals: {result['linear_states']}; "
          f"time ratio per extra goal: {np.exp(growth).round(2).tolist()}; "
          f"6 goals under {TARGET_MS_AT_6:.0f} ms: {result['meets_target']}; 20 goals under "
          f"{TARGET_MS_AT_20:.0f} ms: {result['meets_target_at_20']}; wrote {out}")
    return result


if __name__ == "__main__":
    main()
