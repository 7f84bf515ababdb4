"""Trajectory model and likelihood (models/trajectory.py, models/trajectory_likelihood.py)
against plain-NumPy references: rollouts, the linear-quadratic closed form of log Z, Monte
Carlo expectations, and importance sampling as the sample size grows."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.models import InputError
from bcirl.models.trajectory import (
    Scene,
    TrajectoryModel,
    check_controls,
    check_scenes,
    rollout,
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

LQ = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator", dt=0.1)


def _np_rollout(dynamics, start, controls, dt):
    """Plain-NumPy loop over the dynamics of the module docstring."""
    states = [np.asarray(start, float)]
    for a in np.asarray(controls, float):
        x = states[-1].copy()
        if dynamics == "unicycle":
            x = np.array([x[0] + dt * x[3] * math.cos(x[2]), x[1] + dt * x[3] * math.sin(x[2]),
                          x[2] + dt * a[1], x[3] + dt * a[0]])
        else:
            x = np.concatenate([x[:2] + dt * x[2:] + 0.5 * dt**2 * a, x[2:] + dt * a])
        states.append(x)
    return np.stack(states)


def _lq_scene(t, seed=0):
    rng = np.random.default_rng(seed)
    dtype = jnp.result_type(float)
    return Scene(jnp.asarray(rng.normal(size=4), dtype), jnp.asarray(rng.normal(size=2) * 2, dtype),
                 jnp.zeros((1, t + 1, 2), dtype), jnp.zeros(1, dtype))


def _lq_closed_form(scene, w, t, dt):
    """`log Z`, mean and covariance of `exp(w . Phi(u))` for the double integrator with
    (goal, effort) features: `r(u) = -u.A u + b.u + c`, built in NumPy from the rollout's
    linear map."""
    start, goal = np.asarray(scene.start), np.asarray(scene.goal)
    d = 2 * t
    free = _np_rollout("double_integrator", start, np.zeros((t, 2)), dt)[1:, :2].reshape(-1)
    basis = np.stack([_np_rollout("double_integrator", np.zeros(4), e.reshape(t, 2), dt)
                      [1:, :2].reshape(-1) for e in np.eye(d)], axis=1)  # (2T, d)
    offset = free - np.tile(goal, t)
    a = w[0] * dt * basis.T @ basis + w[1] * dt * np.eye(d)
    b = -2 * w[0] * dt * basis.T @ offset
    c = -w[0] * dt * offset @ offset
    sign, logdet = np.linalg.slogdet(a)
    log_z = c + 0.25 * b @ np.linalg.solve(a, b) + 0.5 * d * math.log(math.pi) - 0.5 * logdet
    return log_z, np.linalg.solve(2 * a, b), np.linalg.inv(2 * a)


@pytest.mark.parametrize("dynamics", ["unicycle", "double_integrator"])
def test_rollout_matches_numpy(dynamics):
    rng = np.random.default_rng(1)
    start, controls = rng.normal(size=4), rng.normal(size=(12, 2))
    model = TrajectoryModel(dynamics=dynamics)
    got = rollout(model, jnp.asarray(start, jnp.float32), jnp.asarray(controls, jnp.float32))
    np.testing.assert_allclose(got, _np_rollout(dynamics, start, controls, 0.1), rtol=1e-5,
                               atol=1e-5)


def test_features_match_numpy():
    rng = np.random.default_rng(2)
    t, m = 6, 2
    model = TrajectoryModel(features=("goal", "effort", "effort_velocity", "effort_heading",
                                      "proximity", "predicted_proximity"), radius=1.5)
    start, goal = rng.normal(size=4), rng.normal(size=2)
    others, controls = rng.normal(size=(m, t + 1, 2)), rng.normal(size=(t, 2))
    mask = np.array([1.0, 0.0])  # the second agent is padding
    scene = Scene(*(jnp.asarray(x, jnp.float32) for x in (start, goal, others, mask)))
    got = trajectory_features(model, scene, jnp.asarray(controls, jnp.float32))
    states = _np_rollout("unicycle", start, controls, 0.1)[1:]
    pos = states[:, :2]
    vel = states[:, 3:4] * np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], -1)
    q, q_prev = others[0, 1:], others[0, :-1]
    prox = np.exp(-np.sum((pos - q) ** 2, -1) / (2 * 1.5**2)).sum()
    pred = np.exp(-np.sum((pos + 0.1 * vel - (2 * q - q_prev)) ** 2, -1) / (2 * 1.5**2)).sum()
    want = -0.1 * np.array([np.sum((pos - goal) ** 2), np.sum(controls**2),
                            np.sum(controls[:, 0] ** 2), np.sum(controls[:, 1] ** 2), prox, pred])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_laplace_equals_closed_form_linear_quadratic(x64, seed):
    t = 8
    scene = _lq_scene(t, seed)
    w = np.array([1.5, 0.7]) * (seed + 1)
    log_z, mean, _ = _lq_closed_form(scene, w, t, LQ.dt)
    rng = np.random.default_rng(seed)
    # Exact around any point (the reward is quadratic), and at the optimum found by Newton.
    anywhere = jnp.asarray(rng.normal(size=(t, 2)))
    got = laplace_log_partition(jnp.asarray(w), expand(LQ, scene, anywhere))
    assert bool(got.ok)
    np.testing.assert_allclose(float(got.log_z), log_z, rtol=1e-10, atol=1e-9)
    u_star, at_opt = laplace_at_optimum(LQ, scene, jnp.asarray(w), jnp.zeros((t, 2)))
    np.testing.assert_allclose(np.asarray(u_star).reshape(-1), mean, atol=1e-8)
    np.testing.assert_allclose(float(at_opt.log_z), log_z, rtol=1e-10, atol=1e-9)


def test_laplace_samples_have_the_exact_moments(x64):
    t = 3
    scene = _lq_scene(t, 5)
    w = np.array([2.0, 1.0])
    _, mean, cov = _lq_closed_form(scene, w, t, LQ.dt)
    draws = sample_laplace(jax.random.key(0), LQ, scene, jnp.asarray(w), jnp.zeros((t, 2)),
                           40_000)
    flat = np.asarray(draws).reshape(len(draws), -1)
    se = np.sqrt(np.diag(cov) / len(flat))
    assert np.all(np.abs(flat.mean(0) - mean) < 5 * se)
    np.testing.assert_allclose(np.cov(flat.T), cov, atol=0.05 * np.abs(cov).max())


def test_importance_sampling_converges_to_closed_form(x64):
    """Error of the IS estimate of log Z shrinks like 1/sqrt(K) (over 40 repeats per K), and
    its reported variance matches the spread across repeats."""
    t = 3
    scene = _lq_scene(t, 3)
    w = jnp.asarray([1.0, 1.0])
    exact, mean, cov = _lq_closed_form(scene, np.asarray(w), t, LQ.dt)
    centre = jnp.asarray(mean.reshape(t, 2) + 0.3)  # off the mode, like a demonstration
    scale = 1.5 * float(np.sqrt(np.diag(cov).max()))
    keys = jax.random.split(jax.random.key(11), 40)
    rmse, reported = [], []
    for k in (100, 1_000, 10_000):
        est = jax.vmap(lambda key, k=k: importance_log_partition(key, LQ, scene, w, centre,
                                                                 scale, k))(keys)
        err = np.asarray(est.log_z) - exact
        rmse.append(float(np.sqrt(np.mean(err**2))))
        reported.append(float(np.sqrt(np.mean(est.log_z_variance))))
        assert np.all(np.asarray(est.ess) >= 1) and np.all(np.asarray(est.ess) <= k)
    ratios = np.array(rmse[:-1]) / np.array(rmse[1:])
    assert np.all((ratios > 10**0.5 / 2) & (ratios < 10**0.5 * 2)), (rmse, ratios)
    assert rmse[-1] < 0.02
    np.testing.assert_allclose(reported, rmse, rtol=0.5)


def test_gradient_is_empirical_minus_expected_features_lq(x64):
    """d log p(u_demo) / dw = Phi(u_demo) - E_p[Phi], E_p by NumPy Monte Carlo from the exact
    Gaussian and a NumPy rollout."""
    t = 3
    scene = _lq_scene(t, 7)
    w = np.array([1.2, 0.8])
    _, mean, cov = _lq_closed_form(scene, w, t, LQ.dt)
    rng = np.random.default_rng(7)
    demo = rng.multivariate_normal(mean, cov).reshape(t, 2)
    grad = jax.grad(laplace_log_likelihood)(jnp.asarray(w), expand(LQ, scene, jnp.asarray(demo)))

    def np_features(u):
        pos = _np_rollout("double_integrator", np.asarray(scene.start), u, LQ.dt)[1:, :2]
        return -LQ.dt * np.array([np.sum((pos - np.asarray(scene.goal)) ** 2), np.sum(u**2)])

    draws = rng.multivariate_normal(mean, cov, size=50_000).reshape(-1, t, 2)
    phi = np.stack([np_features(u) for u in draws])
    want = np_features(demo) - phi.mean(0)
    se = phi.std(0) / np.sqrt(len(phi))
    assert np.all(np.abs(np.asarray(grad) - want) < 5 * se), (grad, want, se)


def test_gradient_identity_under_the_laplace_gaussian():
    """Away from the linear-quadratic case (unicycle, proximity features), the gradient of the
    Laplace log-likelihood equals Phi(u0) minus the expectation of the features' second-order
    expansion under the Laplace Gaussian N(u0 + (-H)^-1 g, (-H)^-1), computed in NumPy."""
    with jax.enable_x64(True):
        model = TrajectoryModel(radius=1.5)
        rng = np.random.default_rng(4)
        t = 6
        others = np.cumsum(rng.normal(size=(2, t + 1, 2)) * 0.2, axis=1) + np.array([1.0, 0.5])
        scene = Scene(jnp.array([-1.0, 0.0, 0.0, 1.0]), jnp.array([1.0, 0.0]),
                      jnp.asarray(others), jnp.ones(2))
        w = np.array([1.0, 2.0, 0.5, 0.5])
        demo = 0.3 * jnp.asarray(rng.normal(size=(t, 2)))
        ex = jax.jit(expand, static_argnums=0)(model, scene, demo)
        assert bool(laplace_log_partition(jnp.asarray(w), ex).ok)
        grad = np.asarray(jax.grad(laplace_log_likelihood)(jnp.asarray(w), ex))
        phi, jac, hess = (np.asarray(x) for x in ex[:3])
        neg_h = -np.einsum("k,kij->ij", w, hess)
        cov = np.linalg.inv(neg_h)
        mu = cov @ (jac.T @ w)
        expected = phi + jac @ mu + 0.5 * (np.einsum("kij,ji->k", hess, cov)
                                           + np.einsum("i,kij,j->k", mu, hess, mu))
        np.testing.assert_allclose(grad, phi - expected, rtol=1e-8, atol=1e-10)


def test_not_positive_definite_gives_infinite_log_z_and_finite_gradient():
    scene = _lq_scene(4)
    scene = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), scene)
    model = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator")
    ex = expand(model, scene, jnp.zeros((4, 2)))
    w = jnp.array([1.0, -5.0])  # rewards effort: no finite normaliser
    assert not bool(laplace_log_partition(w, ex).ok)
    assert float(laplace_log_partition(w, ex).log_z) == np.inf
    assert np.all(np.isfinite(jax.grad(laplace_log_likelihood)(w, ex)))


def test_bad_input_is_refused():
    good = Scene(jnp.zeros((2, 4)), jnp.zeros((2, 2)), jnp.zeros((2, 1, 6, 2)), jnp.ones((2, 1)))
    check_scenes(good)
    with pytest.raises(InputError, match="scenes.start must have shape"):
        check_scenes(good._replace(start=jnp.zeros((2, 5))))
    with pytest.raises(InputError, match="scenes.goal must have shape"):
        check_scenes(good._replace(goal=jnp.zeros((2, 3))))
    with pytest.raises(InputError, match="non-finite"):
        check_scenes(good._replace(others=good.others.at[1, 0, 2, 1].set(jnp.nan)))
    with pytest.raises(InputError, match="empty"):
        check_scenes(Scene(jnp.zeros((0, 4)), jnp.zeros((0, 2)), jnp.zeros((0, 1, 6, 2)),
                           jnp.ones((0, 1))))
    with pytest.raises(InputError, match="0 or 1"):
        check_scenes(good._replace(others_mask=jnp.full((2, 1), 0.5)))
    with pytest.raises(InputError, match="must be a bcirl.models.trajectory.Scene"):
        check_scenes({"start": 1})
    with pytest.raises(InputError, match=r"controls must have shape \(N, T, 2\)"):
        check_controls("controls", np.zeros((2, 4, 2)), 2, 5)
    with pytest.raises(InputError, match="non-finite value"):
        check_controls("controls", np.full((2, 5, 2), np.inf), 2, 5)
    with pytest.raises(InputError, match="unknown trajectory feature"):
        TrajectoryModel(features=("goal", "speed"))
    with pytest.raises(InputError, match="dynamics"):
        TrajectoryModel(dynamics="bicycle")
    with pytest.raises(InputError, match="dt must be"):
        TrajectoryModel(dt=0.0)
    with pytest.raises(InputError, match="at least one"):
        TrajectoryModel(features=())
