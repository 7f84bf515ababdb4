"""Tests for inference/actor_critic_eval.py: greedy scores equal to an exact evaluation of the
returned actor, and the same training as make_train. The first test's configuration is
bench_office's quick one, so the smoke test in the same group reuses the compiled program;
the comparison with make_train has a small configuration of its own (two programs, about
10-20 s)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcirl import InputError
from bcirl.inference import actor_critic as ac
from bcirl.inference.actor_critic_eval import train_evaluated
from bcirl.rm_comparison import AC_CONFIG, EVAL_HORIZON
from bcirl.tasks import ltl_rm
from bcirl.tasks import office_world as O

pytestmark = pytest.mark.xdist_group("office_ac")


def test_scores_the_greedy_actor_exactly():
    task = O.office_task("coffee")
    config = ac.ActorCriticConfig(num_seeds=4, num_updates=128, discount=0.9, **AC_CONFIG)
    evaluate = ltl_rm.GreedyReturn(0.9, EVAL_HORIZON)
    key = jax.random.key(4)
    out = train_evaluated(key, task.params, task.prior, config=config, env=task.env,
                          evaluate=evaluate, eval_every=8)
    assert out.eval_steps[0] == 1024 and out.eval_return.shape == (4, 16)
    actions = jnp.argmax(out.agent.actor, axis=-1)  # tabular: the logits are the table
    scores = jax.jit(jax.vmap(evaluate, in_axes=(None, 0)))(task.params, actions)
    np.testing.assert_allclose(np.asarray(out.eval_return[:, -1]), np.asarray(scores),
                               atol=1e-6)
    # the training metrics are the updates' (4 runs x 128 updates x 128 steps)
    assert out.metrics.env_steps.shape == (4, 128)
    assert int(out.metrics.env_steps[0, -1]) == 128 * 128 == int(out.eval_steps[-1])
    for every in (129, 3, 8.0, 0):  # out of range, not a divisor of 128 (dropped updates), float
        with pytest.raises(InputError, match="eval_every"):
            train_evaluated(key, task.params, task.prior, config=config, env=task.env,
                            evaluate=evaluate, eval_every=every)
    with pytest.raises(InputError, match="prior"):
        train_evaluated(key, task.params, task.prior[:5], config=config, env=task.env,
                        evaluate=evaluate, eval_every=8)


def test_trains_exactly_as_make_train():
    """Same key and configuration: the same updates as `make_train` (the evaluations only
    read the actor), so the same final parameters and training metrics."""
    task = O.office_task("coffee")
    config = ac.ActorCriticConfig(num_seeds=2, num_updates=12, discount=0.9, **AC_CONFIG)
    key = jax.random.key(11)
    reference = ac.make_train(config, task.env, task.params)(key, value_prior=task.prior)
    out = train_evaluated(key, task.params, task.prior, config=config, env=task.env,
                          evaluate=ltl_rm.GreedyReturn(0.9, EVAL_HORIZON), eval_every=4)
    for got, want in ((out.agent, reference.agent), (out.metrics, reference.metrics)):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            assert a.shape == b.shape
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert out.metrics.env_steps.shape == (2, 12)
    # not trivially equal: training moved the actor away from its start
    assert float(jnp.abs(out.agent.actor).max()) > 0
