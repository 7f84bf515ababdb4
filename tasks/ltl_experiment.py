"""One temporal-logic experiment: a specification on a labelled grid, as an environment with a
heuristic value prior (Rajasekaran, part II).

    experiment = build_experiment("F(r1 & F(r2 & F r3)) & G !o", thesis_grid())
    experiment.env       # a bcirl.models.Environment over product observations q * S + s
    experiment.prior     # (Q * S,) heuristic values V0 from the reach-avoid decomposition

Any RL learner that takes an `Environment` trains on it; `bcirl.experiments.compare` runs
the actor-critic with and without the prior.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bcirl.models import Environment, InputError, TabularMDP

from . import ltl
from . import ltl_gridworld as env_lib
from .gridworld import grid_mdp
from .ltl_layout import THESIS_SPEC, GridLayout, thesis_grid

__all__ = ["Experiment", "build_experiment"]


class Experiment(NamedTuple):
    """Everything one specification-on-a-grid experiment needs.

    Attributes:
        spec: the specification text.
        layout: the grid layout.
        dfa: its automaton (`bcirl.tasks.ltl.DFA`).
        mdp: the grid MDP.
        labels: `(S,)` cell labels.
        params: `ltl_gridworld.EnvParams`.
        env: the `bcirl.models.Environment`.
        prior: `(Q * S,)` heuristic values V0 from the reach-avoid decomposition.
        discount: the discount shared by the prior and the learner.
    """

    spec: str
    layout: GridLayout
    dfa: ltl.DFA
    mdp: TabularMDP
    labels: np.ndarray
    params: env_lib.EnvParams
    env: Environment
    prior: np.ndarray
    discount: float


def build_experiment(spec: str = THESIS_SPEC, layout: GridLayout | None = None, *,
                     discount: float = 0.99) -> Experiment:
    """Parse `spec`, build its DFA, label the grid, and compute the heuristic prior.

    Args:
        spec: an LTLf specification over the layout's region names.
        layout: the grid (default `thesis_grid()`); regions the specification does not
            mention are ignored.
        discount: discount of the prior and of the learner, in (0, 1).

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
    letters, ids = ltl.alphabet(labels)
    params = env_lib.make_params(mdp, ids, dfa.table(letters), dfa.accepting, dfa.initial,
                                 width=layout.shape[1], start=layout.start_index,
                                 max_steps=layout.max_steps)
    start_q = dfa.step(dfa.initial, int(labels[layout.start_index]))
    best = float(env_lib.optimal_values(params, discount)[start_q, layout.start_index])
    if best <= 0.0:
        raise InputError(f"the specification {spec!r} cannot be satisfied on this grid from "
                         f"the start cell {list(layout.start)}")
    prior = np.asarray(ltl.heuristic_values(mdp, labels, dfa, discount=discount), float)
    return Experiment(spec, layout, dfa, mdp, labels, params, env_lib.environment(params),
                      prior.reshape(-1), discount)
