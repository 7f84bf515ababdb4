"""EM behaviour clustering: NumPy references for the E-step and the evidence, purity and
determinism of the step, and the statistical claims on the Choi & Kim block gridworld.

Data (shared with tests/test_svi.py): the 8x8 block world, 3 experts with weights
`3 * N(0, 1)` per 2x2 block, horizon 60, 20 soft-optimal demonstrations per expert (N = 60)
from uniform start cells; the fit's base measure is matched, `N(0, 3^2)`. The seeds are the
first five, none skipped. The horizon matters: with 30 steps an expert whose two best blocks
are far apart and nearly equal heads for either, depending on where it starts, and then half
of its demonstrations look like another expert's; on seed 1 the Laplace evidence of that
partition and of the true one differ by 0.4 nats, so no method can be expected to pick the
truth. With 60 steps every expert heads for its best block, and on seeds 0-9 EM recovers the
experts whenever the true rewards classify the demonstrations (seeds 0-4, 8, 9; on 5-7 two
experts share their best block and the true rewards reach ARI 0.6-0.7, as does EM).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import gammaln, logsumexp

from bcirl.inference import adjusted_rand_index, fit_em
from bcirl.inference._em_moves import (
    Clustering,
    accept,
    crp_log_prior,
    demo_gradients,
    log_evidence,
    log_mixing,
    refresh,
)
from bcirl.inference._em_proposals import reassign_test
from bcirl.inference._em_refits import refit_one
from bcirl.inference._laplace import fisher_curvature, occam_curvature
from bcirl.inference.base import make_problem
from bcirl.inference.em import EMConfig, init, step
from bcirl.inference.maxent import fit_maxent
from bcirl.models import Demonstrations, InputError
from bcirl.models.mixture import (
    cluster_log_likelihoods,
    cluster_responsibilities,
    mixture_log_likelihood,
)
from bcirl.tasks import block_gridworld

# The session fixture `block_world` caches EM fits: keep these tests on one xdist worker.
pytestmark = pytest.mark.xdist_group("block_world")

def test_crp_e_step_matches_numpy():
    rng = np.random.default_rng(0)
    n, k = 6, 4
    loglik = rng.normal(-20, 3, (n, k))
    active = np.array([True, True, False, False])
    new = np.array([False, False, True, False])
    r_old = np.stack([rng.dirichlet([1, 1]) for _ in range(n)])
    r_old = np.concatenate([r_old, np.zeros((n, 2))], axis=1)
    mass, alpha = r_old.sum(axis=0), 0.7
    got = cluster_responsibilities(crp_log_prior(jnp.asarray(mass), jnp.asarray(active),
                                                 jnp.asarray(r_old), jnp.asarray(new),
                                                 alpha), jnp.asarray(loglik))
    prior = np.zeros((n, k))
    prior[:, :2] = (mass[:2] - r_old[:, :2]) / (n - 1 + alpha)
    prior[:, 2] = alpha / (n - 1 + alpha)
    unnorm = prior * np.exp(loglik - loglik.max(axis=1, keepdims=True))
    assert np.asarray(got) == pytest.approx(unnorm / unnorm.sum(axis=1, keepdims=True),
                                            rel=1e-5, abs=1e-9)
    # The plain E-step: pi = mass / N.
    resp, m = refresh(jnp.asarray(loglik), jnp.asarray(mass), jnp.asarray(active),
                      jnp.ones(n))
    joint = np.log(mass[:2] / mass[:2].sum()) + loglik[:, :2]
    ref = np.exp(joint - logsumexp(joint, axis=1, keepdims=True))
    assert np.asarray(resp)[:, :2] == pytest.approx(ref, rel=1e-5)
    assert np.asarray(m) == pytest.approx(np.concatenate([ref.sum(axis=0), [0, 0]]), rel=1e-5)


def test_log_evidence_matches_numpy():
    rng = np.random.default_rng(1)
    n, k, d = 5, 3, 2
    w = rng.normal(size=(k, d))
    loglik = rng.normal(-10, 2, (n, k))
    grads = rng.normal(size=(k, n, d))
    active = np.array([True, True, False])
    mass = np.array([3.2, 1.8, 0.0])
    config = EMConfig(alpha=0.5, prior_scale=1.5, occam="fisher")
    resp, mass = refresh(jnp.asarray(loglik), jnp.asarray(mass), jnp.asarray(active),
                         jnp.ones(n))
    score, ll = log_evidence(jnp.asarray(w), mass, jnp.asarray(active), jnp.asarray(loglik),
                             fisher_curvature(resp, jnp.asarray(grads)), config, jnp.ones(n))
    # A padded row (mask 0) weighs nothing, whatever its likelihood and gradients.
    pad_ll = np.concatenate([loglik, rng.normal(-3, 1, (1, k))])
    pad_grads = np.concatenate([grads, rng.normal(size=(k, 1, d))], axis=1)
    mask = jnp.asarray([1.0] * n + [0.0])
    pad_resp, pad_mass = refresh(jnp.asarray(pad_ll), jnp.asarray(np.array([3.2, 1.8, 0.0])),
                                 jnp.asarray(active), mask)
    assert np.asarray(pad_resp)[n] == pytest.approx(np.zeros(k))
    assert np.asarray(pad_mass) == pytest.approx(np.asarray(mass), rel=1e-6)
    pad_score, pad_total = log_evidence(jnp.asarray(w), pad_mass, jnp.asarray(active),
                                        jnp.asarray(pad_ll),
                                        fisher_curvature(pad_resp, jnp.asarray(pad_grads)),
                                        config, mask)
    assert float(pad_score) == pytest.approx(float(score), rel=1e-6)
    assert float(pad_total) == pytest.approx(float(ll), rel=1e-6)
    resp, mass = np.asarray(resp), np.asarray(mass)
    pi = mass[:2] / mass[:2].sum()
    ref_ll = logsumexp(np.log(pi) + loglik[:, :2], axis=1).sum()
    ref = ref_ll - np.sum(mass[:2] * np.log(pi))
    ref += np.sum(np.log(0.5) + gammaln(np.maximum(mass[:2], 1.0)))
    for c in range(2):
        fisher = sum(resp[i, c] * np.outer(grads[c, i], grads[c, i]) for i in range(n))
        ref -= 0.5 * np.linalg.slogdet(np.eye(d) + 1.5**2 * fisher)[1]
        ref -= np.sum(w[c] ** 2) / (2 * 1.5**2)
    assert float(ll) == pytest.approx(ref_ll, rel=1e-5)
    assert float(score) == pytest.approx(ref, rel=1e-5)


def test_parametric_step_is_pure_and_the_same_with_and_without_jit(block_world):
    # (The non-parametric step's purity is covered by the determinism of `fit_em` below.)
    task, demos, _ = block_world.data(0, n=3)
    config = EMConfig(nonparametric=False, prior_scale=block_world.scale, inner_steps=2,
                      num_slots=3, init_steps=3)
    problem = make_problem(task.mdp, task.features, demos, bucket=False)
    state = init(jax.random.key(0), problem, config=config)
    args = (jax.random.key(1), state, problem)
    jitted, info = jax.jit(lambda *a: step(*a, config=config))(*args)
    eager, _ = step(*args, config=config)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True):
        assert np.asarray(a) == pytest.approx(np.asarray(b), rel=1e-4, abs=1e-4)
    again, _ = step(*args, config=config)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(again), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert int(info.num_clusters) == 3 and np.isfinite(float(info.log_likelihood))


def test_fit_is_deterministic_per_key_and_reports_the_contract_fields(block_world):
    # Full-size data and the default configuration (run lengths are traced, not part of it),
    # so that the compiled EM chunk is shared with the fits below.
    task, demos, _ = block_world.data(2)
    kw = dict(max_clusters=10, prior_scale=block_world.scale, restarts=1, max_iterations=10,
              settle_iterations=10, refine_rounds=0)  # the refinement: tests/test_refine.py
    a = fit_em(jax.random.key(5), task.mdp, task.features, demos, **kw)
    b = fit_em(jax.random.key(5), task.mdp, task.features, demos, **kw)
    assert np.array_equal(a.weights, b.weights)
    assert np.array_equal(a.responsibilities, b.responsibilities)
    summary = a.summary()
    k = a.num_clusters
    assert np.asarray(summary["weights"]).shape == (k, task.features.num_features)
    assert np.asarray(summary["responsibilities"]).shape == (60, k)
    assert len(summary["per_demo_log_likelihood"]) == 60
    assert sum(summary["mixing"]) == pytest.approx(1.0)
    assert summary["method"] == "em" and len(summary["history"]) == a.extras["iterations"]


@pytest.mark.slow
def test_dp_em_finds_the_three_behaviours(block_world, block_seed):
    labels, task, demos, result = block_world.em(block_seed)
    # Precondition (about the data, not the method): the true rewards tell them apart.
    true_ll = cluster_log_likelihoods(task.mdp, task.features, demos,
                                      jnp.asarray(task.true_weights))
    assert np.mean(np.argmax(np.asarray(true_ll), axis=1) == labels) >= 0.95
    assert result.num_clusters == 3
    assert adjusted_rand_index(labels, result.assignments) >= 0.9
    single = fit_maxent(task.mdp, task.features, demos, l2=1.0 / block_world.scale**2)
    assert result.log_likelihood > single.log_likelihood


@pytest.mark.slow
def test_parametric_em_with_the_true_k_matches_the_dp(block_world):
    labels, task, demos, dp = block_world.em(0)
    fixed = fit_em(jax.random.key(11), task.mdp, task.features, demos, max_clusters=3,
                   nonparametric=False, prior_scale=block_world.scale)
    assert fixed.num_clusters == 3
    assert adjusted_rand_index(dp.assignments, fixed.assignments) >= 0.9
    assert fixed.log_likelihood == pytest.approx(dp.log_likelihood, rel=0.01)


@pytest.mark.slow
def test_one_behaviour_gives_one_cluster(block_world):
    # 60 demonstrations of one expert (the shapes of the three-expert data).
    task, demos, _ = block_world.data(0, num_experts=1, n=3 * block_world.per_expert)
    result = fit_em(jax.random.key(0), task.mdp, task.features, demos, max_clusters=10,
                    prior_scale=block_world.scale)
    assert result.num_clusters == 1


def test_bad_input_raises_named_errors(block_world):
    task, demos, _ = block_world.data(0, n=2)
    args = (jax.random.key(0), task.mdp, task.features, demos)
    with pytest.raises(InputError, match="max_clusters"):
        fit_em(*args, max_clusters=0)
    with pytest.raises(InputError, match="alpha must be a positive number"):
        fit_em(*args, alpha=0.0)
    with pytest.raises(InputError, match="alpha must be a positive number"):
        fit_em(*args, alpha=-1.0)
    with pytest.raises(InputError, match="init_clusters"):
        fit_em(*args, max_clusters=3, init_clusters=5)
    for kw, message in ((dict(restarts=0), "restarts must be an integer >= 1"),
                        (dict(merge_every=True), "merge_every must be an integer >= 1"),
                        (dict(settle_iterations=-2), "settle_iterations must be an integer >= 0"),
                        (dict(learning_rate=0.0), "learning_rate must be positive")):
        with pytest.raises(InputError, match=message):
            fit_em(*args, **kw)
    too_long = block_gridworld(jax.random.key(0), 1, horizon=10)
    with pytest.raises(InputError, match="horizon"):
        fit_em(jax.random.key(0), too_long.mdp, too_long.features, demos)
    bad = Demonstrations(np.full_like(demos.states, 64), demos.actions, demos.lengths)
    with pytest.raises(InputError, match="state index 64"):
        fit_em(jax.random.key(0), task.mdp, task.features, bad)


def test_split_and_merge_move_leaves_a_cluster_holding_part_of_another_behaviour():
    # Two behaviours on a 4x4 block world; start from the partition {E0 + half of E1, rest of
    # E1}, which no CRP step, split alone or merge alone leaves (see `reassign_test`).
    task = block_gridworld(jax.random.key(3), 2, size=4, reward_scale=3.0, horizon=12)
    demos, labels = task.labelled_demonstrations(jax.random.key(4), 10)
    config = EMConfig(prior_scale=3.0, merge_steps=30)
    wrong = np.where(labels == 1, np.arange(20) % 2, 0)  # E1's odd demonstrations apart
    resp = jax.nn.one_hot(jnp.asarray(wrong), 3)
    alive = jnp.array([True, True, False])
    problem = make_problem(task.mdp, task.features, demos, bucket=False)
    mask = problem.demo_mask
    weights = jax.vmap(lambda r: refit_one(jnp.zeros(4), r, problem, config), in_axes=1)(resp)
    loglik = cluster_log_likelihoods(task.mdp, task.features, demos, weights)
    resp, mass = refresh(loglik, resp.sum(axis=0), alive, mask)
    ll = jnp.sum(mixture_log_likelihood(log_mixing(mass, alive), loglik))
    grads = demo_gradients(problem, weights, 1.0, 0.0)
    before, _ = log_evidence(weights, mass, alive, loglik,
                             occam_curvature(problem, config, weights, resp, alive, grads),
                             config, mask)
    start = Clustering(weights, mass, alive, loglik, resp, ll, before)
    moved, info = jax.jit(reassign_test, static_argnames="config")(
        jax.random.key(0), start, problem, config=config)
    w2, m2, score = moved.weights, moved.mass, moved.score
    assert bool(info.accepted) and float(score) > float(before)
    assert float(info.best_score) == float(score)
    # The kept clustering is self-consistent: its log-likelihood matrix is that of its weights.
    np.testing.assert_allclose(
        moved.loglik, cluster_log_likelihoods(task.mdp, task.features, demos, w2), rtol=1e-4)
    l2 = cluster_log_likelihoods(task.mdp, task.features, demos, w2)
    r2, _ = refresh(l2, m2, alive, mask)
    assert adjusted_rand_index(labels, np.argmax(np.asarray(r2)[:, :2], axis=1)) == 1.0
    # The reported score is the evidence of the returned clustering (up to the one further
    # E-step taken here, which moves the soft masses a little).
    again, _ = log_evidence(w2, m2, alive, l2,
                            occam_curvature(problem, config, w2, r2, alive,
                                            demo_gradients(problem, w2, 1.0, 0.0)), config, mask)
    assert float(again) == pytest.approx(float(score), abs=0.1)
    # With the Hessian, also up to the responsibilities it is taken at: the move's refits'
    # (here: the E-step's, 0.3 nats apart).
    exact = EMConfig(prior_scale=3.0, merge_steps=30, occam="hessian")
    moved, info = jax.jit(reassign_test, static_argnames="config")(
        jax.random.key(0), start, problem, config=exact)
    assert bool(info.accepted)
    l2 = cluster_log_likelihoods(task.mdp, task.features, demos, moved.weights)
    r2, _ = refresh(l2, moved.mass, alive, mask)
    assert adjusted_rand_index(labels, np.argmax(np.asarray(r2)[:, :2], axis=1)) == 1.0
    again, _ = log_evidence(moved.weights, moved.mass, alive, l2,
                            occam_curvature(problem, exact, moved.weights, r2, alive), exact,
                            mask)
    assert float(again) == pytest.approx(float(moved.score), abs=0.5)


def test_accept_keeps_the_best_candidate_only_when_it_beats_the_current_score():
    def clustering(tag, score):  # every leaf marked with `tag`, so the pick is visible
        k, n = 3, 2
        return Clustering(jnp.full((k, 2), tag), jnp.full(k, tag), jnp.ones(k, bool),
                          jnp.full((n, k), tag), jnp.full((n, k), tag), jnp.asarray(tag),
                          jnp.asarray(score))

    current = clustering(0.0, -10.0)
    candidates = jax.tree.map(lambda *xs: jnp.stack(xs),
                              clustering(1.0, -12.0), clustering(2.0, -9.0),
                              clustering(3.0, -9.5))
    kept, info = accept(candidates, current)
    assert bool(info.accepted) and float(info.best_score) == -9.0
    assert all(np.all(np.asarray(leaf) == 2.0) for leaf in kept[:6] if leaf.dtype != bool)
    worse = jax.tree.map(lambda x: x[:1], candidates)
    kept, info = accept(worse, current)
    assert not bool(info.accepted) and float(kept.score) == -10.0
    assert np.all(np.asarray(kept.weights) == 0.0)
    # One cluster cannot be merged or split into another: nothing moves.
    alone = current._replace(active=jnp.array([True, False, False]))
    kept, info = accept(candidates, alone)
    assert not bool(info.accepted) and np.all(np.asarray(kept.weights) == 0.0)


def test_repeated_move_candidates_are_skipped_without_changing_the_best():
    from bcirl.inference._em_moves import first_occurrences, propose_each

    codes = jnp.array([3, 1, 3, 2, 1])
    assert np.asarray(first_occurrences(codes)).tolist() == [True, True, False, True, False]
    current = Clustering(jnp.zeros((2, 1)), jnp.zeros(2), jnp.ones(2, bool), jnp.zeros((1, 2)),
                         jnp.zeros((1, 2)), jnp.asarray(0.0), jnp.asarray(-5.0))

    def propose(code):  # a candidate's score is its code: the repeats tie with their first
        return current._replace(weights=jnp.full((2, 1), code, jnp.float32),
                                score=code.astype(jnp.float32))

    fresh = first_occurrences(codes)
    each = propose_each(propose, current, (codes,), fresh)
    assert np.asarray(each.score).tolist() == [3.0, 1.0, -np.inf, 2.0, -np.inf]
    kept, info = accept(each, current)
    everything = jax.lax.map(propose, codes)  # every candidate refitted
    again, _ = accept(everything, current)
    assert bool(info.accepted) and np.array_equal(kept.weights, again.weights)


def test_cross_fit_equals_a_loop_and_ranks_agreeing_clusters_first():
    from bcirl.inference._em_moves import cross_fit, merge_pairs

    rng = np.random.default_rng(0)
    n, k = 7, 4
    loglik = rng.normal(-10.0, 3.0, (n, k))
    resp = rng.dirichlet(np.ones(k), n)
    mass = resp.sum(axis=0)
    got = np.asarray(cross_fit(jnp.asarray(loglik), jnp.asarray(resp), jnp.asarray(mass)))
    for a in range(k):
        for b in range(k):
            swap = sum(resp[i, b] * (loglik[i, a] - loglik[i, b])
                       + resp[i, a] * (loglik[i, b] - loglik[i, a]) for i in range(n))
            assert got[a, b] == pytest.approx(swap / (mass[a] + mass[b]), rel=1e-4, abs=1e-4)
    # Hard clusters {0, 1}, {2, 3}, {4}, {5, 6} (slot 4 inactive): slots 0 and 2 fit each
    # other's demonstrations almost as well as their own, slot 3 conflicts with both.
    hard = np.zeros((n, 5))
    hard[[0, 1], 0] = hard[[2, 3], 1] = hard[[4], 2] = hard[[5, 6], 3] = 1.0
    active = jnp.array([True, True, True, True, False])
    ll = np.full((n, 5), -20.0)
    ll[:, 4] = 0.0  # an inactive slot's column is ignored however good it looks
    ll[hard[:, 0] > 0, 0] = ll[hard[:, 2] > 0, 2] = -5.0
    ll[hard[:, 0] > 0, 2] = ll[hard[:, 2] > 0, 0] = -5.5    # 0 and 2 agree
    ll[hard[:, 1] > 0, 1] = ll[hard[:, 3] > 0, 3] = -5.0
    ll[hard[:, 3] > 0, :3] = -40.0                           # 3 conflicts with the others
    mass = jnp.asarray(hard.sum(axis=0))
    for seed in range(5):
        first, second = merge_pairs(jax.random.key(seed), jnp.asarray(ll), jnp.asarray(hard),
                                    mass, active, 3)
        pairs = [tuple(sorted(p)) for p in zip(np.asarray(first).tolist(),
                                               np.asarray(second).tolist(), strict=True)]
        assert len(set(pairs)) == 3 and all(4 not in p and p[0] != p[1] for p in pairs)
        assert pairs[0] == (0, 2)  # the agreeing pair comes first...
        assert np.all(np.asarray(mass)[np.asarray(first)] <= np.asarray(mass)[np.asarray(second)])
    # ...and with fewer pairs than asked, the extra draws repeat a valid pair.
    two = jnp.array([True, False, True, False, False])
    first, second = merge_pairs(jax.random.key(0), jnp.asarray(ll), jnp.asarray(hard), mass,
                                two, 3)
    assert {tuple(sorted(p)) for p in zip(np.asarray(first).tolist(),
                                          np.asarray(second).tolist(), strict=True)} == {(0, 2)}


def test_merge_pairs_with_one_or_two_slots_and_impossible_demonstrations():
    from bcirl.inference._em_moves import cross_fit, merge_pairs

    # One slot: no pair to try, and no crash (top_k over a single entry).
    first, second = merge_pairs(jax.random.key(0), jnp.zeros((3, 1)), jnp.ones((3, 1)),
                                jnp.array([3.0]), jnp.array([True]), 4)
    assert first.shape == second.shape == (4,)
    # Two slots and four draws: the one pair, repeated.
    first, second = merge_pairs(jax.random.key(0), jnp.zeros((3, 2)),
                                jnp.array([[1.0, 0], [1, 0], [0, 1]]), jnp.array([2.0, 1.0]),
                                jnp.array([True, True]), 4)
    assert np.asarray(first).tolist() == [1] * 4 and np.asarray(second).tolist() == [0] * 4
    # A demonstration impossible under every cluster does not flatten the ranking.
    ll = jnp.array([[-1.0, -9.0], [-9.0, -1.0], [-jnp.inf, -jnp.inf]])
    resp = jnp.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])
    with_row = cross_fit(ll, resp, resp.sum(axis=0))
    without = cross_fit(ll[:2], resp[:2], resp.sum(axis=0))
    assert np.allclose(with_row, without) and float(with_row[0, 1]) < -1.0
    # fit_em with one slot still fits (the merge test has nothing to try).
    task = block_gridworld(jax.random.key(0), 1, size=4, block=2, reward_scale=3.0, horizon=8)
    demos = task.demonstrations(jax.random.key(1), 6, expert=0)
    fit = fit_em(jax.random.key(0), task.mdp, task.features, demos, max_clusters=1,
                 prior_scale=3.0, restarts=1, max_iterations=10, min_iterations=10,
                 settle_iterations=5)
    assert fit.num_clusters == 1
