"""`bcirl demo` (the main job: behaviour clustering of highway-env drivers) run as a user runs
it, and its fits checked on freshly generated highway-env data.

The fresh data uses seed 2027, chosen before it was ever run (the embedded data is seed 0,
the one the drivers and features were developed on); `benchmarks/bench_highway_env.py`
refits from scratch on seeds 101-103.
"""

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.demo import _data_path
from bcirl.inference.metrics import adjusted_rand_index
from bcirl.inference.prediction import predict_clusters
from bcirl.models import load_mdp
from bcirl.models.soft_bellman import log_policy
from bcirl.models.visitation import state_action_visitation
from bcirl.tasks.highway import BEHAVIOURS, episode_states, generate_highway, transition_counts

BCIRL = os.path.join(os.path.dirname(sys.executable), "bcirl")
FRESH_SEED = 2027
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("highway_demo")]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`bcirl demo` with no display, its own CLI cache off: it shares the test run's JAX
    compilation cache (see conftest), as a second run on a user's machine would."""
    tmp = tmp_path_factory.mktemp("demo")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "SDL_VIDEODRIVER")}
    env.update(JAX_PLATFORMS="cpu")
    out = tmp / "demo"
    proc = subprocess.run([BCIRL, "demo", "--out", str(out)], capture_output=True, text=True,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout, out


@pytest.fixture(scope="module")
def fresh():
    return generate_highway(FRESH_SEED, per_behaviour=(10, 10, 5), exploration=0)


def test_demo_prints_the_table_and_writes_the_report(demo):
    stdout, out = demo
    row = {line.split()[0]: line.split() for line in stdout.splitlines()
           if line.startswith(("MaxEnt (one", "DP mixture"))}
    maxent_ll, em_ll = float(row["MaxEnt"][4]), float(row["DP"][4])
    assert em_ll > maxent_ll  # the mixture explains the demonstrations better
    report = json.loads((out / "report.json").read_text())
    assert report["log_likelihood"]["em"] == pytest.approx(em_ll, abs=0.06)
    assert report["ari_aggressive_evasive"] >= 0.9 and "aggressive vs evasive" in stdout
    for name in ("maxent/summary.json", "em/summary.json", "weights.png", "assignments.png",
                 "assignments.csv", "trajectories.png", "likelihood.png"):
        assert (out / name).stat().st_size > 0, name
    em = json.loads((out / "em" / "summary.json").read_text())
    assert em["num_clusters"] == len(report["clusters"]) and len(em["assignments"]) == 50
    csv = np.loadtxt(out / "assignments.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(csv[:, 1:], np.array(em["responsibilities"]), atol=1e-6)


def test_the_learned_weights_make_sense(demo):
    report = json.loads((demo[1] / "report.json").read_text())
    by_majority = {max(c["members"], key=c["members"].get): c for c in report["clusters"]}
    aggressive, evasive = by_majority["aggressive"], by_majority["evasive"]
    assert aggressive["weights"]["speed"] > evasive["weights"]["speed"]
    assert aggressive["weights"]["headway"] < evasive["weights"]["headway"]
    # Every behaviour avoids crashing: its soft-optimal driver crashes within the horizon less
    # than half as often as a uniformly random one, the evasive one least. (A crash ends the
    # episode, so the forfeited per-step rewards deter it too, not only the collision weight:
    # the evasive cluster's is small.) The random driver picks uniformly among each state's
    # available actions. Measured with the no-op actions masked: 0.23, 0.03, 0.10
    # (aggressive, evasive, neither) against 0.60 (tied: 0.22, 0.03, 0.09 against 0.54,
    # the uniform policy over all 5 actions; estimated apart: 0.23, 0.04, 0.11 and 0.58).
    mdp, features = load_mdp(_data_path("highway/mdp.npz"))
    crash = np.asarray(mdp.to_dense())[:, :, -1].copy()
    crash[-1] = 0.0  # the crashed state's self-loop is not a new crash

    def crash_probability(policy):  # expected crash transitions = P(crash within T)
        return float((np.asarray(state_action_visitation(mdp, policy)) * crash).sum())

    available = np.asarray(mdp.action_mask, float)  # the embedded MDP masks the no-ops
    random = crash_probability(jnp.asarray(available / available.sum(1, keepdims=True)))
    learned = {}
    for cluster in report["clusters"]:
        weights = jnp.asarray([cluster["weights"][n] for n in features.names])
        policy = jnp.exp(log_policy(mdp, features.reward(weights)))
        learned[max(cluster["members"], key=cluster["members"].get)] = crash_probability(policy)
    assert max(learned.values()) < 0.5 * random, (learned, random)
    assert learned["evasive"] == min(learned.values()), learned


def test_fresh_drivers_are_recognised_and_better_explained_by_the_mixture(demo, fresh):
    mdp, features = load_mdp(_data_path("highway/mdp.npz"))
    em = json.loads((demo[1] / "em" / "summary.json").read_text())
    maxent = json.loads((demo[1] / "maxent" / "summary.json").read_text())
    # each fit's own demonstrator model (the demo's lapse, recorded in its summary)
    mixture = predict_clusters(mdp, features, fresh.demos, em["weights"], em["mixing"],
                               lapse=em["lapse"])
    single = predict_clusters(mdp, features, fresh.demos, maxent["weights"], [1.0],
                              lapse=maxent["lapse"])
    labels = fresh.labels
    two = np.isin(labels, [BEHAVIOURS.index("aggressive"), BEHAVIOURS.index("evasive")])
    # Measured on seed 2027 (fixed before it was first run): 1.000 (25 of 25 drivers in their
    # behaviour's cluster, the no-op actions masked, as when they were tied; the previous
    # release's data and fit gave 0.711); held out, the mixture -352.9, MaxEnt -498.6. This is the
    # embedded fit predicting fresh drivers; refitting from scratch on fresh data
    # (benchmarks/bench_highway_env.py, seeds 301-310) reaches 0.9 on 2 of 10 seeds only.
    assert adjusted_rand_index(labels[two], mixture["assignments"][two]) >= 0.9
    assert mixture["log_likelihood"].sum() > single["log_likelihood"].sum()  # held out
    # The "neither" drivers: in their own cluster (not the aggressive or the evasive one),
    # or with low membership of those two.
    report = json.loads((demo[1] / "report.json").read_text())
    majority = [max(c["members"], key=c["members"].get) for c in report["clusters"]]
    big = [majority.index("aggressive"), majority.index("evasive")]
    neither = mixture["responsibilities"][labels == 2]
    assert (neither[:, big].sum(1) < 0.5).mean() >= 0.8


def test_estimated_transitions_match_an_independent_rollout_set(fresh):
    """The embedded MDP's transition estimate (from seed 0's rollouts) against the transitions
    of the fresh rollouts (seed 2027). Where the fresh set visits (s, a) at least 15 times the
    total-variation distance stays within 0.35 (measured: 0.008-0.21 on 4 pairs, the no-op
    actions masked or tied, whose rows are the same; 0.006-0.19 estimated apart). On every pair
    visited at least 5 times, a parametric bootstrap of the fresh counts under the estimate
    gives a p-value; measured with the pooled, masked estimate: 0 of 19 pairs below 0.01 (the
    smallest 0.088, as tied; estimated apart 0.095; the
    uniform-base estimate had 2 of 17 there, states the embedded run rarely saw). At most a
    fifth may be."""
    mdp, _ = load_mdp(_data_path("highway/mdp.npz"))
    counts = transition_counts(episode_states(fresh.abstraction, fresh.episodes),
                               fresh.episodes)
    S, A = mdp.num_states, mdp.num_actions
    table = np.zeros((S, A, S))
    np.add.at(table, (counts.states, counts.actions, counts.next_states), 1.0)
    dense = np.asarray(mdp.to_dense())
    n = table.sum(-1)

    def tv(s, a):
        return 0.5 * np.abs(table[s, a] / n[s, a] - dense[s, a]).sum()

    often = np.argwhere(n >= 15)
    assert len(often) >= 3 and max(tv(s, a) for s, a in often) <= 0.35
    rng = np.random.default_rng(0)
    p_values = []
    for s, a in np.argwhere(n >= 5):
        draws = rng.multinomial(int(n[s, a]), dense[s, a], size=1000) / n[s, a]
        simulated = 0.5 * np.abs(draws - dense[s, a]).sum(-1)
        p_values.append(np.mean(simulated >= tv(s, a)))
    p_values = np.array(p_values)
    assert len(p_values) >= 10 and np.mean(p_values < 0.01) <= 0.2, p_values.round(3)
