"""Shared clustering validation (inference/_clustering.py)."""

import jax
import pytest

from bcirl.inference._clustering import cap_clusters, check_clustering_inputs
from bcirl.tasks import block_gridworld


def test_max_clusters_is_capped_at_the_number_of_demonstrations_with_a_warning():
    assert cap_clusters(4, 6) == 4
    with pytest.warns(UserWarning, match="max_clusters=100000 capped to 6"):
        assert cap_clusters(100000, 6) == 6
    # fit_em and fit_svi take K from check_clustering_inputs, so both are capped
    task = block_gridworld(jax.random.key(0), 2, size=4, horizon=5)
    demos = task.demonstrations(jax.random.key(1), 3, expert=0)
    with pytest.warns(UserWarning, match=f"capped to {demos.num_demos}"):
        k = check_clustering_inputs(task.mdp, task.features, demos, max_clusters=100000)
    assert k == demos.num_demos
