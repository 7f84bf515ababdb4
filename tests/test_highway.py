"""Tests for tasks/highway (simulator, rollouts, dataset) and `bcirl tasks highway generate`:
these run highway-env, so episodes are kept to a few steps."""

import numpy as np
import pytest

from bcirl.cli import main
from bcirl.demo import _data_path
from bcirl.models import InputError, load_demos, load_label_names, load_mdp
from bcirl.models.jsonio import read_json
from bcirl.tasks.highway import (
    BEHAVIOURS,
    EXPLORER,
    SimulatorConfig,
    generate_highway,
    run_episodes,
)
from bcirl.tasks.highway.simulator import VIEW_FIELDS

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("highway")

SHORT = SimulatorConfig(duration=4)
# five episodes on two workers: two slots finish together when one episode is left
DRIVERS = ("aggressive", "evasive", "neither", "evasive", EXPLORER)


@pytest.fixture(scope="module")
def episodes():
    return run_episodes(DRIVERS, seed=5, config=SHORT)


def test_episodes_are_recorded_consistently(episodes):
    E, T = len(DRIVERS), SHORT.duration
    assert episodes.views.shape == (E, T + 1, len(VIEW_FIELDS))
    assert episodes.actions.shape == (E, T) and episodes.drivers == DRIVERS
    assert ((1 <= episodes.steps) & (episodes.steps <= T)).all()
    for e, n in enumerate(episodes.steps):
        assert not episodes.views[e, n + 1:].any() and not episodes.actions[e, n:].any()
        assert (n == T) or episodes.crashed[e]  # only a crash ends an episode early
    assert episodes.steps_per_second > 0


def test_same_seed_same_episodes_with_one_or_two_workers(episodes):
    again = run_episodes(DRIVERS, seed=5, config=SHORT)
    parallel = run_episodes(DRIVERS, seed=5, config=SHORT, workers=2)
    other = run_episodes(DRIVERS, seed=6, config=SHORT)
    for run in (again, parallel):
        np.testing.assert_array_equal(run.views, episodes.views)
        np.testing.assert_array_equal(run.actions, episodes.actions)
    assert not np.array_equal(other.views, episodes.views)


def test_bad_runs_are_refused():
    with pytest.raises(InputError, match="unknown driver"):
        run_episodes(["calm"], seed=0, config=SHORT)
    with pytest.raises(InputError, match="no episodes"):
        run_episodes([], seed=0, config=SHORT)
    with pytest.raises(InputError, match="workers"):
        run_episodes(["evasive"], seed=0, config=SHORT, workers=0)
    with pytest.raises(InputError, match="seed"):
        generate_highway(-1)
    with pytest.raises(InputError, match="per_behaviour"):
        generate_highway(0, per_behaviour=(1, 2))
    with pytest.raises(InputError, match="no demonstrations"):
        generate_highway(0, per_behaviour=(0, 0, 0))
    with pytest.raises(InputError, match="exploration"):
        generate_highway(0, exploration=-1)
    with pytest.raises(InputError, match="smoothing"):
        generate_highway(0, smoothing=float("nan"))
    with pytest.raises(InputError, match="pooled must be True or False"):
        generate_highway(0, pooled="no")
    with pytest.raises(InputError, match="lanes"):
        SimulatorConfig(lanes=1)
    with pytest.raises(InputError, match="target_speeds"):
        SimulatorConfig(target_speeds=(10.0, 20.0, 25.0))


def test_generated_data_fits_its_mdp():
    data = generate_highway(3, per_behaviour=(2, 1, 1), exploration=2, config=SHORT)
    assert data.demos.num_demos == 4 and sorted(data.labels.tolist()) == [0, 0, 1, 2]
    assert data.label_names == BEHAVIOURS
    # every recorded step is possible under the estimate and available (a no-op is IDLE)
    assert data.report["no_ops"] == "mask" and data.mdp.action_mask is not None
    data.demos.check_mdp(data.mdp)
    embedded, _ = load_mdp(_data_path("highway/mdp.npz"))
    data.demos.check_mdp(embedded)  # and under the embedded data's independent estimate
    assert data.features.names == ("speed", "speed_squared", "headway", "lane_change",
                                   "right_lane", "collision")
    # every step of the 4 demonstrations and the 2 exploring episodes is one observed transition
    assert data.report["transitions"] == data.report["steps"] > int(data.episodes.steps.sum())
    assert data.report["outside_neighbourhood"] == 0 and data.mdp.horizon == SHORT.duration


