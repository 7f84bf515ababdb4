"""`partition_evidence`: EM's objective scored for a given partition (on the small EM problem
of the quick tests, tests/conftest.py SmallEM: two behaviours, 12 demonstrations)."""

import jax
import numpy as np
import pytest

from bcirl.inference import fit_em, partition_evidence
from bcirl.models import InputError

# Its fits share the small EM problem's compiled programs.
pytestmark = pytest.mark.xdist_group("small_em")


def test_the_true_behaviours_beat_one_cluster_and_a_shuffled_split(small_em):
    task, demos, labels = small_em.data(1)
    args = (task.mdp, task.features, demos)
    kw = dict(prior_scale=3.0, max_clusters=4)
    true, true_ll, kept, *_ = partition_evidence(*args, labels, **kw)
    one, one_ll, *_ = partition_evidence(*args, np.zeros(12, int), **kw)
    assert np.array_equal(kept, labels)  # the rewards support the truth: nothing moved
    # Half of each behaviour in each group: the same sizes as the truth, nothing in common.
    shuffled = np.where(np.arange(12) % 2 == 0, labels, 1 - labels)
    mixed, *_ = partition_evidence(*args, shuffled, **kw)
    assert true > one and true > mixed
    assert true_ll > one_ll  # two rewards explain the data better than one
    # Only which demonstrations share a group matters.
    renamed, *_ = partition_evidence(*args, np.where(labels == 0, 7, 3), **kw)
    assert renamed == pytest.approx(true, abs=1e-3)
    # A batch of partitions: one score per row, those of the single calls.
    scores, lls, where, weights, mass = partition_evidence(
        *args, np.stack([labels, np.zeros(12, int)]), **kw)
    assert scores.shape == lls.shape == (2,) and where.shape == (2, 12)
    assert weights.shape == (2, 4, 4) and mass.shape == (2, 4)
    np.testing.assert_allclose(mass.sum(axis=1), 12.0, rtol=1e-5)  # every demonstration
    np.testing.assert_allclose(scores, [true, one], atol=1e-3)


def test_em_own_partition_scores_what_the_fit_reports(small_em):
    task, demos, _ = small_em.data(1)
    fit = fit_em(jax.random.key(0), task.mdp, task.features, demos, **small_em.em_kw)
    score, ll, *_ = partition_evidence(task.mdp, task.features, demos, fit.assignments,
                                      prior_scale=3.0, max_clusters=4)
    # The fit's score is of its polished soft clustering; its hard partition, refitted and
    # polished once more, as the fit was, lands on it.
    assert score == pytest.approx(fit.extras["score"], abs=0.05)
    assert ll == pytest.approx(fit.log_likelihood, abs=0.05)


def test_bad_labels_are_refused_with_named_errors(small_em):
    task, demos, labels = small_em.data(1)
    args = (task.mdp, task.features, demos)
    with pytest.raises(InputError, match=r"labels must have shape \(12,\)"):
        partition_evidence(*args, labels[:5])
    with pytest.raises(InputError, match=r"or \(P, 12\)"):
        partition_evidence(*args, np.zeros((2, 2, 12), int))
    with pytest.raises(InputError, match="labels must be integers"):
        partition_evidence(*args, labels + 0.5)
    with pytest.raises(InputError, match="labels must be integers"):
        partition_evidence(*args, np.full(12, np.nan))
    with pytest.raises(InputError, match="more than max_clusters=2"):
        partition_evidence(*args, np.arange(12) % 3, max_clusters=2)
    with pytest.raises(InputError, match="alpha"):
        partition_evidence(*args, labels, alpha=0.0)
    with pytest.raises(InputError, match="passes"):
        partition_evidence(*args, labels, passes=0)
