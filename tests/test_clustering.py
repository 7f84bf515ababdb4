"""Shared clustering validation (inference/_clustering.py)."""

from importlib import resources

import pytest

from bcirl.inference._clustering import cap_clusters, check_clustering_inputs
from bcirl.models import load_demos, load_mdp


def test_max_clusters_is_capped_at_the_number_of_demonstrations_with_a_warning():
    assert cap_clusters(4, 6) == 4
    with pytest.warns(UserWarning, match="max_clusters=100000 capped to 6"):
        assert cap_clusters(100000, 6) == 6
    # fit_em and fit_svi take K from check_clustering_inputs, so both are capped
    data = resources.files("bcirl.data")
    mdp, features = load_mdp(data / "colour_gridworld_mdp.npz")
    demos, _ = load_demos(data / "colour_gridworld_demos.npz")
    with pytest.warns(UserWarning, match=f"capped to {demos.num_demos}"):
        k = check_clustering_inputs(mdp, features, demos, max_clusters=100000)
    assert k == demos.num_demos
