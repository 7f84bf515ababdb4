"""Tests for inference/actor_critic_eval.py: the same updates as make_train, and greedy scores
equal to an exact evaluation of the actor. The configuration is bench_office's quick one, so
the smoke test in the same group reuses the compiled program."""

import dataclasses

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


def test_matches_make_train_and_scores_the_greedy_actor():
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
    short = dataclasses.replace(config, num_updates=16)  # a small reference program
    reference = ac.make_train(short, task.env, task.params)(key, task.prior)
    for name in ("env_steps", "episodes", "successes", "critic_loss"):
        np.testing.assert_allclose(np.asarray(getattr(out.metrics, name))[:, :16],
                                   np.asarray(getattr(reference.metrics, name)), rtol=1e-5)
    with pytest.raises(InputError, match="eval_every"):
        train_evaluated(key, task.params, task.prior, config=config, env=task.env,
                        evaluate=evaluate, eval_every=129)
    with pytest.raises(InputError, match="prior"):
        train_evaluated(key, task.params, task.prior[:5], config=config, env=task.env,
                        evaluate=evaluate, eval_every=8)
