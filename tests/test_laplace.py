"""The Laplace evidence's two curvatures (`inference._laplace`): the exact Hessian checked by
brute force over every trajectory of a small deterministic MDP, the evidence against NumPy,
and `occam` validated by `fit_em`, `partition_evidence` and `refine_partition` and passed on
by the last two (`fit_em`'s: tests/test_heldout_clustering.py, from the fit's extras)."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference import fit_em, partition_evidence, refine_partition
from bcirl.inference._em_step import EMConfig
from bcirl.inference._laplace import (
    demo_gradients,
    fisher_curvature,
    hessian_curvature,
    log_evidence,
    occam_curvature,
)
from bcirl.inference.base import make_problem
from bcirl.models import Demonstrations, Features, InputError, TabularMDP, soft_value_iteration
from bcirl.models.sampling import sample_demonstrations

pytestmark = pytest.mark.xdist_group("small_em")  # its problem's programs, compiled once


def _deterministic_problem(seed, num_states=4, num_actions=2, horizon=4, num_features=3):
    rng = np.random.default_rng(seed)
    P = np.zeros((num_states, num_actions, num_states))
    succ = rng.integers(0, num_states, (num_states, num_actions))
    P[np.arange(num_states)[:, None], np.arange(num_actions)[None], succ] = 1.0
    mdp = TabularMDP.from_dense(P, np.full(num_states, 1 / num_states), horizon=horizon)
    features = Features(rng.normal(size=(num_states, num_actions, num_features)))
    return rng, succ, mdp, features


def _feature_count_covariance(succ, phi, log_pi, start, horizon):
    """`Cov[f(tau)]` over every action sequence from `start` (deterministic successors
    `succ`), each weighted by its probability under `log_pi (T, S, A)`."""
    probs, counts = [], []
    for actions in itertools.product(range(phi.shape[1]), repeat=horizon):
        s, logp, f = start, 0.0, np.zeros(phi.shape[2])
        for t, a in enumerate(actions):
            logp += log_pi[t, s, a]
            f += phi[s, a]
            s = succ[s, a]
        probs.append(np.exp(logp))
        counts.append(f)
    probs, counts = np.asarray(probs), np.asarray(counts)
    assert probs.sum() == pytest.approx(1.0, abs=1e-10)
    mean = probs @ counts
    return np.einsum("t,td,te->de", probs, counts - mean, counts - mean)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("temperature", [1.0, 0.5])
@pytest.mark.usefixtures("x64")
def test_hessian_is_the_feature_count_covariance_by_brute_force(seed, temperature):
    """Deterministic dynamics, full-length demonstrations: `log p(tau) = (w . f(tau) -
    V_0(s_0)) / temperature` (see the gradient identity in test_soft_bellman.py), and
    `V_0(s_0) = temperature log sum_tau exp(w . f(tau) / temperature)`, so `-d^2 log p / dw^2 =
    Cov[f(tau) | s_0] / temperature^2`, summed over demonstrations with their weights."""
    horizon = 4
    rng, succ, mdp, features = _deterministic_problem(seed, horizon=horizon)
    w = rng.normal(size=(2, features.num_features))
    log_pi = np.asarray(soft_value_iteration(mdp, features.reward(jnp.asarray(w[0])),
                                             temperature=temperature).log_policy)
    demos = sample_demonstrations(jax.random.key(seed), mdp, jnp.asarray(log_pi),
                                  num_demos=6, length=horizon)
    assert np.all(np.asarray(demos.lengths) == horizon)
    problem = make_problem(mdp, features, demos, bucket=False)
    resp = rng.random((6, 2))
    active = jnp.array([True, False])
    curvature = hessian_curvature(problem, jnp.asarray(w), jnp.asarray(resp), active,
                                  temperature, 0.0)
    phi = np.asarray(features.values)
    starts = np.asarray(demos.states)[:, 0]
    cov = {s: _feature_count_covariance(succ, phi, log_pi, s, horizon) for s in set(starts)}
    expected = sum(resp[n, 0] * cov[s] for n, s in enumerate(starts)) / temperature**2
    np.testing.assert_allclose(curvature[0], expected, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(curvature[1], 0.0)  # inactive slot
    assert np.linalg.eigvalsh(np.asarray(curvature[0])).min() > -1e-9  # concave likelihood


def test_log_evidence_with_the_hessian_matches_numpy():
    """The same evidence as the Fisher's formula (test_em.py) with any PSD curvature; the
    exact path takes its log-determinant from clamped eigenvalues."""
    rng = np.random.default_rng(2)
    n, k, d = 6, 3, 3
    w = rng.normal(size=(k, d))
    loglik = rng.normal(-8, 2, (n, k))
    roots = rng.normal(size=(k, d, d))
    curvature = roots @ np.swapaxes(roots, 1, 2)
    active = np.array([True, True, False])
    mass = np.array([4.0, 2.0, 0.0])
    config = EMConfig(alpha=0.7, prior_scale=2.0, occam="hessian")
    score, ll = log_evidence(jnp.asarray(w), jnp.asarray(mass), jnp.asarray(active),
                             jnp.asarray(loglik), jnp.asarray(curvature), config, jnp.ones(n))
    same, _ = log_evidence(jnp.asarray(w), jnp.asarray(mass), jnp.asarray(active),
                           jnp.asarray(loglik), jnp.asarray(curvature),
                           EMConfig(alpha=0.7, prior_scale=2.0, occam="fisher"), jnp.ones(n))
    pi = mass[:2] / mass[:2].sum()
    from scipy.special import gammaln, logsumexp
    ref_ll = logsumexp(np.log(pi) + loglik[:, :2], axis=1).sum()
    ref = ref_ll - np.sum(mass[:2] * np.log(pi)) + np.sum(np.log(0.7) + gammaln(mass[:2]))
    for c in range(2):
        ref -= 0.5 * np.linalg.slogdet(np.eye(d) + 4.0 * curvature[c])[1]
        ref -= np.sum(w[c] ** 2) / (2 * 4.0)
    assert float(ll) == pytest.approx(ref_ll, rel=1e-5)
    assert float(score) == pytest.approx(ref, rel=1e-5)
    assert float(same) == pytest.approx(ref, rel=1e-5)
    # Rounding below zero cannot flip the sign of the determinant: an eigenvalue of -0.3 is
    # clamped to 0 (det(I + s^2 C) would be negative: 1 - 4 * 0.3).
    bent = np.zeros((k, d, d))
    bent[:, 0, 0] = -0.3
    clamped, _ = log_evidence(jnp.asarray(w), jnp.asarray(mass), jnp.asarray(active),
                              jnp.asarray(loglik), jnp.asarray(bent), config, jnp.ones(n))
    flat = ref_ll - np.sum(mass[:2] * np.log(pi)) + np.sum(np.log(0.7) + gammaln(mass[:2]))
    flat -= sum(np.sum(w[c] ** 2) / 8.0 for c in range(2))
    assert float(clamped) == pytest.approx(flat, rel=1e-5)


def test_occam_curvature_dispatches_on_the_config(small_em):
    task, demos, _ = small_em.data(1)
    problem = make_problem(task.mdp, task.features, demos, bucket=False)
    weights = jax.random.normal(jax.random.key(0), (2, task.features.num_features))
    resp = jax.nn.softmax(jax.random.normal(jax.random.key(1), (12, 2)), axis=1)
    active = jnp.array([True, True])
    grads = demo_gradients(problem, weights, 1.0, 0.0, active)
    fisher = occam_curvature(problem, EMConfig(), weights, resp, active, grads)  # default
    exact = occam_curvature(problem, EMConfig(occam="hessian"), weights, resp, active)
    np.testing.assert_allclose(fisher, fisher_curvature(resp, grads))
    np.testing.assert_allclose(exact, hessian_curvature(problem, weights, resp, active, 1.0, 0.0))
    # Both are PSD and differ: the empirical Fisher is not the curvature away from the MLE.
    for c in (fisher, exact):
        assert np.linalg.eigvalsh(np.asarray(c)).min() > -1e-3 * np.abs(np.asarray(c)).max()
    assert not np.allclose(fisher, exact, rtol=0.1)
    with pytest.raises(InputError, match="occam must be one of"):  # EMConfig built by hand
        occam_curvature(problem, EMConfig(occam="Hessian"), weights, resp, active, grads)


def test_occam_is_validated_and_changes_only_the_occam_factors(small_em):
    task, demos, labels = small_em.data(1)
    scale = small_em.em_kw["prior_scale"]
    for bad in ("Hessian", "exact", None, 1):
        with pytest.raises(InputError, match="occam must be one of 'fisher', 'hessian'"):
            partition_evidence(task.mdp, task.features, demos, labels, occam=bad)
        with pytest.raises(InputError, match="occam must be one of"):
            refine_partition(task.mdp, task.features, demos, labels, occam=bad)
        with pytest.raises(InputError, match="occam must be one of"):
            fit_em(jax.random.key(0), task.mdp, task.features, demos, occam=bad)
    fisher = partition_evidence(task.mdp, task.features, demos, labels,
                                prior_scale=scale)  # the default
    exact = partition_evidence(task.mdp, task.features, demos, labels,
                               prior_scale=scale, occam="hessian")
    assert np.isfinite(exact.score) and exact.score != fisher.score
    # Only the Occam factors differ: the same rewards and the same log-likelihood.
    np.testing.assert_allclose(exact.weights, fisher.weights, rtol=1e-5, atol=1e-5)
    assert exact.log_likelihood == pytest.approx(fisher.log_likelihood, rel=1e-6)
    # refine_partition passes `occam` on: its start is the Hessian's score of the partition.
    start = refine_partition(task.mdp, task.features, demos, labels, rounds=0,
                             prior_scale=scale, occam="hessian")
    assert start.start_score == pytest.approx(exact.score, rel=1e-6)


def test_a_demonstration_of_zero_responsibility_adds_no_curvature():
    _, _, mdp, features = _deterministic_problem(0)
    demos = Demonstrations(np.array([[0, 1, 2, 3], [1, 2, 0, 0]]),
                           np.array([[0, 1, 0, 1], [1, 0, 0, 0]]), np.array([4, 2]))
    demos.check_mdp(mdp, allow_impossible=True)
    problem = make_problem(mdp, features, demos, bucket=False, allow_impossible=True)
    w = jnp.ones((1, features.num_features))
    one = hessian_curvature(problem, w, jnp.array([[1.0], [0.0]]), jnp.array([True]), 1.0, 0.0)
    first = Demonstrations(demos.states[:1], demos.actions[:1], demos.lengths[:1])
    alone = make_problem(mdp, features, first, bucket=False, allow_impossible=True)
    ref = hessian_curvature(alone, w, jnp.array([[1.0]]), jnp.array([True]), 1.0, 0.0)
    np.testing.assert_allclose(one, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("flag, value", [("occam", "hessian"), ("refit", "lbfgs")])
def test_the_command_line_passes_em_options_to_em(small_em, tmp_path, flag, value):
    """`bcirl fit --method em --occam hessian` fits what `fit_em(occam="hessian")` fits, and
    `--refit lbfgs` what `fit_em(refit="lbfgs")` fits; summary.json records the option."""
    import json

    from bcirl import cli
    from bcirl.models import save_demos, save_mdp

    task, demos, labels = small_em.data(1)
    save_mdp(tmp_path / "mdp.npz", task.mdp, task.features)
    save_demos(tmp_path / "demos.npz", demos)
    args = ["--max-clusters", "3", "--restarts", "1", "--max-iterations", "8",
            "--refine-rounds", "0"]
    assert cli.main(["--no-cache", "fit", "--mdp", str(tmp_path / "mdp.npz"), "--demos",
                     str(tmp_path / "demos.npz"), "--method", "em", *args, f"--{flag}", value,
                     "--out", str(tmp_path / "fit")]) == 0
    summary = json.loads((tmp_path / "fit" / "summary.json").read_text())
    assert summary[flag] == value
    direct = fit_em(jax.random.key(0), task.mdp, task.features, demos, max_clusters=3,
                    restarts=1, max_iterations=8, refine_rounds=0, **{flag: value})
    np.testing.assert_allclose(summary["weights"], direct.weights, rtol=1e-5, atol=1e-5)
    assert summary["score"] == pytest.approx(direct.extras["score"], rel=1e-6)


@pytest.mark.parametrize("name, fitter", [("svi", "fit_svi"), ("nuts", "fit_nuts")])
def test_svi_and_nuts_pass_occam_to_their_em_start_and_record_it(monkeypatch, name, fitter):
    """The plumbing only (the fits are stand-ins): `occam` and `refit` reach the EM start and the
    result's extras; the em method itself is tested end to end above."""
    from bcirl.inference import methods
    from bcirl.inference.results import IRLResult

    seen = {}
    dummy = IRLResult(method=name, weights=np.zeros((1, 2)), mixing=np.ones(1),
                      responsibilities=np.ones((1, 1)), per_demo_log_likelihood=np.zeros(1),
                      feature_names=("a", "b"), extras={"kept": 1})
    monkeypatch.setattr(methods, "fit_em", lambda *a, **kw: seen.update(kw) or "em start")
    monkeypatch.setattr(methods, fitter, lambda *a, **kw: dummy)
    result = methods.METHODS[name].fit(jax.random.key(0), None, None, None, occam="hessian",
                                       refit="lbfgs")
    assert seen["occam"] == "hessian" and seen["refit"] == "lbfgs"
    assert result.extras == {"kept": 1, "occam": "hessian", "refit": "lbfgs"}
