"""Tests of `bcirl.models.mdp`: construction, validation (each path its named error), pytrees."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcirl
from bcirl.models import Demonstrations, Features, InputError, TabularMDP


def chain(num_states=3, num_actions=2):
    """A valid deterministic chain: action a moves a steps right (clipped)."""
    s = np.arange(num_states)[:, None, None]
    a = np.arange(num_actions)[None, :, None]
    next_states = np.minimum(s + a, num_states - 1)
    next_probs = np.ones((num_states, num_actions, 1))
    initial = np.full(num_states, 1.0 / num_states)
    terminal = np.zeros(num_states, bool)
    return next_states, next_probs, initial, terminal


def index(idx) -> str:
    """Regex for a printed index tuple such as `(1, 0, 0)`."""
    return re.escape(str(tuple(idx)))


def test_input_error_is_a_value_error_and_exported():
    assert issubclass(InputError, ValueError)
    assert bcirl.InputError is InputError


# ---------------------------------------------------------------------------------------------
# TabularMDP
# ---------------------------------------------------------------------------------------------


def test_valid_mdp_is_stored_as_jax_arrays():
    mdp = TabularMDP(*chain(), horizon=4)
    assert mdp.next_states.dtype == jnp.int32
    assert mdp.terminal.dtype == jnp.bool_
    assert (mdp.num_states, mdp.num_actions, mdp.num_successors) == (3, 2, 1)
    assert mdp.horizon == 4 and mdp.discount is None
    assert isinstance(TabularMDP(*chain(), horizon=4.0).horizon, int)


def test_next_state_out_of_range_names_array_and_index():
    ns, npr, init, term = chain()
    ns[1, 0, 0] = 7
    with pytest.raises(InputError, match=r"next_states.*index 7.*" + index((1, 0, 0))):
        TabularMDP(ns, npr, init, term, horizon=3)
    ns[1, 0, 0] = -1
    with pytest.raises(InputError, match=r"next_states.*" + index((1, 0, 0))):
        TabularMDP(ns, npr, init, term, horizon=3)


def test_non_integer_next_states():
    ns, npr, init, term = chain()
    with pytest.raises(InputError, match="next_states must hold integers"):
        TabularMDP(ns + 0.5, npr, init, term, horizon=3)
    # Integral floats are accepted.
    assert TabularMDP(ns.astype(float), npr, init, term, horizon=3).next_states.dtype == jnp.int32


def test_probabilities_not_summing_to_one_name_the_row():
    ns, npr, init, term = chain()
    npr[2, 1, 0] = 0.5
    with pytest.raises(InputError, match=r"next_probs must sum to 1.*0\.5.*" + index((2, 1))):
        TabularMDP(ns, npr, init, term, horizon=3)


def test_negative_probability():
    ns = np.zeros((2, 1, 2), int)
    npr = np.array([[[1.5, -0.5]], [[0.5, 0.5]]])
    with pytest.raises(InputError, match=r"next_probs has a negative probability.*"
                       + index((0, 0, 1))):
        TabularMDP(ns, npr, np.array([1.0, 0.0]), np.zeros(2, bool), horizon=2)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_probability(bad):
    ns, npr, init, term = chain()
    npr[0, 1, 0] = bad
    with pytest.raises(InputError, match=r"next_probs has a non-finite value.*" + index((0, 1, 0))):
        TabularMDP(ns, npr, init, term, horizon=3)


def test_initial_distribution_checks():
    ns, npr, init, term = chain()
    with pytest.raises(InputError, match=r"initial must have shape \(3,\)"):
        TabularMDP(ns, npr, init[:2], term, horizon=3)
    with pytest.raises(InputError, match="initial must sum to 1"):
        TabularMDP(ns, npr, init * 2, term, horizon=3)
    bad = init.copy()
    bad[1] = np.nan
    with pytest.raises(InputError, match=r"initial has a non-finite value.*" + index((1,))):
        TabularMDP(ns, npr, bad, term, horizon=3)
    with pytest.raises(InputError, match=r"initial has a negative probability.*" + index((2,))):
        TabularMDP(ns, npr, np.array([0.6, 0.6, -0.2]), term, horizon=3)


def test_shape_checks():
    ns, npr, init, term = chain()
    with pytest.raises(InputError, match=r"next_states must have shape \(S, A, K\)"):
        TabularMDP(ns[..., 0], npr, init, term, horizon=3)
    with pytest.raises(InputError, match=r"next_probs must have shape \(S, A, K\)"):
        TabularMDP(ns, npr[..., 0], init, term, horizon=3)
    with pytest.raises(InputError, match="must have the same shape"):
        TabularMDP(ns, np.concatenate([npr, 0 * npr], -1), init, term, horizon=3)
    with pytest.raises(InputError, match="at least one state and one action"):
        TabularMDP(ns[:, :0], npr[:, :0], init, term, horizon=3)
    with pytest.raises(InputError, match=r"terminal must have shape \(3,\)"):
        TabularMDP(ns, npr, init, term[:1], horizon=3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(), "exactly one of horizon"),
        (dict(horizon=3, discount=0.9), "exactly one of horizon"),
        (dict(horizon=0), "horizon must be a positive integer"),
        (dict(horizon=2.5), "horizon must be a positive integer"),
        (dict(discount=1.0), r"discount must lie in \(0, 1\)"),
        (dict(discount=0.0), r"discount must lie in \(0, 1\)"),
    ],
)
def test_horizon_and_discount_checks(kwargs, message):
    with pytest.raises(InputError, match=message):
        TabularMDP(*chain(), **kwargs)


def test_from_dense_round_trip_and_sparsity():
    rng = np.random.default_rng(0)
    dense = rng.random((5, 2, 5)) * (rng.random((5, 2, 5)) < 0.4)
    dense[..., 3] += 0.1
    dense /= dense.sum(-1, keepdims=True)
    mdp = TabularMDP.from_dense(dense, discount=0.9)
    assert mdp.num_successors == int((dense > 0).sum(-1).max())
    np.testing.assert_allclose(mdp.to_dense(), dense, rtol=1e-6)
    np.testing.assert_allclose(mdp.initial, np.full(5, 0.2))
    assert not np.asarray(mdp.terminal).any()


def test_from_dense_checks():
    with pytest.raises(InputError, match=r"transitions must have shape \(S, A, S\)"):
        TabularMDP.from_dense(np.ones((3, 2, 4)) / 4, horizon=2)
    dense = np.ones((3, 2, 3)) / 3
    dense[1, 1] = [0.5, 0.5, 0.5]
    with pytest.raises(InputError, match=r"transitions must sum to 1.*" + index((1, 1))):
        TabularMDP.from_dense(dense, horizon=2)


def test_replace_validates_again():
    mdp = TabularMDP(*chain(), horizon=3)
    assert mdp.replace(horizon=5).horizon == 5
    with pytest.raises(InputError, match="horizon must be a positive integer"):
        mdp.replace(horizon=-1)


def test_mdp_is_a_pytree_through_jit_and_vmap():
    mdp = TabularMDP(*chain(), horizon=3)
    leaves, treedef = jax.tree_util.tree_flatten(mdp)
    assert len(leaves) == 4
    rebuilt = jax.tree_util.tree_unflatten(treedef, leaves)
    assert rebuilt.horizon == 3
    total = jax.jit(lambda m: m.next_probs.sum() + m.horizon)(mdp)
    assert float(total) == 6.0 + 3
    # Batched MDPs under vmap: unflattening with tracers skips validation.
    batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), mdp)
    out = jax.vmap(lambda m: m.initial.sum())(batched)
    np.testing.assert_allclose(out, [1.0, 1.0], rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# Features
# ---------------------------------------------------------------------------------------------


def test_features_from_state_broadcast_and_reward():
    values = np.arange(6.0).reshape(3, 2)
    features = Features.from_state(values, num_actions=4, names=["a", "b"])
    assert features.values.shape == (3, 4, 2)
    assert features.names == ("a", "b") and features.num_features == 2
    np.testing.assert_array_equal(features.values[:, 3], values)
    np.testing.assert_allclose(features.reward(jnp.array([1.0, -1.0])),
                               np.broadcast_to((values @ [1.0, -1.0])[:, None], (3, 4)))
    assert Features(np.zeros((3, 4, 2))).names == ("f0", "f1")


def test_feature_checks():
    with pytest.raises(InputError, match=r"features must have shape \(S, A, D\)"):
        Features(np.zeros((3, 2)))
    with pytest.raises(InputError, match=r"state features must have shape \(S, D\)"):
        Features.from_state(np.zeros((3, 2, 1)), 2)
    bad = np.zeros((3, 2, 2))
    bad[2, 1, 0] = np.nan
    with pytest.raises(InputError, match=r"features has a non-finite value.*" + index((2, 1, 0))):
        Features(bad)
    with pytest.raises(InputError, match="3 feature names given for 2 features"):
        Features(np.zeros((3, 2, 2)), ("a", "b", "c"))


def test_features_mdp_mismatch():
    mdp = TabularMDP(*chain(3, 2), horizon=3)
    Features(np.zeros((3, 2, 1))).check_mdp(mdp)
    with pytest.raises(InputError, match=r"features have shape \(4, 2, 1\).*3 states and 2 "
                       r"actions"):
        Features(np.zeros((4, 2, 1))).check_mdp(mdp)
    with pytest.raises(InputError, match=r"features have shape \(3, 5, 1\)"):
        Features(np.zeros((3, 5, 1))).check_mdp(mdp)


# ---------------------------------------------------------------------------------------------
# Demonstrations
# ---------------------------------------------------------------------------------------------


def demos_arrays():
    states = np.array([[0, 1, 2], [2, 2, 0]])
    actions = np.array([[1, 1, 0], [0, 1, 1]])
    lengths = np.array([3, 2])
    return states, actions, lengths


def test_demonstrations_mask_and_padding_clamp():
    states, actions, lengths = demos_arrays()
    states[1, 2], actions[1, 2] = -5, 99  # padding: never validated, clamped to 0
    demos = Demonstrations(states, actions, lengths)
    np.testing.assert_array_equal(demos.mask, [[True, True, True], [True, True, False]])
    assert int(demos.states[1, 2]) == 0 and int(demos.actions[1, 2]) == 0
    assert (demos.num_demos, demos.max_length) == (2, 3)
    assert demos.states.dtype == jnp.int32


def test_from_lists():
    demos = Demonstrations.from_lists([[(0, 1), (1, 1), (2, 0)], [(2, 0)]])
    np.testing.assert_array_equal(demos.lengths, [3, 1])
    np.testing.assert_array_equal(demos.states[0], [0, 1, 2])
    np.testing.assert_array_equal(demos.actions[:, 0], [1, 0])


def test_take():
    demos = Demonstrations(*demos_arrays())
    sub = demos.take(np.array([1]))
    np.testing.assert_array_equal(sub.lengths, [2])
    np.testing.assert_array_equal(sub.states, demos.states[1:])


def test_concatenate_pads_to_the_longest_and_keeps_the_order():
    short = Demonstrations.from_lists([[(3, 1)]])
    long = Demonstrations(*demos_arrays())
    both = Demonstrations.concatenate([short, long])
    assert both.num_demos == 1 + long.num_demos
    assert both.max_length == long.max_length
    np.testing.assert_array_equal(both.lengths, np.concatenate([[1], long.lengths]))
    np.testing.assert_array_equal(both.states[1:], long.states)
    assert int(both.states[0, 0]) == 3 and int(both.actions[0, 0]) == 1
    with pytest.raises(InputError, match="at least one"):
        Demonstrations.concatenate([])
    with pytest.raises(InputError, match=r"parts\[1\] must be a Demonstrations"):
        Demonstrations.concatenate([short, "demos"])


def test_empty_set():
    with pytest.raises(InputError, match=r"empty \(N = 0\)"):
        Demonstrations(np.zeros((0, 3), int), np.zeros((0, 3), int), np.zeros(0, int))
    with pytest.raises(InputError, match=r"empty \(N = 0\)"):
        Demonstrations.from_lists([])
    with pytest.raises(InputError, match="demonstration 1 is empty"):
        Demonstrations.from_lists([[(0, 0)], []])
    with pytest.raises(InputError, match=r"demonstration 0 must be a list of \(state, action\)"):
        Demonstrations.from_lists([[(0, 0, 0)]])


def test_length_beyond_padding_or_zero():
    states, actions, lengths = demos_arrays()
    with pytest.raises(InputError, match=r"lengths\[1\] = 4 must lie in \[1, T=3\]"):
        Demonstrations(states, actions, np.array([3, 4]))
    with pytest.raises(InputError, match=r"lengths\[0\] = 0 must lie in \[1, T=3\]"):
        Demonstrations(states, actions, np.array([0, 2]))


def test_demonstration_shape_checks():
    states, actions, lengths = demos_arrays()
    with pytest.raises(InputError, match=r"states must have shape \(N, T\)"):
        Demonstrations(states[0], actions[0], lengths)
    with pytest.raises(InputError, match=r"actions \(2, 2\) must have the shape of states"):
        Demonstrations(states, actions[:, :2], lengths)
    with pytest.raises(InputError, match=r"lengths must have shape \(2,\)"):
        Demonstrations(states, actions, lengths[:1])


def test_demonstration_value_checks():
    states, actions, lengths = demos_arrays()
    bad = states.astype(float)
    bad[1, 0] = np.nan
    with pytest.raises(InputError, match=r"states has a non-finite value.*" + index((1, 0))):
        Demonstrations(bad, actions, lengths)
    with pytest.raises(InputError, match="actions must hold integers"):
        Demonstrations(states, actions + 0.5, lengths)
    negative = actions.copy()
    negative[0, 2] = -1
    with pytest.raises(InputError, match=r"actions has negative index -1 at " + index((0, 2))):
        Demonstrations(states, negative, lengths)


def test_demonstrations_inconsistent_with_mdp():
    mdp = TabularMDP(*chain(3, 2), horizon=3)
    states, actions, lengths = demos_arrays()
    Demonstrations(states, actions, lengths).check_mdp(mdp)
    bad = states.copy()
    bad[1, 1] = 3
    with pytest.raises(InputError, match=r"demonstration states has state index 3 at "
                       + index((1, 1)) + r", but the MDP has only 3 states"):
        Demonstrations(bad, actions, lengths).check_mdp(mdp)
    bad = actions.copy()
    bad[0, 2] = 2
    with pytest.raises(InputError, match=r"actions has action index 2 at " + index((0, 2))):
        Demonstrations(states, bad, lengths).check_mdp(mdp)
    # Out-of-range values in padding do not count.
    bad = states.copy()
    bad[1, 2] = 10
    Demonstrations(bad, actions, lengths).check_mdp(mdp)
    with pytest.raises(InputError, match="demonstration 0 has 3 steps, more than the MDP's "
                       "horizon 2"):
        Demonstrations(states, actions, lengths).check_mdp(mdp.replace(horizon=2))
    Demonstrations(states, actions, lengths).check_mdp(mdp.replace(horizon=None, discount=0.9))


def test_demonstrations_pytree_under_jit():
    demos = Demonstrations(*demos_arrays())
    counted = jax.jit(lambda d: jnp.sum(d.mask))(demos)
    assert int(counted) == 5


def test_terminal_must_be_boolean():
    dense = np.full((3, 2, 3), 1 / 3)
    with pytest.raises(InputError, match=r"terminal must hold booleans.*0.5 at index \(1,\)"):
        TabularMDP.from_dense(dense, None, np.array([0.0, 0.5, 1.0]), horizon=2)
    mdp = TabularMDP.from_dense(dense, None, np.array([0, 1, 0]), horizon=2)
    assert mdp.terminal.dtype == bool and bool(mdp.terminal[1])


# ---------------------------------------------------------------------------------------------
# Reliability (issue 9): each test closes one class of defect.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [2**32 + 8, 2**32 + 1, 2**31, 2**63 - 1])
def test_indices_beyond_int32_are_refused_not_wrapped(value):
    """Item 1: checked in the input's own dtype before the int32 cast (2^32 + 1 would be 1)."""
    states, actions, lengths = demos_arrays()
    big = states.astype(np.int64)
    big[1, 1] = value
    with pytest.raises(InputError, match=rf"states has index {value} at \(1, 1\), beyond the "
                       "int32 range"):
        Demonstrations(big, actions, lengths)
    with pytest.raises(InputError, match=rf"lengths\[0\] = {value} must lie in"):
        Demonstrations(states, actions, np.array([value, 2], np.int64))
    ns, npr, init, term = chain()
    ns = ns.astype(np.int64)
    ns[2, 1, 0] = value
    with pytest.raises(InputError, match=rf"next_states has state index {value} at "
                       + index((2, 1, 0))):
        TabularMDP(ns, npr, init, term, horizon=3)
    with pytest.raises(InputError, match="beyond the int32 range"):
        Demonstrations.from_lists([[(0, 0), (value, 1)]])
    with pytest.raises(InputError, match="beyond the int32 range"):
        Demonstrations(states.astype(float) + value, actions, lengths)  # floats too


