"""Smoke test for benchmarks/highway_partition_probe.py's record, on the small EM problem
(its three experts stand in for the three driver behaviours; no simulator runs)."""

from types import SimpleNamespace

import numpy as np
import pytest


@pytest.mark.xdist_group("small_em")  # its EM fit is the small_em fixture's program
def test_a_record_compares_the_true_partition_with_em(small_em, load_benchmark):
    probe = load_benchmark("highway_partition_probe")
    def stand_in(seed):
        task, demos, labels = small_em.data(seed, num_experts=3)
        return SimpleNamespace(mdp=task.mdp, features=task.features, demos=demos,
                               labels=labels)

    data, held = stand_in(1), stand_in(2)
    record = probe.probe(data, held, 3.0, 0, em_kw=small_em.em_kw)
    assert record["seed"] == 0 and record["prior_scale"] == 3.0
    assert record["em_clusters"] == len(record["members"]) >= 1
    # Every demonstration is in one cluster, counted under its own behaviour.
    np.testing.assert_array_equal(np.sum(record["members"], axis=0),
                                  np.bincount(np.asarray(data.labels), minlength=3))
    for name in ("truth_ari_aggressive_evasive", "em_ari_aggressive_evasive", "em_ari",
                 "held_out_ari_aggressive_evasive"):
        assert -1 <= record[name] <= 1, name
    assert record["truth_log_likelihood"] < 0 and record["em_log_likelihood"] < 0



def test_blocked_lane_changes_crash_with_the_given_probability(load_benchmark):
    import dataclasses

    from bcirl.models import TabularMDP
    from bcirl.tasks.highway import SimulatorConfig
    from bcirl.tasks.highway.abstraction import Abstraction
    from bcirl.tasks.highway.simulator import LANE_LEFT, LANE_RIGHT

    @dataclasses.dataclass(frozen=True)
    class Data:  # stands in for HighwayData
        mdp: TabularMDP
        abstraction: Abstraction

    probe = load_benchmark("highway_partition_probe")
    abstraction = Abstraction.for_config(SimulatorConfig())
    succ, base = abstraction.neighbourhood()
    n = abstraction.num_states
    mdp = TabularMDP(succ, base.astype(np.float32), np.full(n, 1.0 / n, np.float32),
                     np.zeros(n, bool), horizon=5)
    out = probe.with_dangerous_blocked_changes(Data(mdp, abstraction), 0.5).mdp
    probs, crash = np.asarray(out.next_probs), n - 1
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-6)
    states = np.arange(crash)
    _, _, _, left_free, right_free = abstraction.decode(states)
    p_crash = np.where(succ == crash, probs, 0.0).sum(-1)
    for action, free in ((LANE_LEFT, left_free), (LANE_RIGHT, right_free)):
        np.testing.assert_allclose(p_crash[states[free == 0], action], 0.5, atol=1e-6)
        # free sides and the other actions keep the base measure
        np.testing.assert_array_equal(probs[states[free == 1], action],
                                      base[states[free == 1], action].astype(np.float32))
    others = [a for a in range(5) if a not in (LANE_LEFT, LANE_RIGHT)]
    np.testing.assert_array_equal(probs[:, others], base[:, others].astype(np.float32))


@pytest.mark.parametrize("argv, message", [
    (["--blocked-crash", "1.5"], "--blocked-crash must be a probability"),
    (["--blocked-crash", "nan"], "--blocked-crash must be a probability"),
    (["--alpha", "0"], "--alpha must be a positive number"),
    (["--alpha", "nan"], "--alpha must be a positive number"),
    (["--prior-scales", "5", "-1"], "--prior-scales must be positive"),
    (["--seeds", "-3"], "--seeds must be whole numbers"),
])
def test_bad_options_are_refused_with_one_line_before_any_simulation(argv, message, capsys,
                                                                      load_benchmark):
    probe = load_benchmark("highway_partition_probe")
    with pytest.raises(SystemExit) as exit_info:
        probe.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and message in err and "Traceback" not in err
