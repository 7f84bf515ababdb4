"""`bcirl ltl`: an LTL-accelerated actor-critic on a labelled gridworld, with and without the
heuristic value prior (Rajasekaran, part II).

    bcirl ltl --spec "F(r1 & F(r2 & F r3)) & G !o" [--grid FILE] [--steps N] [--seeds K]
              --out DIR

writes `DIR/curves.json` and `DIR/curves.png` and prints the environment steps to 90%
success of each variant. `--grid FILE` is a JSON layout (see `bcirl.tasks.ltl_layout`);
without it the thesis grid is used.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any, NamedTuple

import jax
import numpy as np

from bcirl.inference import actor_critic as ac
from bcirl.models import InputError, TabularMDP
from bcirl.tasks import ltl
from bcirl.tasks import ltl_gridworld as env_lib
from bcirl.tasks.gridworld import grid_mdp
from bcirl.tasks.ltl_layout import THESIS_SPEC, GridLayout, load_layout, thesis_grid

__all__ = ["Experiment", "build_experiment", "compare", "summarise", "plot_curves",
           "add_arguments", "run"]

VARIANTS = ("prior", "no_prior")
MLP_LR = 0.003  # Adam learning rate for --network mlp (the tabular defaults are larger)


class Experiment(NamedTuple):
    """Everything one specification-on-a-grid experiment needs.

    Attributes:
        spec: the specification text.
        layout: the grid layout.
        dfa: its automaton (`bcirl.tasks.ltl.DFA`).
        mdp: the grid MDP.
        labels: `(S,)` cell labels.
        params: `EnvParams`.
        env: the `actor_critic.Environment`.
        prior: `(Q * S,)` heuristic values V0 from the reach-avoid decomposition.
        discount: the discount shared by the prior and the learner.
    """

    spec: str
    layout: GridLayout
    dfa: Any
    mdp: TabularMDP
    labels: np.ndarray
    params: env_lib.EnvParams
    env: ac.Environment
    prior: np.ndarray
    discount: float


def build_experiment(spec: str = THESIS_SPEC, layout: GridLayout | None = None, *,
                     discount: float = 0.99) -> Experiment:
    """Parse `spec`, build its DFA, label the grid, and compute the heuristic prior.

    Raises:
        InputError: a malformed or unsatisfiable specification, an atom with no region on the
            grid, or a specification that cannot be satisfied from the start cell.
    """
    layout = thesis_grid() if layout is None else layout
    dfa = ltl.check_satisfiable(ltl.to_dfa(spec))
    missing = [a for a in dfa.atoms if a not in layout.regions]
    if missing:
        raise InputError(f"atom {missing[0]!r} of the specification has no region on the grid "
                         f"(regions: {sorted(layout.regions)})")
    regions = {a: list(layout.regions[a]) for a in dfa.atoms}
    labels = ltl.labels_from_regions(layout.shape, regions, dfa)
    mdp = grid_mdp(*layout.shape, slip=layout.slip, discount=discount)
    params = env_lib.make_params(mdp, labels, dfa.delta, dfa.accepting, dfa.initial,
                                 width=layout.shape[1], start=layout.start_index,
                                 max_steps=layout.max_steps)
    start_q = int(dfa.delta[dfa.initial, labels[layout.start_index]])
    best = float(env_lib.optimal_values(params, discount)[start_q, layout.start_index])
    if best <= 0.0:
        raise InputError(f"the specification {spec!r} cannot be satisfied on this grid from "
                         f"the start cell {list(layout.start)}")
    prior = np.asarray(ltl.heuristic_values(mdp, labels, dfa, discount=discount), float)
    env = ac.Environment(env_lib.reset_env, env_lib.step, env_lib.num_observations(params),
                         mdp.num_actions, env_lib.observation_features(params))
    return Experiment(spec, layout, dfa, mdp, labels, params, env, prior.reshape(-1), discount)


def compare(key: jax.Array, experiment: Experiment, config: ac.ActorCriticConfig,
            priors: dict[str, np.ndarray] | None = None) -> dict[str, ac.TrainResult]:
    """Train `config.num_seeds` runs per variant with one compiled `train`.

    Args:
        key: PRNG key (the same seeds for every variant).
        experiment: from `build_experiment`.
        config: learner hyperparameters.
        priors: variant name -> `(P,)` prior; default the heuristic prior and zeros.

    Returns:
        variant name -> `TrainResult`.
    """
    if priors is None:
        priors = {"prior": experiment.prior, "no_prior": np.zeros_like(experiment.prior)}
    train = ac.make_train(config, experiment.env, experiment.params)
    return {name: jax.block_until_ready(train(key, p)) for name, p in priors.items()}


def _band(x: np.ndarray) -> dict[str, list[float]]:
    return {"mean": np.mean(x, 0).tolist(), "p5": np.percentile(x, 5, 0).tolist(),
            "p95": np.percentile(x, 95, 0).tolist()}


def summarise(results: dict[str, ac.TrainResult], *, threshold: float = 0.9,
              window: int = 4) -> dict[str, dict]:
    """Curves (mean and 5/95% band over seeds) and steps-to-`threshold` per variant."""
    out = {}
    for name, res in results.items():
        m = jax.tree.map(np.asarray, res.metrics)
        rate = ac.rolling_success_rate(m, window)
        returns = ac.rolling_mean_return(m, window)
        steps = ac.steps_to_success(m, threshold, window)
        finite = np.isfinite(steps)
        out[name] = {
            "env_steps": m.env_steps[0].tolist(),
            "success_rate": _band(rate),
            "return": _band(returns),
            "steps_to_threshold": [float(s) if np.isfinite(s) else None for s in steps],
            "median_steps_to_threshold": float(np.median(steps)) if finite.mean() > 0.5
            else None,
            "reached": int(finite.sum()),
            "seeds": int(len(steps)),
        }
    return out


def plot_curves(summary: dict[str, dict], path: str | None = None, *, axes=None,
                title: str = "", threshold: float = 0.9):
    """Success rate and mean return vs environment steps, mean and 5-95% band per variant.

    Args:
        summary: from `summarise`.
        path: where to save a PNG (only when `axes` is None).
        axes: two matplotlib axes to draw into (e.g. from `plt.subplots(1, 2)`); default a
            new figure (no pyplot, so no backend is touched).
        title: figure title.
        threshold: drawn as a dashed line on the success panel.

    Returns:
        The matplotlib `Figure`.
    """
    from matplotlib.figure import Figure

    if axes is None:
        fig = Figure(figsize=(10, 3.8))
        axes = fig.subplots(1, 2)
    fig = axes[0].figure
    labels = {"prior": "heuristic critic init (V0)", "no_prior": "no prior"}
    for name, s in summary.items():
        steps = np.asarray(s["env_steps"])
        for ax, key in zip(axes, ("success_rate", "return"), strict=True):
            band = s[key]
            line, = ax.plot(steps, band["mean"], label=labels.get(name, name))
            ax.fill_between(steps, band["p5"], band["p95"], color=line.get_color(), alpha=0.2)
    axes[0].axhline(threshold, color="grey", lw=0.8, ls="--")
    axes[0].set(xlabel="environment steps (per seed)", ylabel="success rate", ylim=(-0.02, 1.02))
    axes[1].set(xlabel="environment steps (per seed)", ylabel="episode return")
    axes[0].legend(loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `ltl` command's arguments to `parser`."""
    parser.add_argument("--spec", default=THESIS_SPEC,
                        help=f"LTLf specification (default: {THESIS_SPEC!r})")
    parser.add_argument("--grid", default=None, metavar="FILE",
                        help="grid layout JSON: {shape, start, regions {atom: [[r, c], ...]}, "
                             "slip?, max_steps?} (default: the thesis grid)")
    parser.add_argument("--steps", type=int, default=1_000_000, metavar="N",
                        help="environment steps per seed and variant (default 1000000)")
    parser.add_argument("--seeds", type=int, default=16, metavar="K",
                        help="independent seeds per variant (default 16)")
    parser.add_argument("--envs", type=int, default=64, help="environments per seed")
    parser.add_argument("--network", choices=("tabular", "mlp"), default="tabular")
    parser.add_argument("--prior-mode", choices=("init", "shaping"), default="init",
                        help="critic initialisation (init) or potential-based shaping")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")


