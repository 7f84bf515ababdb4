"""Tests for inference/actor_critic_eval.py: greedy scores equal to an exact evaluation of the
returned actor. The configuration is bench_office's quick one, so the smoke test in the same
group reuses the compiled program (a comparison with make_train's metrics would compile a
second program, about 12 s; the kernels themselves are tested against make_train in
tests/test_actor_critic.py)."""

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
