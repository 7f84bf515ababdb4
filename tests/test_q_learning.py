"""Tests for inference/q_learning.py: updates against a NumPy replay, CRM against plain
Q-learning on the Office world (the published qualitative result), and bad input."""

import jax
import numpy as np
import pytest

from bcirl import InputError
from bcirl.inference import q_learning as ql
from bcirl.inference.learning_curves import steps_to_fraction
from bcirl.tasks import ltl_rm
from bcirl.tasks import office_world as O

EVALUATE = ltl_rm.GreedyReturn(0.9, 200)


@pytest.fixture(scope="module")
def coffee():
    return O.office_task("coffee")


def replay(task, infos, config):
    """Q-values after the recorded experience, by plain NumPy loops over the automaton."""
    dfa, labels, s = task.dfa, task.labels, 108
    q = np.full((dfa.num_states * s, 4), config.q_init)
    lr, gamma = config.learning_rate, config.discount
    for t in range(len(infos.obs)):
        obs, a, entered = int(infos.obs[t]), int(infos.action[t]), int(infos.entered[t])
        if not config.counterfactual:
            terminal = bool(infos.done[t]) and not bool(infos.timeout[t])
            target = float(infos.reward[t]) + (0.0 if terminal else gamma * q[entered].max())
            q[obs, a] += lr * (target - q[obs, a])
            continue
        cell, cell_next = obs % s, entered % s
        updates = []
        for k in range(dfa.num_states):
            if dfa.accepting[k] or k == dfa.sink:
                continue
            k_next = dfa.step(k, int(labels[cell_next]))
            done = dfa.accepting[k_next] or k_next == dfa.sink
            reward = float(dfa.accepting[k_next])
            target = reward + (0.0 if done else gamma * q[k_next * s + cell_next].max())
            updates.append((k * s + cell, lr * (target - q[k * s + cell, a])))
        for row, change in updates:
            q[row, a] += change
    return q


@pytest.mark.parametrize("counterfactual", [False, True])
def test_updates_match_a_numpy_replay(coffee, counterfactual):
    config = ql.QLearningConfig(num_seeds=1, num_steps=400, eval_every=400, learning_rate=0.5,
                                epsilon=0.3, counterfactual=counterfactual)
    kernels = ql.build_kernels(config, coffee.env, ltl_rm.counterfactual)

    @jax.jit
    def run(key):
        state = kernels.init(key, coffee.params)
        return jax.lax.scan(lambda s, k: kernels.step(k, s, coffee.params), state,
                            jax.random.split(key, 400))

    state, infos = run(jax.random.key(5))
    infos = jax.tree.map(np.asarray, infos)
    assert infos.done.any()  # some episodes ended (plants or deliveries)
    np.testing.assert_allclose(np.asarray(state.q), replay(coffee, infos, config), atol=1e-5)
    # CRM: every machine state but the accepting one and the sink
    expected_updates = coffee.dfa.num_states - 2 if counterfactual else 1
    assert (infos.updates == expected_updates).all()


def test_crm_learns_faster_than_cross_product_q_learning(coffee):
    """Toro Icarte et al.: on the Office world CRM reaches the optimal policy within the
    budget where plain Q-learning does not. Same key, same budget, 3 runs."""
    out = {}
    for counterfactual in (False, True):
        config = ql.QLearningConfig(num_seeds=3, num_steps=100_000, eval_every=5_000,
                                    counterfactual=counterfactual)
        result = ql.train(jax.random.key(11), coffee.params, config=config, env=coffee.env,
                          evaluate=EVALUATE, counterfactual=ltl_rm.counterfactual)
        out[counterfactual] = steps_to_fraction(result.eval_steps, result.eval_return,
                                                coffee.optimal_return)
    assert np.isfinite(out[True]).all(), out
    assert (out[True] < out[False]).all(), out


def test_bad_configurations_are_input_errors(coffee):
    with pytest.raises(InputError, match="learning_rate"):
        ql.QLearningConfig(learning_rate=0.0)
    with pytest.raises(InputError, match="eval_every"):
        ql.QLearningConfig(num_steps=10, eval_every=100)
    with pytest.raises(InputError, match="counterfactual"):
        ql.build_kernels(ql.QLearningConfig(counterfactual=True), coffee.env, None)
    # NaN and non-integers used to pass (`lr <= 0`-style checks) and train in silence.
    for bad, name in ((dict(q_init=float("nan")), "q_init"), (dict(num_steps=1500.5), "num_steps"),
                      (dict(num_seeds=1.5), "num_seeds"), (dict(eval_every="5"), "eval_every"),
                      (dict(learning_rate="0.1"), "learning_rate"),
                      (dict(epsilon=float("nan")), "epsilon"),
                      (dict(counterfactual="no"), "counterfactual")):
        with pytest.raises(InputError, match=name):
            ql.QLearningConfig(**bad)


def test_a_second_task_of_the_same_shapes_compiles_nothing(coffee):
    from bcirl.profiling import CompileCounter

    config = ql.QLearningConfig(num_seeds=2, num_steps=2_000, eval_every=1_000,
                                counterfactual=True)
    mail = O.office_task("mail")  # 4 automaton states like coffee: the same shapes
    first = ql.train(jax.random.key(0), coffee.params, config=config, env=coffee.env,
                     evaluate=EVALUATE, counterfactual=ltl_rm.counterfactual)
    jax.block_until_ready(first)
    with CompileCounter() as counter:
        second = ql.train(jax.random.key(1), mail.params, config=config, env=mail.env,
                          evaluate=EVALUATE, counterfactual=ltl_rm.counterfactual)
        jax.block_until_ready(second)
    assert counter.compiles == 0
    assert second.eval_return.shape == (2, 2)


def test_run_learner_refuses_evaluation_periods_the_actor_critic_cannot_honour(coffee):
    from bcirl.rm_comparison import run_learner

    for every in (0, 100, 2000, 2.5):  # 2000 was the default, not a multiple of 128 steps
        with pytest.raises(InputError, match="eval_every must be a positive multiple of 128"):
            run_learner("ac", coffee, jax.random.key(0), budget=4096, seeds=1,
                        eval_every=every)
    with pytest.raises(InputError, match="budget"):
        run_learner("ac_init", coffee, jax.random.key(0), budget=100, seeds=1)
