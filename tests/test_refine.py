"""`refine_partition`: greedy dissolve/move search under EM's objective (the candidates, and a
search from a wrong partition on the small EM problem of tests/conftest.py SmallEM)."""

import jax
import numpy as np
import pytest

from bcirl.inference import adjusted_rand_index, fit_em
from bcirl.inference._em_step import EMConfig
from bcirl.inference.base import make_problem
from bcirl.inference.em import REFINE_MARGIN
from bcirl.inference.evidence import partition_evidence
from bcirl.inference.refine import (
    _group_objectives,
    canonical,
    dissolves,
    distinct,
    merges,
    moves,
    refine_partition,
    screen_moves,
)
from bcirl.models import InputError
from bcirl.models.mixture import cluster_log_likelihoods

pytestmark = pytest.mark.xdist_group("small_em")  # partition_evidence's program is shared


def test_candidate_partitions_are_one_step_from_the_given_one():
    labels = np.array([0, 0, 0, 1, 1, 2])
    loglik = np.log(np.array([[.8, .1, .1], [.7, .2, .1], [.2, .7, .1], [.1, .8, .1],
                              [.3, .6, .1], [.1, .2, .7]]))
    dissolved = dict(dissolves(labels, loglik, np.log(np.full(3, 1 / 3))))
    # Group 2's one demonstration goes to group 1, which explains it better than 0.
    assert dissolved[(2,)].tolist() == [0, 0, 0, 1, 1, 1]
    assert set(np.unique(dissolved[(0,)])) <= {1, 2}
    moved = dict(moves(labels, loglik))
    # From group 0 to 1, the member that 1 explains best (the third) moves first.
    assert moved[(0, 1, 1)].tolist() == [0, 0, 1, 1, 1, 2]
    assert (2, 0, 1) not in moved  # a one-member group has no proper part to move
    assert len(moved) == 2 * 2 + 1 * 2  # (|k| - 1) per (k, j): 2 for k = 0 and 1 for k = 1
    assert list(dissolves(np.zeros(3, int), np.zeros((3, 1)), np.zeros(1))) == []


def test_search_from_a_wrong_partition_raises_the_evidence_to_the_truth(small_em):
    task, demos, labels = small_em.data(1)
    kw = dict(prior_scale=3.0, max_clusters=4)
    # Two of behaviour 0's demonstrations put with behaviour 1.
    wrong = labels.copy()
    wrong[:2] = 1
    refined = refine_partition(task.mdp, task.features, demos, wrong, **kw)
    truth = partition_evidence(task.mdp, task.features, demos, labels, **kw).score
    assert refined.score >= refined.start_score
    assert refined.score == pytest.approx(truth, abs=0.05)
    assert adjusted_rand_index(labels, refined.assignments) == 1.0
    path = [refined.start_score] + [s["score"] for s in refined.steps]
    assert np.all(np.diff(path) > 0)
    # From the truth nothing raises the evidence further (no step is taken).
    assert refine_partition(task.mdp, task.features, demos, labels, **kw).steps == []
    with pytest.raises(InputError, match="rounds"):
        refine_partition(task.mdp, task.features, demos, labels, rounds=-1, **kw)
    # The clustering scored is the one returned: its weights and mass, and its score.
    again = partition_evidence(task.mdp, task.features, demos, refined.assignments, **kw)
    assert refined.mass.sum() == pytest.approx(12.0, rel=1e-5)
    assert refined.weights.shape == again.weights.shape
    assert again.score == pytest.approx(refined.score, abs=0.05)