def test_bools_and_non_numbers_are_refused_where_indices_are_meant():
    states, actions, lengths = demos_arrays()
    with pytest.raises(InputError, match="states must hold state indices, not booleans"):
        Demonstrations(states > 0, actions, lengths)
    with pytest.raises(InputError, match="actions must hold action indices, got strings"):
        Demonstrations(states, actions.astype(str), lengths)
    with pytest.raises(InputError, match="lengths must hold integers, got complex"):
        Demonstrations(states, actions, lengths.astype(complex))
    ns, npr, init, term = chain()
    with pytest.raises(InputError, match="next_states must hold state indices, not booleans"):
        TabularMDP(ns > 0, npr, init, term, horizon=3)


def test_check_mdp_checks_both_bounds_of_unvalidated_arrays():
    """Item 1: pytree un-flattening skips the constructor, so check_mdp tests the lower bound."""
    mdp = TabularMDP(*chain(3, 2), horizon=3)
    demos = Demonstrations(*demos_arrays())
    leaves, treedef = jax.tree.flatten(demos)
    wrapped = jax.tree.unflatten(treedef, [np.array([[0, -2147483648, 2], [2, 2, 0]], np.int32),
                                           *leaves[1:]])
    with pytest.raises(InputError, match=r"state index -2147483648 at \(0, 1\)"):
        wrapped.check_mdp(mdp)


