"""Per-demonstration rewards (models/hierarchical.py): the (N, D) -> (N,) likelihood and the
hierarchical program's log density, centred and non-centred."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer.util import log_density
from scipy import stats

from bcirl.models import InputError, log_likelihood
from bcirl.models.hierarchical import demo_log_likelihoods, hierarchical_irl
from bcirl.tasks import colour_gridworld


@pytest.fixture(scope="module")
def world():
    task = colour_gridworld(4, 4, horizon=6)
    return task, task.demonstrations(jax.random.key(0), 5)


def test_each_demonstration_gets_its_own_reward(world):
    task, demos = world
    weights = np.asarray(jax.random.normal(jax.random.key(1), (5, task.features.num_features)))
    got = demo_log_likelihoods(task.mdp, task.features, demos, weights)
    for n in range(5):
        ref = log_likelihood(task.mdp, task.features.reward(weights[n]), demos.take([n]))[0]
        assert float(got[n]) == pytest.approx(float(ref), rel=1e-5)
    # Row n's gradient reaches only weights_n: the Jacobian is block diagonal.
    jac = np.asarray(jax.jacrev(lambda w: demo_log_likelihoods(task.mdp, task.features, demos,
                                                               w))(jnp.asarray(weights)))
    off = jac * (1 - np.eye(5))[:, :, None]
    assert np.all(off == 0) and np.all(np.abs(jac[np.arange(5), np.arange(5)]).sum(-1) > 0)


def test_log_density_centred_and_non_centred_by_hand(world):
    task, demos = world
    d = task.features.num_features
    rng = np.random.default_rng(0)
    mean, spread, z = rng.normal(size=d), np.abs(rng.normal(size=d)) + 0.5, rng.normal(size=(5, d))
    weights = mean + spread * z
    ll = np.asarray(demo_log_likelihoods(task.mdp, task.features, demos, weights))
    args = (task.mdp, task.features, demos)
    kw = dict(prior_scale=2.0, spread_scale=1.5)
    base = stats.norm(0, 2.0).logpdf(mean).sum() + stats.halfnorm(scale=1.5).logpdf(spread).sum()
    nc, _ = log_density(hierarchical_irl, args, kw, {"mean": mean, "spread": spread, "z": z})
    assert float(nc) == pytest.approx(base + stats.norm.logpdf(z).sum() + ll.sum(), rel=1e-5)
    c, _ = log_density(hierarchical_irl, args, dict(kw, noncentred=False),
                       {"mean": mean, "spread": spread, "weights": weights})
    ref = base + stats.norm(mean, spread).logpdf(weights).sum() + ll.sum()
    assert float(c) == pytest.approx(ref, rel=1e-5)


def test_bad_input_is_named(world):
    task, demos = world
    with pytest.raises(InputError, match=r"weights must be \(N=5, D=2\)"):
        demo_log_likelihoods(task.mdp, task.features, demos, np.zeros((4, 2)))
    # Nested lists and NumPy scalars are numbers too.
    rows = np.zeros((5, 2))
    np.testing.assert_array_equal(demo_log_likelihoods(task.mdp, task.features, demos,
                                                       rows.tolist()),
                                  demo_log_likelihoods(task.mdp, task.features, demos, rows))
    sites = {"mean": np.zeros(2), "spread": np.ones(2), "z": rows}
    args = (task.mdp, task.features, demos)
    assert np.isfinite(float(log_density(hierarchical_irl, args,
                                         {"prior_scale": np.float32(2.0)}, sites)[0]))
    # Per-demonstration weights (a mask) are a likelihood scale too; negative ones are not.
    mask = np.array([1.0, 1.0, 1.0, 1.0, 0.0])
    assert np.isfinite(float(log_density(hierarchical_irl, args, {"likelihood_scale": mask},
                                         sites)[0]))
    for bad, match in (({"likelihood_scale": -mask}, "likelihood_scale must be non-negative"),
                       ({"likelihood_scale": -1.0}, "likelihood_scale must be a positive"),
                       ({"prior_mean": float("nan")}, "prior_mean must be a finite number")):
        with pytest.raises(InputError, match=match):
            log_density(hierarchical_irl, args, bad, sites)
    with pytest.raises(InputError, match="spread_scale must be a positive number"):
        log_density(hierarchical_irl, (task.mdp, task.features, demos), {"spread_scale": 0.0},
                    {})
