"""Trajectories of different lengths (`Scene.length`): a scene padded from L to T steps must
give exactly what its truncation to L steps gives, in the features, the Laplace and
importance-sampled partition functions, the optimal controls, the Laplace draws, the fits'
likelihoods and the file format; checked against the truncated scenes and the
linear-quadratic closed form of tests/test_trajectory.py.

Seeds fixed before running: scenes 0-3 and 5, demonstrations 7, samples 0 and 11."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bcirl.inference._trajectory_checks import check_proposal_scale
from bcirl.inference.planning_metric import score_predictions
from bcirl.inference.relent import fit_relent
from bcirl.inference.trajectory_maxent import (
    fit_trajectory_maxent,
    make_trajectory_problem,
    per_demo_log_likelihood,
)
from bcirl.models import InputError, load_trajectories, save_trajectories
from bcirl.models.trajectory import (
    FEATURES,
    Scene,
    TrajectoryModel,
    check_scenes,
    trajectory_features,
)
from bcirl.models.trajectory_likelihood import (
    expand,
    importance_log_partition,
    laplace_at_optimum,
    laplace_log_likelihood,
    laplace_log_partition,
    sample_laplace,
)
from bcirl.tasks.crossing import TRUE_WEIGHTS, crossing_scenes, crossing_task, demonstrate

from .test_trajectory import LQ, _lq_closed_form, _lq_scene

pytestmark = pytest.mark.xdist_group("trajectory_lengths")

ALL = TrajectoryModel(features=FEATURES, radius=1.5)
T = 8


def _random_scene(seed: int, t: int = T) -> Scene:
    rng = np.random.default_rng(seed)
    others = np.cumsum(rng.normal(size=(2, t + 1, 2)) * 0.3, axis=1) + rng.normal(size=2)
    return Scene(*(jnp.asarray(x, jnp.float32) for x in (
        np.r_[rng.normal(size=2), 0.3, 1.0], rng.normal(size=2) * 2, others, [1.0, 1.0])))


def _truncate(scene: Scene, length: int) -> Scene:
    return scene._replace(others=scene.others[:, :length + 1], length=None)


_features = jax.jit(functools.partial(trajectory_features, ALL))
_jit_expand = jax.jit(expand, static_argnums=0)
_jit_ll = jax.jit(laplace_log_likelihood)


@given(seed=st.integers(0, 3), length=st.integers(1, T))
def test_padded_features_are_the_truncated_ones(seed, length):
    """Whatever the controls past the length hold."""
    scene = _random_scene(seed)
    rng = np.random.default_rng(seed + 100)
    u = jnp.asarray(rng.normal(size=(T, 2)), jnp.float32)
    junk = u.at[length:].set(50.0)
    padded = _features(scene._replace(length=jnp.asarray(length)), junk)
    np.testing.assert_allclose(padded, _features(_truncate(scene, length), u[:length]),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("length", [1, 3, 7])
def test_laplace_of_a_padded_lq_scene_is_the_truncated_closed_form(x64, length):
    t = 7
    scene = _lq_scene(t, seed=length)
    w = np.array([1.5, 0.7])
    exact, mean, cov = _lq_closed_form(_truncate(scene, length), w, length, LQ.dt)
    padded = scene._replace(length=jnp.asarray(length))
    around = jnp.asarray(np.random.default_rng(0).normal(size=(t, 2)))
    got = laplace_log_partition(jnp.asarray(w), expand(LQ, padded, around))
    assert bool(got.ok)
    np.testing.assert_allclose(float(got.log_z), exact, rtol=1e-10, atol=1e-9)
    u_star, at_opt = laplace_at_optimum(LQ, padded, jnp.asarray(w), around)
    np.testing.assert_allclose(np.asarray(u_star[:length]).reshape(-1), mean, atol=1e-8)
    assert np.all(np.asarray(u_star[length:]) == 0.0)
    np.testing.assert_allclose(float(at_opt.log_z), exact, rtol=1e-10, atol=1e-9)


def test_laplace_draws_of_a_padded_scene_have_the_truncated_moments(x64):
    t, length = 5, 3
    scene = _lq_scene(t, 5)
    w = np.array([2.0, 1.0])
    _, mean, cov = _lq_closed_form(_truncate(scene, length), w, length, LQ.dt)
    draws = np.asarray(sample_laplace(jax.random.key(0), LQ, scene._replace(
        length=jnp.asarray(length)), jnp.asarray(w), jnp.zeros((t, 2)), 40_000))
    assert np.all(draws[:, length:] == 0.0)
    flat = draws[:, :length].reshape(len(draws), -1)
    se = np.sqrt(np.diag(cov) / len(flat))
    assert np.all(np.abs(flat.mean(0) - mean) < 5 * se)
    np.testing.assert_allclose(np.cov(flat.T), cov, atol=0.05 * np.abs(cov).max())


def test_importance_sampling_of_a_padded_scene_estimates_the_truncated_partition(x64):
    """The proposal perturbs only the live controls: over 20 repeats of 10 000 samples the
    estimate's error is within 4 reported standard errors of the truncated closed form, as
    for an unpadded scene (padding counted in the proposal density would add its own
    noise and an infinite expectation)."""
    t, length = 6, 3
    scene = _lq_scene(t, 3)
    w = jnp.asarray([1.0, 1.0])
    exact, mean, cov = _lq_closed_form(_truncate(scene, length), np.asarray(w), length, LQ.dt)
    centre = jnp.zeros((t, 2)).at[:length].set(mean.reshape(length, 2) + 0.3)
    scale = 1.5 * float(np.sqrt(np.diag(cov).max()))
    padded = scene._replace(length=jnp.asarray(length))
    est = jax.vmap(lambda key: importance_log_partition(key, LQ, padded, w, centre, scale,
                                                        10_000))(jax.random.split(
                                                            jax.random.key(11), 20))
    err = np.asarray(est.log_z) - exact
    assert np.sqrt(np.mean(err**2)) < 4 * np.sqrt(np.mean(np.asarray(est.log_z_variance)))
    assert np.sqrt(np.mean(err**2)) < 0.02


@pytest.fixture(scope="module")
def mixed():
    """8 crossing scenes of 16 steps cut to lengths drawn in [6, 16], demonstrated."""
    lengths = np.random.default_rng(1).integers(6, 17, 8)
    scenes = crossing_scenes(jax.random.key(5), 8, horizon=16)
    scenes = scenes._replace(length=jnp.asarray(lengths))
    return scenes, demonstrate(jax.random.key(7), TrajectoryModel(), scenes, TRUE_WEIGHTS), lengths


def test_demonstrations_stop_at_their_lengths(mixed):
    _, controls, lengths = mixed
    controls = np.asarray(controls)
    past = np.arange(16)[None] >= lengths[:, None]
    assert np.all(controls[past] == 0.0)
    assert np.all(np.abs(controls[~past]).sum(-1) > 0)


def test_a_padded_problem_has_each_truncated_demonstrations_likelihood(mixed):
    scenes, controls, lengths = mixed
    model = TrajectoryModel()
    problem = make_trajectory_problem(model, scenes, controls)
    w = jnp.asarray([1.0, 2.0, 5.0, 3.0])
    got = np.asarray(per_demo_log_likelihood(w, problem.expansion))[:8]
    for i in (0, 5, 7):
        scene = _truncate(jax.tree.map(lambda x, i=i: x[i], scenes), int(lengths[i]))
        want = _jit_ll(w, _jit_expand(model, scene, controls[i, :lengths[i]]))
        np.testing.assert_allclose(got[i], float(want), rtol=1e-5)


def test_fits_on_mixed_lengths_recover_the_identified_weights():
    """Recovery on 48 scenes of lengths 10-30 (the two proximity terms are nearly collinear on
    short trajectories, so their sum is what the data identify: checked within 25%)."""
    lengths = np.random.default_rng(2).integers(10, 31, 48)
    task = crossing_task(jax.random.key(3), 48, horizon=30, lengths=lengths)
    fit = fit_trajectory_maxent(task.model, task.scenes, task.controls)
    assert fit.converged
    w, true = fit.weights[0], np.asarray(task.weights)
    np.testing.assert_allclose(w[:2], true[:2], rtol=0.15)
    np.testing.assert_allclose(w[2:].sum(), true[2:].sum(), rtol=0.25)
    assert np.all(np.diff(fit.history) <= 1e-5 * np.abs(fit.history[1:]))


def test_relent_agrees_with_maxent_on_mixed_lengths(x64):
    """The linear-quadratic case (where MaxEnt's Laplace likelihood is exact), lengths 1-3 of
    3; relent's samples perturb only each scene's live controls."""
    model = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator", dt=0.5)
    lengths = np.random.default_rng(0).integers(1, 4, 24)
    task = crossing_task(jax.random.key(30), 24, weights=[1.0, 1.0], model=model, horizon=3,
                         lengths=lengths)
    maxent = fit_trajectory_maxent(model, task.scenes, task.controls)
    fit = fit_relent(jax.random.key(1), model, task.scenes, task.controls,
                     num_samples=20_000, scale=2.0)
    assert fit.converged and maxent.converged
    np.testing.assert_allclose(fit.weights[0], maxent.weights[0], rtol=0.05)


def test_file_round_trip_keeps_the_lengths(mixed, tmp_path):
    scenes, controls, lengths = mixed
    path = tmp_path / "mixed.npz"
    save_trajectories(path, TrajectoryModel(), scenes, controls)
    loaded = load_trajectories(path)
    np.testing.assert_array_equal(np.asarray(loaded.scenes.length), lengths)
    np.testing.assert_array_equal(np.asarray(loaded.controls), np.asarray(controls))
    # Padding may hold anything finite: controls past a length read as 0, states and other
    # agents' positions past it are not checked.
    with np.load(path) as f:
        arrays = dict(f)
    full = {k: a.copy() for k, a in arrays.items()}
    full["lengths"] = np.full(8, 16)
    past = np.arange(16)[None] >= lengths[:, None]
    arrays["controls"][past] = 9.0
    arrays["states"][np.concatenate([np.zeros((8, 1), bool), past], 1)] = -9.0
    np.savez(path, **arrays)
    again = load_trajectories(path)
    np.testing.assert_array_equal(np.asarray(again.controls), np.asarray(controls))
    # All lengths T: read as unpadded scenes (length None), the programs of full-length data.
    np.savez(path, **full)
    assert load_trajectories(path).scenes.length is None


@pytest.mark.parametrize("length, message", [
    (np.array([3, 0]), r"scenes.length must hold whole numbers of steps in \[1, T\] = "
                       r"\[1, 4\] .* got 0 at index \(1,\)"),
    (np.array([3, 5]), r"got 5 at index \(1,\)"),
    (np.array([3.0, 1.5]), r"got 1.5 at index \(1,\)"),
    (np.array([3]), r"scenes.length must have shape \(2,\)"),
    (np.array([True, True]), "not booleans"),
    (np.array(["3", "3"]), "must hold whole numbers of steps, got strings"),
    (np.array([3.0, np.nan]), "non-finite"),
])
def test_bad_lengths_are_refused_naming_them(length, message):
    scenes = crossing_scenes(jax.random.key(0), 2, horizon=4)
    with pytest.raises(InputError, match=message):
        check_scenes(scenes._replace(length=length))


def test_prediction_scores_of_a_padded_scene_are_the_truncated_ones():
    """ADE, FDE and the closest approach read steps 0..L only: a prediction exact up to the
    length and wrong in the padding scores as exact (review finding)."""
    task = crossing_task(jax.random.key(0), 1, horizon=8, lengths=[3])
    scene = jax.tree.map(lambda x: x[0], task.scenes)
    truncated = _truncate(scene, 3)
    wrong_padding = scene.others.at[:, 4:].add(10.0)
    late = scene.others.at[:, 1:].add(0.5)
    padded = score_predictions(task.model, scene, task.weights,
                               jnp.stack([wrong_padding, late]))
    cut = score_predictions(task.model, truncated, task.weights,
                            jnp.stack([wrong_padding, late])[:, :, :4])
    for name in ("ade", "fde", "min_distance", "regret"):
        np.testing.assert_allclose(getattr(padded, name), getattr(cut, name), rtol=1e-4,
                                   atol=1e-4, err_msg=name)
    assert float(padded.ade[0]) == 0.0 and float(padded.fde[0]) == 0.0


def test_a_zero_or_infinite_proposal_sd_on_the_padding_is_harmless():
    scene = _random_scene(0)._replace(length=jnp.asarray(3))
    w = jnp.asarray([1.0, 2.0, 2.0, 1.0, 0.5, 0.5])
    u = jnp.zeros((T, 2))
    ones = importance_log_partition(jax.random.key(0), ALL, scene, w, u, jnp.ones((T, 2)), 256)
    for pad in (0.0, jnp.inf):
        got = importance_log_partition(jax.random.key(0), ALL, scene, w, u,
                                       jnp.ones((T, 2)).at[3:].set(pad), 256)
        assert float(got.log_z) == pytest.approx(float(ones.log_z), rel=1e-6)


def test_hand_built_lengths_are_checked_where_they_are_concrete():
    scene = _random_scene(0)
    for bad in (0, T + 1, 2.5):
        with pytest.raises(InputError, match=r"length must hold whole numbers of steps in "):
            trajectory_features(ALL, scene._replace(length=jnp.asarray(bad)), jnp.zeros((T, 2)))


def test_the_proposal_check_counts_live_controls_only():
    controls = np.zeros((4, 16, 2))
    controls[:, :2] = 1.5  # two live steps of size 1.5, fourteen of padding
    live = np.zeros((4, 16))
    live[:, :2] = 1.0
    check_proposal_scale("scale", 0.016, controls, live)
    with pytest.raises(InputError, match=r"RMS 1.5 in the larger channel"):
        check_proposal_scale("scale", 0.014, controls, live)


def test_nuts_records_the_controls_as_fitted_and_the_lengths():
    from bcirl.inference.trajectory_bayes import _observed

    model = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator", dt=0.5)
    scenes = crossing_scenes(jax.random.key(0), 3, horizon=4, dynamics="double_integrator")
    scenes = scenes._replace(length=jnp.asarray([4, 2, 1]))
    controls = np.ones((3, 4, 2))
    observed = _observed(make_trajectory_problem(model, scenes, controls), 3)
    np.testing.assert_array_equal(observed["lengths"], [4, 2, 1])
    np.testing.assert_array_equal(observed["controls"].sum(axis=(1, 2)), [8.0, 4.0, 2.0])