def test_demonstrations_the_mdp_cannot_produce_are_refused():
    """Item 13: a zero-probability move, or a step after a terminal state."""
    mdp = TabularMDP(*chain(3, 2), horizon=3)
    states, actions, lengths = demos_arrays()
    jump = states.copy()
    jump[0, 2] = 0  # 1 -> 0 under action 1 (which moves right)
    with pytest.raises(InputError, match=r"demonstration 0 steps from state 1 to state 0 with "
                       r"action 1 at step 1, a move of probability 0.*allow_impossible=True"):
        Demonstrations(jump, actions, lengths).check_mdp(mdp)
    Demonstrations(jump, actions, lengths).check_mdp(mdp, allow_impossible=True)
    Demonstrations(jump, actions, np.array([2, 2])).check_mdp(mdp)  # the jump is padding
    ns, npr, init, _ = chain(3, 2)
    ends = TabularMDP(ns, npr, init, np.array([False, True, False]), horizon=3)
    with pytest.raises(InputError, match="demonstration 0 goes on after step 1 in terminal "
                       "state 1"):
        Demonstrations(states, actions, lengths).check_mdp(ends)
    Demonstrations(states, actions, np.array([2, 2])).check_mdp(ends)  # ends in the terminal


def test_sampled_demonstrations_are_possible():
    """Item 13: sampling from a stochastic MDP with terminal states never trips the check
    (several keys, one shape: compiled once)."""
    from bcirl.models import log_policy, sample_demonstrations

    rng = np.random.default_rng(0)
    dense = rng.random((6, 3, 6)) * (rng.random((6, 3, 6)) < 0.4)
    dense[..., 0] += 0.01
    dense /= dense.sum(-1, keepdims=True)
    mdp = TabularMDP.from_dense(dense, None, np.arange(6) % 3 == 1, horizon=7)
    logp = log_policy(mdp, jnp.asarray(rng.normal(size=(6, 3)), jnp.float32))
    for seed in range(3):
        demos = sample_demonstrations(jax.random.key(seed), mdp, logp, 50)
        assert (np.asarray(demos.lengths) < 7).any()  # some end in a terminal state
        demos.check_mdp(mdp)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(horizon=np.nan), "horizon must be a positive integer, got nan"),
        (dict(horizon=np.inf), "horizon must be a positive integer, got inf"),
        (dict(horizon="6"), "horizon must be a positive integer, got the string '6'"),
        (dict(horizon=True), "got the boolean True"),
        (dict(horizon=2**40), "horizon must be at most 1,000,000, got 1,099,511,627,776"),
        (dict(discount="x"), r"discount must lie in \(0, 1\), got the string 'x'"),
        (dict(discount=np.nan), r"discount must lie in \(0, 1\), got nan"),
    ],
)
def test_bad_horizon_or_discount_is_an_input_error(kwargs, message):
    """Items 6 and 15: scalars checked before conversion; horizon capped (MAX_HORIZON)."""
    with pytest.raises(InputError, match=message):
        TabularMDP(*chain(), **kwargs)


