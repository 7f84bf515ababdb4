"""Relative-entropy IRL (inference/relent.py): agreement with MaxEnt where both apply, the
dual's gradient against NumPy, the L1 slack, bad input.

Seeds fixed before running: data 30, samples 1."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl.inference.relent import fit_relent, relent_dual
from bcirl.inference.trajectory_maxent import fit_trajectory_maxent
from bcirl.models import InputError
from bcirl.models.trajectory import TrajectoryModel
from bcirl.tasks.crossing import crossing_task

# One worker runs the module: its module fixtures are built, and their programs
# compiled, once rather than on each worker.
pytestmark = pytest.mark.xdist_group("relent")

LQ = TrajectoryModel(features=("goal", "effort"), dynamics="double_integrator", dt=0.5)


@pytest.fixture(scope="module")
def lq_task():
    """24 linear-quadratic scenes of 3 steps (d = 6): MaxEnt's Laplace likelihood is exact
    and 20 000 samples per scene give importance sampling a few hundred effective samples."""
    return crossing_task(jax.random.key(30), 24, weights=[1.0, 1.0], model=LQ, horizon=3)


def test_agrees_with_maxent_where_both_apply(lq_task):
    maxent = fit_trajectory_maxent(LQ, lq_task.scenes, lq_task.controls)
    fit = fit_relent(jax.random.key(1), LQ, lq_task.scenes, lq_task.controls,
                     num_samples=20_000, scale=2.0)
    assert fit.converged and maxent.converged
    a, b = maxent.weights[0], fit.weights[0]
    assert a @ b / np.linalg.norm(a) / np.linalg.norm(b) > 0.999
    np.testing.assert_allclose(b, a, rtol=0.05)
    assert np.median(fit.extras["ess"]) > 100
    assert np.all(np.diff(fit.history) <= 1e-6 * np.abs(fit.history[1:]))


def test_dual_gradient_is_expected_minus_demonstrated_features():
    rng = np.random.default_rng(0)
    n, k, d = 3, 50, 4
    demo, feats, log_q = rng.normal(size=(n, d)), rng.normal(size=(n, k, d)), rng.normal(
        size=(n, k))
    mask = np.array([1.0, 1.0, 0.0])
    w = rng.normal(size=d)
    got = jax.grad(relent_dual)(jnp.asarray(w, jnp.float32), *(jnp.asarray(x, jnp.float32)
                                                               for x in (demo, feats, log_q,
                                                                         mask)))
    log_a = feats @ w - log_q
    p = np.exp(log_a - log_a.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    want = ((np.einsum("nk,nkd->nd", p, feats) - demo) * mask[:, None]).sum(0) / mask.sum()
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_l1_slack_shrinks_the_weights(lq_task):
    kwargs = dict(num_samples=2_000, scale=2.0, optimizer="subgradient", learning_rate=0.5,
                  max_iterations=150)
    plain = fit_relent(jax.random.key(1), LQ, lq_task.scenes, lq_task.controls, **kwargs)
    slack = fit_relent(jax.random.key(1), LQ, lq_task.scenes, lq_task.controls, l1=0.5,
                       **kwargs)
    assert np.abs(slack.weights).sum() < np.abs(plain.weights).sum()
    assert np.all(np.isfinite(plain.weights)) and len(plain.history) > 0


def test_bad_input_is_refused(lq_task):
    key, scenes, controls = jax.random.key(0), lq_task.scenes, lq_task.controls
    with pytest.raises(InputError, match="optimizer must be"):
        fit_relent(key, LQ, scenes, controls, optimizer="newton")
    with pytest.raises(InputError, match="subgradient"):
        fit_relent(key, LQ, scenes, controls, l1=0.1)
    with pytest.raises(InputError, match="scale must be a positive"):
        fit_relent(key, LQ, scenes, controls, scale=0.0)
    with pytest.raises(InputError, match="num_samples"):
        fit_relent(key, LQ, scenes, controls, num_samples=0)
    with pytest.raises(InputError, match=r"controls must have shape"):
        fit_relent(key, LQ, scenes, np.zeros((2, 3, 2)))