def test_cli_generate_writes_the_contract(tmp_path, capsys):
    out = tmp_path / "hw"
    args = ["tasks", "highway", "generate", "--episodes", "3", "--exploration", "1",
            "--duration", "3", "--workers", "1", "--seed", "4", "--out", str(out)]
    assert main(args) == 0
    assert "3 demonstrations" in capsys.readouterr().out
    mdp, features = load_mdp(out / "mdp.npz")
    demos, labels = load_demos(out / "demos.npz")
    assert load_label_names(out / "demos.npz") == BEHAVIOURS
    assert mdp.num_states == 301 and demos.num_demos == 3 and sorted(labels.tolist()) == [0, 1, 2]
    demos.check_mdp(mdp)
    assert read_json(out / "report.json")["seed"] == 4
    first = np.load(out / "demos.npz")["states"]
    assert main(args) == 0  # a previous output of the same command is replaced
    np.testing.assert_array_equal(np.load(out / "demos.npz")["states"], first)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("keep me")
    assert main(args[:-1] + [str(tmp_path / "other")]) == 2
    assert "notes.txt" in capsys.readouterr().err


def test_label_names_round_trip_and_checks(tmp_path):
    data_path = tmp_path / "d.npz"
    states = np.zeros((2, 3), np.int32)
    from bcirl.models import Demonstrations

    demos = Demonstrations(states, states, np.array([3, 3], np.int32))
    demos.save(data_path, np.array([0, 1]), ("a", "b"))
    assert load_label_names(data_path) == ("a", "b")
    with pytest.raises(InputError, match=r"label index 2 at \(1,\), outside \[0, 2\)"):
        demos.save(data_path, np.array([0, 2]), ("a", "b"))
    with pytest.raises(InputError, match="label_names need labels"):
        demos.save(data_path, None, ("a",))
    for bad in ("ab", ("a", "a"), (), ("a", 1)):
        with pytest.raises(InputError, match="label_names must"):
            demos.save(data_path, np.array([0, 0]), bad)
    np.savez(data_path, states=states, actions=states, lengths=np.array([3, 3]),
             labels=np.array([0, 2]), label_names=np.array(["a", "b"]))  # written by hand
    with pytest.raises(InputError, match=r"labels must be integers in \[0, 2\)"):
        load_label_names(data_path)
    demos.save(data_path)
    assert load_label_names(data_path) == ()


def test_crashes_end_demonstrations_inside_the_horizon_only():
    """A crash after action t-1 < T-1 is step t in the crashed state (no-op action); a crash
    on the last action falls beyond the horizon."""
    from bcirl.tasks.highway import Abstraction, Episodes, demonstrations_of

    ab = Abstraction.for_config(SHORT)
    T = SHORT.duration
    states = np.full((3, T + 1), -1)
    states[0, :3] = [5, 6, ab.crashed]            # crashed after 2 actions
    states[1, :T + 1] = [5, 6, 7, 8, ab.crashed]  # crashed on the last action
    states[2, :T + 1] = [5, 6, 7, 8, 9]           # drove the whole episode
    actions = np.array([[3, 0, 0, 0], [1, 2, 3, 4], [4, 4, 4, 4]])
    episodes = Episodes(np.zeros((3, T + 1, len(VIEW_FIELDS))), actions,
                        np.array([2, 4, 4]), ("a", "b", "c"), 1.0)
    demos = demonstrations_of(states, episodes, ab)
    np.testing.assert_array_equal(demos.lengths, [3, 4, 4])
    np.testing.assert_array_equal(demos.states[0, :3], [5, 6, ab.crashed])
    np.testing.assert_array_equal(demos.actions[0, :3], [3, 0, 1])  # the crash step: IDLE
    np.testing.assert_array_equal(demos.states[1], [5, 6, 7, 8])
    np.testing.assert_array_equal(demos.actions[1], [1, 2, 3, 4])


def test_rendered_frames_are_drawn_headless(monkeypatch):
    from bcirl.tasks.highway import make_env

    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # what CI sets; it would draw black frames
    env = make_env(SHORT, render=True)
    env.reset(seed=1)
    env.step(1)
    frame = env.render()
    env.close()
    assert frame.shape == (150, 600, 3) and frame.mean() > 50  # road, lanes and cars drawn