def test_python_api_rough_edges_raise_input_error():
    """Item 15."""
    with pytest.raises(InputError, match=r"at least one state and one action \(S, A >= 1\)"):
        TabularMDP.from_dense(np.zeros((3, 0, 3)), horizon=2)
    with pytest.raises(InputError, match="transitions is not a rectangular array"):
        TabularMDP.from_dense([[[1.0], [0.5, 0.5]]], horizon=2)
    with pytest.raises(InputError, match="transitions must hold real numbers, got strings"):
        TabularMDP.from_dense(np.full((1, 1, 1), "1.0"), horizon=2)
    demos = Demonstrations(*demos_arrays())
    with pytest.raises(InputError, match="take: index 2 is out of range for 2 demonstrations"):
        demos.take(np.array([0, 2]))
    with pytest.raises(InputError, match=r"boolean mask for take must have shape \(2,\)"):
        demos.take(np.array([True]))
    np.testing.assert_array_equal(demos.take(np.array([-1])).lengths, [2])
    np.testing.assert_array_equal(demos.take(slice(0, 1)).lengths, [3])
    with pytest.raises(InputError, match="single string 'ab'"):
        Features(np.zeros((3, 2, 2)), names="ab")
    with pytest.raises(InputError, match="single string 'ab'"):
        Features.from_state(np.zeros((3, 2)), 2, names="ab")
    with pytest.raises(InputError, match="feature names must be strings; name 1 is 3"):
        Features(np.zeros((3, 2, 2)), names=("a", 3))
    with pytest.raises(InputError, match="demonstration 0 must hold integers; it has 1.5"):
        Demonstrations.from_lists([[(1.5, 0)]])


def test_feature_scale_and_dtype_are_checked():
    """Items 6 and 11: |features| <= 1e6 (MAX_FEATURE_MAGNITUDE), real numbers, D >= 1."""
    Features(np.full((3, 2, 2), 1e6))
    with pytest.raises(InputError, match=r"features has a value 1e\+30 at index \(0, 0, 0\), "
                       r"beyond the bound 1e\+06.*rescale"):
        Features(np.full((3, 2, 2), 1e30))
    with pytest.raises(InputError, match="features must hold real numbers, got strings"):
        Features(np.full((3, 2, 2), "1"))
    with pytest.raises(InputError, match="features must hold real numbers, got complex"):
        Features(np.ones((3, 2, 2), complex))
    with pytest.raises(InputError, match=r"at least one feature \(D >= 1\)"):
        Features(np.zeros((3, 2, 0)))
    ns, npr, init, term = chain()
    with pytest.raises(InputError, match="next_probs must hold real numbers, got strings"):
        TabularMDP(ns, npr.astype(str), init, term, horizon=3)
