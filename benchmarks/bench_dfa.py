"""DFA construction time for goal sequences `F(g1 & F(g2 & ... F gn)) & G !o`.

For n = 2..8 goals (n + 1 atoms, an alphabet of 2 ** (n + 1) labels) it measures:

- `to_dfa` end to end (parse excluded; median and minimum of the repeats): symbolic
  progression with pruned, canonical residuals, then Moore minimisation;
- the same without implication pruning (`simplify=False`: canonical flattening and DNF only);
- a per-label baseline: the same progression (and caches) evaluated once for every label of
  the alphabet, as an explicit construction would; it grows with the alphabet;
- the state counts: residuals before minimisation and states of the minimal DFA (n + 2).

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
from bcirl.tasks.ltl._progression import Builder
from bcirl.tasks.ltl.dfa import progression_automaton

TARGET_MS_AT_6 = 50.0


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


def run(goals: list[int], repeats: int, baseline_up_to: int) -> list[dict]:
    rows = []
    for n in goals:
        formula = parse(goal_sequence(n))
        atoms = tuple(sorted(formula.atoms()))
        to_dfa(formula)  # warm the imports
        dfa = to_dfa(formula)
        raw = len(progression_automaton(formula, atoms)[2])
        raw_plain = len(progression_automaton(formula, atoms, simplify=False)[2])
        row = dict(
            goals=n,
            atoms=len(atoms),
            labels=1 << len(atoms),
            dfa_states=dfa.num_states,
            progression_states=raw,
            progression_states_unpruned=raw_plain,
            to_dfa_ms=None,
            to_dfa_min_ms=None,
            unpruned_ms=_median_ms(lambda f=formula: to_dfa(f, simplify=False),
                                   max(1, repeats // 4)),
            per_label_ms=None,
        )
        times = _times_ms(lambda f=formula: to_dfa(f), repeats)
        row["to_dfa_ms"], row["to_dfa_min_ms"] = statistics.median(times), min(times)
        if n <= baseline_up_to:
            row["per_label_ms"] = _median_ms(
                lambda f=formula, a=atoms: per_label_construction(f, a), max(1, repeats // 4))
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2-4 goals, few repeats (smoke)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "dfa.json"))
    args = parser.parse_args(argv)
    goals = [2, 3, 4] if args.quick else list(range(2, 9))
    rows = run(goals, repeats=3 if args.quick else 21, baseline_up_to=4 if args.quick else 8)
    at6 = [r for r in rows if r["goals"] == 6]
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
        linear_states=bool(states == [r["goals"] + 2 for r in rows]),
        rows=rows,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    header = (f"{'goals':>5} {'atoms':>5} {'labels':>6} {'DFA':>4} {'resid':>5} {'unpr':>5} "
              f"{'to_dfa ms':>10} {'(min)':>6} {'unpruned ms':>12} {'per-label ms':>13}")
    print(header)
    for r in rows:
        per_label = "-" if r["per_label_ms"] is None else f"{r['per_label_ms']:.2f}"
        print(f"{r['goals']:>5} {r['atoms']:>5} {r['labels']:>6} {r['dfa_states']:>4} "
              f"{r['progression_states']:>5} {r['progression_states_unpruned']:>5} "
              f"{r['to_dfa_ms']:>10.2f} {r['to_dfa_min_ms']:>6.2f} {r['unpruned_ms']:>12.2f} "
              f"{per_label:>13}")
    growth = np.diff(np.log([r["to_dfa_ms"] for r in rows]))
    print(f"states linear in goals: {result['linear_states']}; "
          f"time ratio per extra goal: {np.exp(growth).round(2).tolist()}; "
          f"6 goals under {TARGET_MS_AT_6:.0f} ms: {result['meets_target']}; wrote {out}")
    return result


if __name__ == "__main__":
    main()