def test_fit_em_keeps_the_refined_clustering_only_when_it_scores_higher(small_em):
    """One short EM run (1 iteration, no settling) leaves a third cluster that nobody's
    demonstrations join; the refinement's re-scored partition drops it and scores higher."""
    task, demos, labels = small_em.data(1)
    short = dict(small_em.em_kw, restarts=1, max_iterations=1, min_iterations=0,
                 settle_iterations=0)
    key = jax.random.key(0)
    plain = fit_em(key, task.mdp, task.features, demos, refine_rounds=0, **short)
    refined = fit_em(key, task.mdp, task.features, demos, **short)
    assert "refinement" not in plain.extras and plain.num_clusters == 3
    info = refined.extras["refinement"]
    assert info["accepted"] and info["em_score"] == pytest.approx(plain.extras["score"])
    assert refined.extras["score"] > plain.extras["score"] + REFINE_MARGIN
    assert refined.num_clusters == 2 and adjusted_rand_index(labels, refined.assignments) == 1
    resp = np.asarray(refined.responsibilities)
    assert resp.shape == (12, 2) and resp.sum(axis=1) == pytest.approx(np.ones(12), rel=1e-5)
    assert np.asarray(refined.mixing).sum() == pytest.approx(1.0, rel=1e-6)
    # Its score is the evidence of the returned partition.
    scored = partition_evidence(task.mdp, task.features, demos, refined.assignments,
                                prior_scale=3.0, max_clusters=4)
    assert refined.extras["score"] == pytest.approx(scored.score, abs=0.05)
    # A full fit on the same data: EM's answer is kept (nothing scores higher).
    full = fit_em(key, task.mdp, task.features, demos, **small_em.em_kw)
    assert not full.extras["refinement"]["accepted"]
    assert full.extras["score"] == full.extras["refinement"]["em_score"]
    for bad in (-1, 1.5, True, "3", None):
        with pytest.raises(InputError, match="refine_rounds must be an integer >= 0"):
            fit_em(key, task.mdp, task.features, demos, refine_rounds=bad, **short)
    for bad in (0, 1.5, True, "8", float("nan"), float("inf")):
        with pytest.raises(InputError, match="refine_shortlist must be an integer >= 1"):
            fit_em(key, task.mdp, task.features, demos, refine_shortlist=bad, **short)


def test_screen_objectives_are_the_groups_map_log_posteriors(small_em):
    """The screen's per-group objective, `max_w sum_{n in g} ll_n(w) + log prior(w)` by
    L-BFGS inside JAX, against SciPy's L-BFGS-B on the same sum (an independent optimiser);
    unchanged slots give 0."""
    from scipy.optimize import minimize

    task, demos, labels = small_em.data(1)
    problem = make_problem(task.mdp, task.features, demos)
    config = EMConfig(alpha=1.0, prior_scale=3.0, merge_steps=60, num_slots=4)
    padded = np.zeros(problem.demo_mask.shape[0], np.int32)
    padded[:12] = labels
    starts = jax.numpy.zeros((4, task.features.num_features))
    changed = np.array([True, True, False, False])
    got = np.asarray(_group_objectives(problem, padded, starts, changed, config=config))
    assert got[2] == got[3] == 0.0

    def negative(w, members):
        ll = cluster_log_likelihoods(task.mdp, task.features, demos, w[None])[:, 0]
        return -(jax.numpy.sum(members * ll) - (w**2).sum() / (2 * 3.0**2))

    value_and_grad = jax.jit(jax.value_and_grad(negative))
    for g in (0, 1):
        members = jax.numpy.asarray(labels == g, jax.numpy.float32)
        best = minimize(lambda w, members=members: [np.asarray(x, float) for x in value_and_grad(
            jax.numpy.asarray(w, jax.numpy.float32), members)],
            np.zeros(task.features.num_features), jac=True, method="L-BFGS-B",
            options={"gtol": 1e-7, "maxiter": 500})
        assert got[g] == pytest.approx(-best.fun, abs=2e-3)


def test_screened_search_reaches_the_truth_from_a_wrong_partition(small_em):
    """With the moves screened to a shortlist of 2 the search takes the exhaustive one's path
    on the wrong partition of the test above, scoring at most G + 2 candidates a round."""
    task, demos, labels = small_em.data(1)
    kw = dict(prior_scale=3.0, max_clusters=4)
    wrong = labels.copy()
    wrong[:2] = 1
    screened = refine_partition(task.mdp, task.features, demos, wrong, shortlist=2, **kw)
    exhaustive = refine_partition(task.mdp, task.features, demos, wrong, **kw)
    assert adjusted_rand_index(labels, screened.assignments) == 1.0
    assert screened.score == pytest.approx(exhaustive.score, abs=1e-3)
    assert all(s["candidates"] <= s["num_clusters"] + 1 + 2 for s in screened.steps)
    assert screened.steps and all(s["candidates"] < e["candidates"]
                                  for s, e in zip(screened.steps, exhaustive.steps, strict=False))
    for bad in (0, -1, 1.5):
        with pytest.raises(InputError, match="shortlist must be an integer >= 1"):
            refine_partition(task.mdp, task.features, demos, wrong, shortlist=bad, **kw)
    with pytest.raises(InputError, match="screen_steps must be an integer >= 1"):
        refine_partition(task.mdp, task.features, demos, wrong, shortlist=2, screen_steps=0,
                         **kw)


