"""The Office world of the reward-machine papers (Toro Icarte et al. 2018, 2022), with its tasks
written in LTLf, as LTL-gridworld environments (`bcirl.tasks.ltl_gridworld`).

The map (facts from the public `RodrigoToroIcarte/reward_machines` repository, re-expressed):
a 12 x 9 grid of 3 x 3 rooms, cells `(x, y)` with `x` in [0, 12) to the right and `y` in
[0, 9) upwards, state index `y * 12 + x`. Walls surround every room; doors join rooms at
`y = 1` and `y = 7` between every horizontal pair, vertically between `y = 5` and `6` at
`x = 1, 4, 7, 10`, and between `y = 2` and `3` at `x = 1, 10`. Moves are deterministic
(up, right, down, left; into a wall: stay). The agent starts at `(2, 1)`. Propositions:
`a` `(1, 1)`, `b` `(1, 7)`, `c` `(10, 7)`, `d` `(10, 1)`, mail `e` `(7, 4)`, coffee `f`
`(8, 2)` and `(3, 6)`, office `g` `(4, 4)`, plants `n` at `(4, 1)`, `(7, 1)`, `(4, 7)`,
`(7, 7)`, `(1, 4)`, `(10, 4)`. A cell shows at most one proposition, so of the `2 ** 8`
valuations only 9 letters occur (`ltl.alphabet`).

Tasks (the reward machines' reward is 1 on completion; touching a plant ends the episode
with 0; discount 0.9):

    coffee   F(f & F g) & G !n                   bring coffee to the office
    mail     F(e & F g) & G !n                   bring the mail to the office
    abcd     F(a & F(b & F(c & F d))) & G !n     visit a, b, c, d in order
    adcb     F(a & F(d & F(c & F b))) & G !n     visit a, d, c, b in order
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bcirl.models import Environment, InputError, TabularMDP
from bcirl.models import _validation as v

from . import ltl
from . import ltl_gridworld as env_lib

__all__ = ["WIDTH", "HEIGHT", "START", "OBJECTS", "TASKS", "ATOMS", "UP", "RIGHT", "DOWN",
           "LEFT", "office_mdp", "office_labels", "OfficeTask", "office_task"]

WIDTH, HEIGHT = 12, 9
START = (2, 1)
UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
_MOVES = {UP: (0, 1), RIGHT: (1, 0), DOWN: (0, -1), LEFT: (-1, 0)}
OBJECTS = {
    "a": [(1, 1)], "b": [(1, 7)], "c": [(10, 7)], "d": [(10, 1)], "e": [(7, 4)],
    "f": [(8, 2), (3, 6)], "g": [(4, 4)],
    "n": [(4, 1), (7, 1), (4, 7), (7, 7), (1, 4), (10, 4)],
}
ATOMS = tuple(sorted(OBJECTS))
TASKS = {
    "coffee": "F(f & F g) & G !n",
    "mail": "F(e & F g) & G !n",
    "abcd": "F(a & F(b & F(c & F d))) & G !n",
    "adcb": "F(a & F(d & F(c & F b))) & G !n",
}


def _index(x: int, y: int) -> int:
    return y * WIDTH + x


def _blocked(x: int, y: int, action: int) -> bool:
    """Whether a wall stops `action` at `(x, y)`: room borders, except at the doors."""
    dx, dy = _MOVES[action]
    nx, ny = x + dx, y + dy
    if not (0 <= nx < WIDTH and 0 <= ny < HEIGHT):
        return True
    if dx and nx // 3 != x // 3:  # crossing a vertical wall
        return y not in (1, 7)
    if dy and ny // 3 != y // 3:  # crossing a horizontal wall
        low = min(y, ny)
        return not ((low == 5 and x in (1, 4, 7, 10)) or (low == 2 and x in (1, 10)))
    return False


def office_mdp(*, discount: float = 0.9) -> TabularMDP:
    """The deterministic Office grid: 108 cells, 4 actions (up, right, down, left), K = 1.

    Returns:
        A `TabularMDP` with `next_states (108, 4, 1)`, starting at `START`.
    """
    nxt = np.zeros((WIDTH * HEIGHT, 4, 1), np.int32)
    for y in range(HEIGHT):
        for x in range(WIDTH):
            for a, (dx, dy) in _MOVES.items():
                nxt[_index(x, y), a, 0] = _index(x, y) if _blocked(x, y, a) else _index(
                    x + dx, y + dy)
    initial = np.zeros(WIDTH * HEIGHT)
    initial[_index(*START)] = 1.0
    return TabularMDP(nxt, np.ones(nxt.shape, np.float32), initial,
                      np.zeros(WIDTH * HEIGHT, bool), discount=discount)


def office_labels(dfa: ltl.DFA) -> np.ndarray:
    """`(108,)` labels (atom valuations over `dfa.atoms`) of the Office cells.

    Raises:
        InputError: if `dfa` has atoms the Office world does not show.
    """
    unknown = sorted(set(dfa.atoms) - set(ATOMS))
    if unknown:
        raise InputError(f"atom {unknown[0]!r} is not an Office proposition; they are "
                         f"{list(ATOMS)}")
    labels = np.zeros(WIDTH * HEIGHT, np.int64)
    for atom, cells in OBJECTS.items():
        if atom in dfa.atoms:
            for x, y in cells:
                labels[_index(x, y)] |= 1 << dfa.atoms.index(atom)
    return labels


class OfficeTask(NamedTuple):
    """One Office task as an LTL-gridworld environment.

    Attributes:
        name: the task name (a key of `TASKS`) or "custom".
        spec: the LTLf specification.
        dfa: its automaton over `ATOMS`.
        mdp: the Office grid MDP.
        labels: `(S,)` cell valuations.
        params: `ltl_gridworld.EnvParams` (labels are letter ids over the shown letters).
        env: the `bcirl.models.Environment` (tabular: no features).
        prior: `(Q * S,)` reach-avoid value prior V0 (`ltl.heuristic_values`, +1 / 0).
        optimal_return: the optimal discounted return from the start.
        discount: the discount.
    """

    name: str
    spec: str
    dfa: ltl.DFA
    mdp: TabularMDP
    labels: np.ndarray
    params: env_lib.EnvParams
    env: Environment
    prior: np.ndarray
    optimal_return: float
    discount: float


def office_task(name_or_spec: str = "coffee", *, discount: float = 0.9,
                max_steps: int = 1000) -> OfficeTask:
    """Build an Office task: reward 1 on satisfying the specification, 0 otherwise, the
    episode ends on success, on a violation (a plant) or after `max_steps` steps.

    Args:
        name_or_spec: a key of `TASKS` or an LTLf formula over `ATOMS`.
        discount: in (0, 1).
        max_steps: episode length limit, an integer in [1, 1e6].

    Raises:
        InputError: a malformed or unsatisfiable specification (the message lists the task
            names), atoms outside `ATOMS`, or a bad `discount` or `max_steps`.
    """
    if not isinstance(name_or_spec, str):
        raise InputError(f"an Office task is one of {sorted(TASKS)} or an LTLf formula over "
                         f"{list(ATOMS)}, got {name_or_spec!r}")
    max_steps = v.integer_in("max_steps", max_steps, 1, 10**6)
    discount = v.real_scalar("discount", discount, low=0.0, high=1.0, expected="lie in (0, 1)")
    name = name_or_spec if name_or_spec in TASKS else "custom"
    spec = TASKS.get(name_or_spec, name_or_spec)
    try:
        dfa = ltl.check_satisfiable(ltl.to_dfa(spec, atoms=ATOMS))
    except InputError as err:  # e.g. a misspelt task name, read as a formula
        raise InputError(f"{err} (the Office tasks are {sorted(TASKS)}; anything else is read "
                         f"as an LTLf formula over {list(ATOMS)})") from None
    mdp = office_mdp(discount=discount)
    labels = office_labels(dfa)
    letters, ids = ltl.alphabet(labels)
    params = env_lib.make_params(mdp, ids, dfa.table(letters), dfa.accepting, dfa.initial,
                                 width=WIDTH, start=_index(*START), success_reward=1.0,
                                 sink_penalty=0.0, max_steps=max_steps)
    env = env_lib.environment(params)._replace(features=None)
    prior = ltl.heuristic_values(mdp, labels, dfa, success_reward=1.0, obstacle_penalty=0.0,
                                 discount=discount)
    start = _index(*START)
    start_q = dfa.step(dfa.initial, int(labels[start]))
    best = float(env_lib.optimal_values(params, discount)[start_q, start])
    return OfficeTask(name, spec, dfa, mdp, labels, params, env,
                      np.asarray(prior, np.float32).reshape(-1), best, discount)
