"""The planning-aware prediction metric (inference/planning_metric.py): zero for a perfect
prediction, growing for predictions that make the planner collide, and a constructed case
where ADE ranks two predictions one way and the regret the other."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference.planning_metric import plan, score_predictions
from bcirl.models import InputError
from bcirl.models.trajectory import Scene, TrajectoryModel, rollout, trajectory_features

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("planning_metric")

MODEL = TrajectoryModel()
#: A reward that avoids the others clearly (the proximity terms matter at 1 m).
W = (1.0, 2.0, 40.0, 40.0)
TIMES = np.arange(51) * 0.1


@pytest.fixture(scope="module")
def crossing():
    """Agent 1 crosses the ego's line x = 0 when the ego's plan in an empty scene does;
    agent 2 drives along y = 15 m, far from anything the ego does."""
    start, goal = jnp.array([-5.0, 0.0, 0.0, 2.0]), jnp.array([5.0, 0.0])
    empty = Scene(start, goal, jnp.zeros((1, 51, 2)), jnp.zeros(1))
    x = np.asarray(rollout(MODEL, start, plan(MODEL, empty, jnp.asarray(W))))[:, 0]
    t_cross = TIMES[np.argmax(x > 0)]

    def agent1(delay=0.0):
        return np.stack([np.zeros(51), 2.0 * (TIMES - t_cross - delay)], -1)

    agent2 = np.stack([TIMES - 5.0, np.full(51, 15.0)], -1)
    truth = np.stack([agent1(), agent2])
    scene = Scene(start, goal, jnp.asarray(truth, jnp.float32), jnp.ones(2))
    return scene, agent1, agent2


def test_regret_is_zero_for_a_perfect_prediction_and_grows_towards_collision(crossing):
    scene, agent1, agent2 = crossing
    delays = [0.0, 0.2, 0.5, 1.0]
    preds = [np.stack([agent1(d), agent2]) for d in delays]
    # Agent 1 predicted to stand still at its first position: the planner drives into it.
    preds.append(np.stack([np.tile(agent1()[:1], (51, 1)), agent2]))
    score = score_predictions(MODEL, scene, W, np.stack(preds))
    regret, dist = np.asarray(score.regret), np.asarray(score.min_distance)
    # The regret is the true reward lost by the plan (recomputed from the features).
    reward = jax.jit(jax.vmap(lambda u: jnp.asarray(W) @ trajectory_features(MODEL, scene, u)))
    best, planned = np.asarray(reward(score.best_plan)), np.asarray(reward(score.plan))
    # Zero up to rounding: the same search plans against the prediction and the truth, but
    # they are separate computations (one batched over predictions), so the compiler may
    # round them differently (4.6e-5 at XLA's optimisation level 1).
    assert 0.0 <= regret[0] <= 1e-4 * max(1.0, abs(float(best[0]))), regret
    assert np.all(np.diff(regret[:4]) > 0), regret
    assert dist[0] > 1.0 and dist[-1] < 0.5, dist  # the stationary prediction collides
    assert regret[-1] > regret[:4].max()
    np.testing.assert_allclose(regret, best - planned, rtol=1e-4, atol=1e-4)
    # The plan against the truth is at least as good as planning from zero controls.
    assert np.all(best >= planned[0] - 1e-4)


def test_ade_and_the_planning_metric_rank_two_predictions_differently(crossing):
    scene, agent1, agent2 = crossing
    timing = np.stack([agent1(0.5), agent2])  # agent 1 half a second late: 1 m off
    far_off = np.stack([agent1(), agent2 + np.array([0.0, 2.0])])  # agent 2 off by 2 m
    score = score_predictions(MODEL, scene, W, np.stack([timing, far_off]))
    ade, fde, regret = (np.asarray(x) for x in (score.ade, score.fde, score.regret))
    np.testing.assert_allclose(ade, [0.5, 1.0], rtol=1e-5)  # mean over 2 agents, 50 steps
    np.testing.assert_allclose(fde, [0.5, 1.0], rtol=1e-5)
    assert ade[0] < ade[1] and regret[0] > regret[1] + 1.0, (ade, regret)
    assert regret[1] < 1e-3


def test_ade_and_fde_match_numpy(crossing):
    scene, _, _ = crossing
    rng = np.random.default_rng(0)
    pred = np.asarray(scene.others) + rng.normal(size=(2, 2, 51, 2))  # P = 2 as above
    score = score_predictions(MODEL, scene, W, pred)
    err = np.linalg.norm(pred - np.asarray(scene.others), axis=-1)
    np.testing.assert_allclose(score.ade, err[:, :, 1:].mean(axis=(1, 2)), rtol=1e-5)
    np.testing.assert_allclose(score.fde, err[:, :, -1].mean(axis=1), rtol=1e-5)


def test_bad_input_is_refused(crossing):
    scene, _, _ = crossing
    good = np.asarray(scene.others)[None]
    with pytest.raises(InputError, match=r"predictions must have shape \(P, M, T \+ 1, 2\)"):
        score_predictions(MODEL, scene, W, good[:, :, :10])
    with pytest.raises(InputError, match="non-finite"):
        score_predictions(MODEL, scene, W, np.where(good > 1e9, 0, np.nan))
    with pytest.raises(InputError, match=r"weights must have shape \(4,\)"):
        score_predictions(MODEL, scene, [1.0], good)
    with pytest.raises(InputError, match="P >= 1"):
        score_predictions(MODEL, scene, W, good[:0])
    with pytest.raises(InputError, match="scenes.start must have shape"):
        score_predictions(MODEL, jax.tree.map(lambda x: x[None], scene), W, good)