def run(args: argparse.Namespace) -> int:
    """Run the comparison; write `curves.json` and `curves.png`; print steps to 90% success.

    Raises:
        InputError: bad specification, grid file or numbers (the CLI prints it, exit 2).
    """
    if args.steps < 1 or args.seeds < 1 or args.envs < 1:
        raise InputError("--steps, --seeds and --envs must be >= 1")
    layout = load_layout(args.grid) if args.grid else thesis_grid()
    experiment = build_experiment(args.spec, layout)
    base = ac.ActorCriticConfig()
    per_update = args.envs * base.num_steps
    config = ac.ActorCriticConfig(num_seeds=args.seeds, num_envs=args.envs,
                                  num_updates=max(1, -(-args.steps // per_update)),
                                  network=args.network, prior=args.prior_mode,
                                  discount=experiment.discount,
                                  **(dict(actor_lr=MLP_LR, critic_lr=MLP_LR)
                                     if args.network == "mlp" else {}))
    os.makedirs(args.out, exist_ok=True)
    results = compare(jax.random.key(args.seed), experiment, config)
    summary = summarise(results)
    medians = {k: v["median_steps_to_threshold"] for k, v in summary.items()}
    speedup = (medians["no_prior"] / medians["prior"]
               if medians["prior"] and medians["no_prior"] else None)
    record = {"spec": args.spec, "grid": {"shape": list(layout.shape),
                                          "start": list(layout.start),
                                          "regions": {a: [list(c) for c in cells]
                                                      for a, cells in layout.regions.items()},
                                          "slip": layout.slip, "max_steps": layout.max_steps},
              "automaton_states": experiment.dfa.num_states,
              "config": {k: getattr(config, k) for k in config.__dataclass_fields__},
              "threshold": 0.9, "variants": summary, "speedup_median": speedup}
    with open(os.path.join(args.out, "curves.json"), "w") as f:
        json.dump(record, f, indent=1)
    plot_curves(summary, os.path.join(args.out, "curves.png"), title=args.spec)
    for name in VARIANTS:
        s = summary[name]
        median = s["median_steps_to_threshold"]
        text = f"{median:,.0f}" if median is not None else f"> {config.num_updates * per_update:,}"
        print(f"{name:>8}: median env steps to 90% success {text} "
              f"({s['reached']}/{s['seeds']} seeds reached it)")
    if speedup is not None:
        print(f"speed-up with the prior: {speedup:.1f}x")
    return 0