def test_merges_join_every_pair_and_repair_an_over_split(small_em):
    joined = {k: v.tolist() for k, v in merges(np.array([0, 0, 1, 2, 2]))}
    assert joined == {(0, 1): [0, 0, 0, 2, 2], (0, 2): [0, 0, 1, 0, 0],
                      (1, 2): [0, 0, 1, 1, 1]}
    assert list(merges(np.zeros(4, int))) == []
    task, demos, labels = small_em.data(1)
    kw = dict(prior_scale=3.0, max_clusters=4)
    split = labels.copy()
    split[np.flatnonzero(labels == 1)[:3]] = 2  # behaviour 1 cut in two halves
    found = refine_partition(task.mdp, task.features, demos, split, merge=True, shortlist=2,
                             **kw)
    assert adjusted_rand_index(labels, found.assignments) == 1.0
    # The first round scored the 3 dissolves, the merges that repeat none of them (of 3) and
    # the 2 shortlisted moves.
    without = refine_partition(task.mdp, task.features, demos, split, shortlist=2, **kw)
    assert without.steps[0]["candidates"] == 3 + 2
    assert 3 + 2 <= found.steps[0]["candidates"] <= 3 + 3 + 2


def test_candidates_are_scored_once_per_partition():
    assert canonical(np.array([2, 2, 0, 1])) == canonical(np.array([0, 0, 1, 2])) == (0, 0, 1, 2)
    assert canonical(np.array([0, 1, 1])) != canonical(np.array([0, 0, 1]))
    # Of [0, 0, 1, 2]: dissolving group 2 into 1 is merge (1, 2); merge (0, 1) repeats nothing.
    listed = [("dissolve", (2,), np.array([0, 0, 1, 1])), ("merge", (0, 1), np.array([0, 0, 0, 2])),
              ("merge", (1, 2), np.array([0, 0, 1, 1]))]
    kept = distinct(listed)
    assert [(kind, which) for kind, which, _ in kept] == [("dissolve", (2,)), ("merge", (0, 1))]
    assert len(distinct(listed[:1] * 3)) == 1


def test_screen_ranks_moves_as_the_change_of_the_whole_hard_objective(small_em):
    """The screen's gain of a move (two groups refitted, the Ewens change of their sizes)
    ranks the moves as the whole hard-partition objective does, scored independently: every
    group refitted from the same starts plus `sum_g lgamma(n_g)`."""
    from math import lgamma

    task, demos, labels = small_em.data(1)
    wrong = labels.copy()
    wrong[:2] = 1
    kw = dict(prior_scale=3.0, max_clusters=4)
    scored = partition_evidence(task.mdp, task.features, demos, wrong, **kw)
    current = np.unique(scored.assignments, return_inverse=True)[1]
    scored = partition_evidence(task.mdp, task.features, demos, current, **kw)
    problem = make_problem(task.mdp, task.features, demos)
    config = EMConfig(alpha=1.0, prior_scale=3.0, merge_steps=5, num_slots=4)
    groups = int(current.max()) + 1
    loglik = np.asarray(cluster_log_likelihoods(task.mdp, task.features, problem.demos,
                                                scored.weights))[:12, :groups]
    candidates = list(moves(current, loglik))

    def whole(row):
        padded = np.zeros(problem.demo_mask.shape[0], np.int32)
        padded[:12] = row
        objective = np.asarray(_group_objectives(problem, padded, scored.weights,
                                                 np.arange(4) < groups, config=config))
        return objective.sum() + sum(lgamma(c) for c in np.bincount(row) if c > 0)

    totals = np.array([whole(row) for _, row in candidates])
    expected = [candidates[i][0] for i in sorted(np.argsort(-totals, kind="stable")[:3])]
    got = screen_moves(problem, current, scored.weights, candidates, config=config, keep=3)
    assert [which for which, _ in got] == expected
