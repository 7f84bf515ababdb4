"""`bcirl ltl` beyond the explicit table's 16 atoms: a 17-goal specification (18 atoms, so
`dfa.delta` cannot exist and every step goes through `dfa.table(letters)`) trains end to end,
and on a grid where the goals come in two groups of cells it learns exactly what the
equivalent 2-goal specification learns: the same letters drive the same reachable automaton
states, so the curves agree number for number."""

import json

from bcirl import cli

GOALS = [f"g{i:02d}" for i in range(17)]
LAYOUT = {"shape": [4, 5], "start": [3, 0], "max_steps": 30}
RUN = ["--steps", "20000", "--seeds", "2", "--envs", "16", "--seed", "3"]


def _sequence(goals):
    formula = goals[-1]
    for g in reversed(goals[:-1]):
        formula = f"{g} & F({formula})"
    return f"F({formula}) & G !o"


def test_seventeen_goals_train_as_their_two_goal_equivalent(tmp_path, capsys):
    wide = {g: [[3, 4]] for g in GOALS[:9]} | {g: [[0, 4]] for g in GOALS[9:]}
    narrow = {"b": [[3, 4]], "a": [[0, 4]]}
    records = {}
    for name, regions, spec in (("wide", wide, _sequence(GOALS)),
                                ("narrow", narrow, "F(b & F a) & G !o")):
        grid = tmp_path / f"{name}.json"
        grid.write_text(json.dumps(LAYOUT | {"regions": regions | {"o": [[1, 1], [2, 1]]}}))
        out = tmp_path / name
        assert cli.main(["ltl", "--spec", spec, "--grid", str(grid), *RUN, "--out",
                         str(out)]) == 0, capsys.readouterr().err
        records[name] = json.loads((out / "curves.json").read_text())
    assert records["wide"]["automaton_states"] == 19 and len(GOALS) + 1 > 16  # n + 2 states
    assert records["narrow"]["automaton_states"] == 4
    for variant in ("prior", "no_prior"):
        a, b = records["wide"]["variants"][variant], records["narrow"]["variants"][variant]
        assert a["success_rate"] == b["success_rate"] and a["return"] == b["return"]
        assert a["steps_to_threshold"] == b["steps_to_threshold"]
    assert records["wide"]["variants"]["prior"]["reached"] == 2
