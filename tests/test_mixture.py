"""NumPyro programs: exact marginalisation checked by brute force over assignments; one
program serves MAP, SVI and NUTS; bad static arguments raise InputError."""

import itertools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import optax
import pytest
from numpyro.infer import MCMC, NUTS, SVI, Trace_ELBO
from numpyro.infer.autoguide import AutoNormal
from numpyro.infer.util import log_density
from scipy import stats
from scipy.special import logsumexp

from bcirl.models import InputError, log_likelihood
from bcirl.models.mixture import (
    bayesian_irl,
    check_problem,
    cluster_log_likelihoods,
    cluster_responsibilities,
    dp_mixture_irl,
    log_gaussian_prior,
    log_stick_breaking,
    mixture_irl,
)
from bcirl.tasks import block_gridworld, colour_gridworld


def _tiny(num_demos=3, seed=0):
    """A 4x4 block world (D = 4), horizon 4, demonstrations from two experts."""
    task = block_gridworld(jax.random.key(seed), 2, size=4, block=2, reward_scale=2.0,
                           horizon=4)
    a = task.demonstrations(jax.random.key(seed + 1), num_demos - num_demos // 2, expert=0)
    b = task.demonstrations(jax.random.key(seed + 2), num_demos // 2, expert=1)
    demos = type(a)(np.concatenate([a.states, b.states]), np.concatenate([a.actions, b.actions]),
                    np.concatenate([a.lengths, b.lengths]))
    return task, demos


def _brute_force(log_mixing, per):
    """log sum over all K^N assignments of prod_n mixing_{z_n} p(demo_n | w_{z_n})."""
    n, k = per.shape
    terms = [sum(log_mixing[z[i]] + per[i, z[i]] for i in range(n))
             for z in itertools.product(range(k), repeat=n)]
    return logsumexp(terms)


def _per_demo_matrix(task, demos, weights):
    return np.stack([np.asarray(log_likelihood(task.mdp, task.features.reward(w), demos))
                     for w in np.asarray(weights)], axis=1)


def test_log_stick_breaking_matches_numpy():
    beta = np.array([0.3, 0.5, 0.9])
    expected = [0.3, 0.7 * 0.5, 0.7 * 0.5 * 0.9, 0.7 * 0.5 * 0.1]
    got = np.exp(np.asarray(log_stick_breaking(jnp.asarray(beta))))
    assert got == pytest.approx(expected, rel=1e-6)
    assert got.sum() == pytest.approx(1.0)
    # One cluster (no sticks) takes everything, batched or not.
    assert np.asarray(log_stick_breaking(jnp.zeros(0))).tolist() == [0.0]
    assert np.asarray(log_stick_breaking(jnp.zeros((4, 0)))).shape == (4, 1)


def test_log_gaussian_prior_matches_numpy():
    w = np.array([[1.0, -2.0], [0.5, 0.0]])
    got = np.asarray(log_gaussian_prior(jnp.asarray(w), 0.5, 2.0))
    assert got == pytest.approx(-((w - 0.5) ** 2).sum(axis=1) / 8.0, rel=1e-6)


def test_cluster_matrix_is_one_vmapped_call_equal_to_a_loop():
    task, demos = _tiny(5)
    w = jax.random.normal(jax.random.key(3), (3, task.features.num_features))
    got = cluster_log_likelihoods(task.mdp, task.features, demos, w)
    assert got.shape == (5, 3)
    assert np.asarray(got) == pytest.approx(_per_demo_matrix(task, demos, w), rel=1e-5)
    resp = cluster_responsibilities(jnp.log(jnp.array([0.2, 0.3, 0.5])), got)
    assert np.asarray(resp.sum(axis=1)) == pytest.approx(np.ones(5), rel=1e-6)
    # A single (D,) vector or stacked (K, 1, D) results are named, not a JAX shape error.
    for bad in (w[0], w[:, None, :], w[:, :-1]):
        with pytest.raises(InputError, match=r"weights must be \(K, D="):
            cluster_log_likelihoods(task.mdp, task.features, demos, bad)


def test_mixture_log_density_equals_brute_force_sum_over_assignments(x64):
    task, demos = _tiny(3)
    d = task.features.num_features
    weights = np.asarray(jax.random.normal(jax.random.key(4), (2, d)))
    mixing = np.array([0.35, 0.65])
    model = mixture_irl
    args = (task.mdp, task.features, demos, 2)
    kw = dict(concentration=1.5, prior_scale=2.0)
    joint, _ = log_density(model, args, kw, {"mixing": mixing, "weights": weights})
    prior = stats.dirichlet.logpdf(mixing, [1.5, 1.5]) + stats.norm.logpdf(weights, 0, 2).sum()
    per = _per_demo_matrix(task, demos, weights)
    assert float(joint) == pytest.approx(prior + _brute_force(np.log(mixing), per), rel=1e-9)


def test_dp_log_density_equals_brute_force_sum_over_assignments(x64):
    task, demos = _tiny(4, seed=1)
    d = task.features.num_features
    weights = np.asarray(jax.random.normal(jax.random.key(5), (3, d)))
    beta = np.array([0.6, 0.3])
    args = (task.mdp, task.features, demos)
    joint, _ = log_density(dp_mixture_irl, args, dict(alpha=0.7, truncation=3),
                           {"beta": beta, "weights": weights})
    prior = stats.beta.logpdf(beta, 1.0, 0.7).sum() + stats.norm.logpdf(weights).sum()
    log_mixing = np.log([0.6, 0.4 * 0.3, 0.4 * 0.7])
    per = _per_demo_matrix(task, demos, weights)
    assert float(joint) == pytest.approx(prior + _brute_force(log_mixing, per), rel=1e-9)


def test_gamma_prior_on_alpha_enters_the_density(x64):
    task, demos = _tiny(3)
    args = (task.mdp, task.features, demos)
    weights = np.zeros((3, 4))
    beta = np.array([0.6, 0.3])
    base = dict(truncation=3, alpha_prior=(2.0, 1.5))
    joint, trace = log_density(dp_mixture_irl, args, base,
                               {"alpha": 0.8, "beta": beta, "weights": weights})
    assert "alpha" in trace
    fixed, _ = log_density(dp_mixture_irl, args, dict(truncation=3, alpha=0.8),
                           {"beta": beta, "weights": weights})
    gamma = stats.gamma.logpdf(0.8, 2.0, scale=1 / 1.5)
    assert float(joint) == pytest.approx(float(fixed) + gamma, rel=1e-9)


def test_pointwise_log_likelihood_is_one_factor_per_demonstration():
    task, demos = _tiny(4)
    model = dp_mixture_irl
    args = (task.mdp, task.features, demos)
    samples = {"beta": jnp.full((2, 2), 0.5),
               "weights": jax.random.normal(jax.random.key(6), (2, 3, 4))}
    ll = numpyro.infer.log_likelihood(model, samples, *args, truncation=3)
    assert set(ll) == {"demonstrations"} and ll["demonstrations"].shape == (2, 4)
    log_mixing = np.log([0.5, 0.25, 0.25])
    per = _per_demo_matrix(task, demos, samples["weights"][1])
    assert np.asarray(ll["demonstrations"][1]) == pytest.approx(
        logsumexp(log_mixing + per, axis=1), rel=1e-5)


_TEMPERED = [
    (bayesian_irl, (), {}, {"weights": np.ones(4)},
     lambda p: stats.norm.logpdf(p["weights"]).sum()),
    (mixture_irl, (2,), {}, {"mixing": np.array([0.3, 0.7]), "weights": np.ones((2, 4))},
     lambda p: stats.dirichlet.logpdf(p["mixing"], [1.0, 1.0])
     + stats.norm.logpdf(p["weights"]).sum()),
    (dp_mixture_irl, (), {"truncation": 3, "alpha": 0.7},
     {"beta": np.array([0.6, 0.3]), "weights": np.ones((3, 4))},
     lambda p: stats.beta.logpdf(p["beta"], 1.0, 0.7).sum()
     + stats.norm.logpdf(p["weights"]).sum()),
]


@pytest.mark.parametrize("model, extra, kw, params, log_prior", _TEMPERED,
                         ids=["bayesian_irl", "mixture_irl", "dp_mixture_irl"])
def test_tempered_program_scales_only_the_likelihood(x64, model, extra, kw, params, log_prior):
    task, demos = _tiny(3)
    args = (task.mdp, task.features, demos, *extra)
    full, _ = log_density(model, args, kw, params)
    half, _ = log_density(model, args, {**kw, "likelihood_scale": 0.5}, params)
    prior = log_prior(params)
    assert float(full) != pytest.approx(float(half), rel=1e-6)
    assert float(half - prior) == pytest.approx(0.5 * float(full - prior), rel=1e-9)


@pytest.mark.parametrize("model, extra, kw, params, log_prior", _TEMPERED,
                         ids=["bayesian_irl", "mixture_irl", "dp_mixture_irl"])
def test_the_built_in_priors_non_centre_with_numpyro_reparam(x64, model, extra, kw, params,
                                                           log_prior):
    """`reparam(model, {"weights": LocScaleReparam(0)})` samples `weights = mean + scale * z`
    with `z ~ N(0, 1)`: the same density up to the Jacobian `scale^size(weights)`."""
    from numpyro.handlers import reparam, seed, trace
    from numpyro.infer.reparam import LocScaleReparam

    task, demos = _tiny(3)
    args = (task.mdp, task.features, demos, *extra)
    kw = {**kw, "prior_mean": 0.5, "prior_scale": 2.0}
    noncentred = reparam(model, config={"weights": LocScaleReparam(centered=0)})
    sites = trace(seed(noncentred, 0)).get_trace(*args, **kw)
    assert sites["weights_decentered"]["type"] == "sample"
    assert sites["weights"]["type"] == "deterministic"
    z = np.linspace(-1.0, 1.0, np.size(params["weights"])).reshape(np.shape(params["weights"]))
    rest = {name: value for name, value in params.items() if name != "weights"}
    centred, _ = log_density(model, args, kw, {**rest, "weights": 0.5 + 2.0 * z})
    moved, _ = log_density(noncentred, args, kw, {**rest, "weights_decentered": z})
    assert float(moved) == pytest.approx(float(centred) + z.size * np.log(2.0), rel=1e-9)


def test_one_program_serves_map_svi_and_nuts_with_arviz_loo():
    import arviz

    task, demos = _tiny(6)
    args = (task.mdp, task.features, demos)
    # (tests/test_svi.py runs AutoDelta and AutoNormal on dp_mixture_irl at full size)
    svi = SVI(mixture_irl, AutoNormal(mixture_irl), optax.adam(0.05), Trace_ELBO())
    run = svi.run(jax.random.key(0), 30, *args, 2, progress_bar=False)
    assert np.all(np.isfinite(np.asarray(run.losses)))
    mcmc = MCMC(NUTS(bayesian_irl), num_warmup=30, num_samples=40, progress_bar=False)
    mcmc.run(jax.random.key(1), *args)
    data = arviz.from_numpyro(mcmc, log_likelihood=True)
    assert data["log_likelihood"]["demonstrations"].shape[-1] == 6
    with warnings.catch_warnings():  # 40 draws: Pareto-k warnings are expected
        warnings.simplefilter("ignore")
        result = arviz.loo(data)
    assert np.isfinite(float(result.elpd))


def test_bad_static_arguments_raise_input_error():
    task, demos = _tiny(3)
    args = (task.mdp, task.features, demos)
    with pytest.raises(InputError, match="num_clusters must be an integer >= 1"):
        log_density(mixture_irl, args + (0,), {}, {})
    with pytest.raises(InputError, match="truncation must be an integer >= 1"):
        log_density(dp_mixture_irl, args, {"truncation": 0}, {})
    with pytest.raises(InputError, match="alpha must be a positive number"):
        log_density(dp_mixture_irl, args, {"alpha": 0.0}, {})
    with pytest.raises(InputError, match="alpha_prior"):
        log_density(dp_mixture_irl, args, {"alpha_prior": (1.0,)}, {})
    with pytest.raises(InputError, match="prior_scale"):
        log_density(bayesian_irl, args, {"prior_scale": -1.0}, {})
    bad = type(demos)(np.full_like(demos.states, 99), demos.actions, demos.lengths)
    with pytest.raises(InputError, match="state index 99"):
        check_problem(task.mdp, task.features, bad)


_DEFAULT_DIVIDER_SCRIPT = """
import arviz as az  # first, as in a notebook: ArviZ's lazy loader then loads numpyro
from numpyro.infer import MCMC, NUTS  # the first import of numpyro, after ArviZ's
import warnings
import jax
import numpy as np
from numpyro.handlers import scope
from bcirl.models import arviz_names, bayesian_irl
from bcirl.tasks import colour_gridworld

task = colour_gridworld(4, 4, regions={"red": (0, 3, 1, 4), "yellow": (1, 0, 3, 4)},
                        weights={"red": 1.0, "yellow": -0.5}, horizon=6)
morning = task.demonstrations(jax.random.key(0), 6)
evening = task.demonstrations(jax.random.key(1), 5)

def model(mdp, features, morning, evening):  # scope's default divider '/'
    scope(bayesian_irl, prefix="morning")(mdp, features, morning, prior_scale=3.0)
    with scope(prefix="evening"):
        bayesian_irl(mdp, features, evening, prior_scale=3.0)

runs = {}
for name, program in (("raw", model), ("renamed", arviz_names(model))):
    runs[name] = MCMC(NUTS(program), num_warmup=30, num_samples=30, num_chains=1,
                      progress_bar=False)
    runs[name].run(jax.random.key(2), task.mdp, task.features, morning, evening)
assert set(runs["raw"].get_samples()) == {"morning/weights", "evening/weights"}
try:
    az.from_numpyro(runs["raw"], log_likelihood=True)
    raise SystemExit("the '/' names were accepted")
except ValueError as err:
    assert "'/'" in str(err), err
tree = az.from_numpyro(runs["renamed"], log_likelihood=True)
assert set(tree["posterior"].data_vars) == {"morning.weights", "evening.weights"}
for part, n in (("morning", 6), ("evening", 5)):
    np.testing.assert_array_equal(runs["renamed"].get_samples()[f"{part}.weights"],
                                  runs["raw"].get_samples()[f"{part}/weights"])
    assert tree["log_likelihood"][f"{part}.demonstrations"].shape == (1, 30, n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loo = az.loo(tree, var_name=f"{part}.demonstrations")
    assert np.isfinite(float(loo.elpd)) and loo.n_data_points == n
print("ok")
"""


@pytest.mark.slow
def test_arviz_names_makes_a_model_under_default_scopes_storable_by_arviz():
    """Under `scope`'s default divider '/', `from_numpyro` refuses the samples (DataTree reads
    '/' as a path); `arviz_names(model)` samples the same draws under '.' names, which ArviZ
    stores and `loo` reads per part. Run in a fresh process that imports ArviZ before NumPyro
    (as a notebook does), where ArviZ's converter otherwise fails on a missing
    `numpyro.infer.initialization` attribute."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _DEFAULT_DIVIDER_SCRIPT], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]


@pytest.mark.parametrize("divider", ["", "a/b", 3])
def test_arviz_names_refuses_a_divider_that_is_not_a_name(divider):
    from bcirl.models import arviz_names

    with pytest.raises(InputError, match="divider"):
        arviz_names(lambda: None, divider=divider)


def test_built_in_programs_compose_under_numpyro_scope_with_arviz_loo():
    """Two `bayesian_irl`s in one user model, under `numpyro.handlers.scope` with a divider
    other than '/' (which ArviZ's DataTree reads as a group path): `from_numpyro` and
    `az.loo` of each part's pointwise log-likelihood work."""
    import arviz as az
    from numpyro.handlers import scope

    task = colour_gridworld(4, 4, regions={"red": (0, 3, 1, 4), "yellow": (1, 0, 3, 4)},
                            weights={"red": 1.0, "yellow": -0.5}, horizon=6)
    morning = task.demonstrations(jax.random.key(0), 6)
    evening = task.demonstrations(jax.random.key(1), 5)

    def model(mdp, features, morning, evening):
        scope(bayesian_irl, prefix="morning", divider=".")(mdp, features, morning,
                                                           prior_scale=3.0)
        scope(bayesian_irl, prefix="evening", divider=".")(mdp, features, evening,
                                                           prior_scale=3.0)

    mcmc = MCMC(NUTS(model), num_warmup=30, num_samples=30, num_chains=1, progress_bar=False)
    mcmc.run(jax.random.key(2), task.mdp, task.features, morning, evening)
    tree = az.from_numpyro(mcmc, log_likelihood=True)
    assert set(tree["posterior"].data_vars) == {"morning.weights", "evening.weights"}
    for part, n in (("morning", 6), ("evening", 5)):
        pointwise = tree["log_likelihood"][f"{part}.demonstrations"]
        assert pointwise.shape == (1, 30, n)
        with warnings.catch_warnings():  # Pareto k warnings: 30 draws
            warnings.simplefilter("ignore")
            loo = az.loo(tree, var_name=f"{part}.demonstrations")
        assert np.isfinite(float(loo.elpd)) and loo.n_data_points == n
