"""Actor-critic: a trivial task, GAE against NumPy, the prior's effects on the thesis task."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl import experiments
from bcirl.inference import actor_critic as ac
from bcirl.models import InputError
from bcirl.tasks import ltl_experiment
from bcirl.tasks import ltl_gridworld as G

LENGTH, LIMIT = 6, 20


class CorridorState(NamedTuple):
    pos: jax.Array
    time: jax.Array


class CorridorInfo(NamedTuple):
    success: jax.Array


def corridor_reset(key, params):
    return jnp.int32(0), CorridorState(jnp.int32(0), jnp.int32(0))


def corridor_step(key, state, action, params):
    """Move left (0) or right (1); +1 on reaching the right end; auto-reset."""
    pos = jnp.clip(state.pos + 2 * action - 1, 0, LENGTH - 1)
    success = pos == LENGTH - 1
    done = success | (state.time + 1 >= LIMIT)
    new = CorridorState(jnp.where(done, 0, pos), jnp.where(done, 0, state.time + 1))
    return new.pos, new, success.astype(jnp.float32), done, CorridorInfo(success)


CORRIDOR = ac.Environment(corridor_reset, corridor_step, LENGTH, 2, jnp.eye(LENGTH))


def _config(**kwargs):
    base = dict(num_seeds=4, num_envs=16, num_steps=8, num_updates=150, discount=0.9)
    return ac.ActorCriticConfig(**(base | kwargs))


@pytest.mark.parametrize("network,lr", [("tabular", 0.05), ("mlp", 0.01)])
def test_learns_the_corridor(network, lr):
    config = _config(network=network, actor_lr=lr, critic_lr=lr)
    result = ac.make_train(config, CORRIDOR, None)(jax.random.key(0))
    assert result.metrics.success_rate.shape == (4, 150)
    assert (ac.rolling_success_rate(result.metrics, 10)[:, -1] > 0.95).all()
    np.testing.assert_array_equal(result.metrics.env_steps[:, -1], 150 * 16 * 8)
    for seed in range(4):
        agent = jax.tree.map(lambda x, i=seed: x[i], result.agent)
        greedy = np.asarray(ac.greedy_policy(config, CORRIDOR, agent))
        np.testing.assert_array_equal(greedy[: LENGTH - 1, 1], 1)  # always right
    first = np.asarray(result.metrics.mean_return[:, :5]).mean()
    assert np.asarray(result.metrics.mean_return[:, -10:]).mean() > first


def test_gae_matches_numpy_reference():
    rng = np.random.default_rng(0)
    T, N, gamma, lam = 7, 3, 0.9, 0.8
    t = ac.Transition(obs=np.zeros((T, N), int), action=np.zeros((T, N), int),
                      reward=rng.normal(size=(T, N)).astype(np.float32),
                      done=rng.random((T, N)) < 0.3,
                      value=rng.normal(size=(T, N)).astype(np.float32),
                      success=np.zeros((T, N), bool), finished_return=np.zeros((T, N)))
    last = rng.normal(size=N).astype(np.float32)
    adv, target = ac._gae(jax.tree.map(jnp.asarray, t), jnp.asarray(last), gamma, lam)
    expected = np.zeros((T, N))
    for n in range(N):
        gae, next_value = 0.0, last[n]
        for k in reversed(range(T)):
            live = 1.0 - t.done[k, n]
            delta = t.reward[k, n] + gamma * live * next_value - t.value[k, n]
            gae = delta + gamma * lam * live * gae
            expected[k, n], next_value = gae, t.value[k, n]
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(target, expected + t.value, rtol=1e-5, atol=1e-5)


def test_kernels_compose_like_make_train():
    config = _config(num_seeds=1, num_updates=5)
    prior = jnp.linspace(0.0, 1.0, LENGTH)
    kernels = ac.build_kernels(config, CORRIDOR, None)
    key = jax.random.split(jax.random.key(3), 1)[0]
    k_init, k_train = jax.random.split(key)
    state = kernels.init(k_init, prior)
    np.testing.assert_allclose(kernels.value(state.agent, jnp.arange(LENGTH), prior), prior)
    update = jax.jit(kernels.update)
    rates = []
    for k in jax.random.split(k_train, 5):
        state, metrics = update(k, state, prior)
        rates.append(float(metrics.mean_return))
    result = ac.make_train(config, CORRIDOR, None, prior)(jax.random.key(3))
    np.testing.assert_allclose(result.metrics.mean_return[0], rates, rtol=1e-5)
    np.testing.assert_allclose(result.agent.actor[0], state.agent.actor, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("network", ["tabular", "mlp"])
def test_critic_starts_at_the_prior(network):
    prior = jnp.asarray(np.random.default_rng(0).normal(size=LENGTH), jnp.float32)
    for mode, expected in (("init", prior), ("shaping", jnp.zeros(LENGTH))):
        kernels = ac.build_kernels(_config(network=network, prior=mode), CORRIDOR, None)
        state = kernels.init(jax.random.key(0), prior)
        np.testing.assert_allclose(kernels.value(state.agent, jnp.arange(LENGTH), prior),
                                   expected, atol=1e-6)
        probs = jax.nn.softmax(kernels.logits(state.agent, jnp.arange(LENGTH)))
        np.testing.assert_allclose(probs, 0.5)  # the actor starts uniform


def test_tabular_init_and_shaping_are_the_same_learner():
    """Critics are shaping functions: a tabular critic started at V0 sees exactly the TD errors
    of a zero critic on the V0-shaped reward, so both variants learn the same policy."""
    prior = np.random.default_rng(1).uniform(-1, 1, LENGTH)
    out = {mode: ac.make_train(_config(prior=mode, num_updates=40), CORRIDOR, None)(
        jax.random.key(0), prior) for mode in ("init", "shaping")}
    np.testing.assert_allclose(out["init"].agent.actor, out["shaping"].agent.actor, atol=2e-4)
    np.testing.assert_array_equal(out["init"].metrics.successes, out["shaping"].metrics.successes)


def test_bad_config_and_prior_raise_input_error():
    for bad in (dict(num_envs=0), dict(discount=1.0), dict(gae_lambda=2.0), dict(actor_lr=0.0),
                dict(network="cnn"), dict(prior="both"), dict(actor_lr=float("nan")),
                dict(critic_lr=float("inf")), dict(entropy_coef=float("nan")),
                dict(num_updates=2.5), dict(num_envs=True), dict(hidden="x")):
        with pytest.raises(InputError):
            _config(**bad)
    with pytest.raises(InputError, match="value_prior"):
        ac.make_train(_config(), CORRIDOR, None, np.zeros(LENGTH + 1))
    train = ac.make_train(_config(), CORRIDOR, None)
    with pytest.raises(InputError, match="finite"):
        train(jax.random.key(0), np.full(LENGTH, np.nan))
    with pytest.raises(InputError, match="features"):
        ac.build_kernels(_config(network="mlp"), CORRIDOR._replace(features=None), None)


def test_steps_to_success_and_rolling_rate():
    zeros = np.zeros((2, 5))
    metrics = ac.UpdateMetrics(
        env_steps=np.tile(np.arange(1, 6) * 100, (2, 1)),
        episodes=np.array([[0, 2, 2, 2, 2], [1, 1, 1, 1, 1]]),
        successes=np.array([[0, 1, 2, 2, 2], [0, 0, 0, 0, 0]]),
        return_sum=zeros, success_rate=zeros, mean_return=zeros, actor_loss=zeros,
        critic_loss=zeros, entropy=zeros)
    rate = ac.rolling_success_rate(metrics, 2)
    np.testing.assert_allclose(rate[0], [0, 0.5, 0.75, 1.0, 1.0])
    steps = ac.steps_to_success(metrics, 0.9, 2)
    assert steps[0] == 400 and steps[1] == np.inf


@pytest.fixture(scope="module")
def thesis():
    return ltl_experiment.build_experiment()


@pytest.mark.slow
def test_prior_cuts_median_steps_to_90_percent_by_three(thesis):
    """The thesis experiment, 16 seeds: median env steps to 90% success with the heuristic
    prior at most a third of the median without it (seeds that never get there count as
    infinitely slow)."""
    config = ac.ActorCriticConfig(num_seeds=16, num_updates=1200, discount=thesis.discount)
    summary = experiments.summarise(experiments.compare(jax.random.key(0), thesis, config))
    steps = {k: np.array([np.inf if s is None else s for s in v["steps_to_threshold"]])
             for k, v in summary.items()}
    with_prior, without = np.median(steps["prior"]), np.median(steps["no_prior"])
    print(f"median steps to 90%: prior {with_prior:.0f}, no prior {without:.0f}")
    assert np.isfinite(steps["prior"]).all()
    assert np.isfinite(without)  # the plain learner gets there too, just later
    assert 3 * with_prior <= without


@pytest.mark.slow
def test_wrong_priors_still_converge_to_the_optimum(thesis):
    """V0 of another specification (goals in reverse order) and random values: the prior only
    shapes; the greedy policy still satisfies the specification, optimally on most seeds."""
    reversed_spec = ltl_experiment.build_experiment("F(r3 & F(r2 & F r1)) & G !o")
    wrong = {"reversed": reversed_spec.prior,
             "random": np.random.default_rng(0).uniform(-5, 10, thesis.prior.shape)}
    config = ac.ActorCriticConfig(num_seeds=8, num_updates=2000, discount=thesis.discount)
    results = experiments.compare(jax.random.key(1), thesis, config, wrong)
    v_star = np.asarray(G.optimal_values(thesis.params, thesis.discount)).reshape(-1)
    start = int(thesis.dfa.delta[0, thesis.labels[thesis.layout.start_index]]) * 64 + \
        thesis.layout.start_index
    for name, result in results.items():
        ratios = []
        for seed in range(config.num_seeds):
            agent = jax.tree.map(lambda x, i=seed: x[i], result.agent)
            greedy = ac.greedy_policy(config, thesis.env, agent)
            assert float(G.success_probability(thesis.params, greedy)) > 0.999, name
            v = np.asarray(G.policy_values(thesis.params, greedy, thesis.discount)).reshape(-1)
            ratios.append(v[start] / v_star[start])
        ratios = np.array(ratios)
        print(name, ratios.round(3))
        assert ratios.min() > 0.9 and np.median(ratios) > 0.999, name
        assert (ac.rolling_success_rate(result.metrics, 8)[:, -1] > 0.9).all(), name
