"""Shared clustering validation (inference/_clustering.py)."""

from importlib import resources

import pytest

from bcirl.inference._clustering import cap_clusters, check_clustering_inputs, check_counts
from bcirl.models import InputError, load_demos, load_mdp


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


@pytest.mark.parametrize("bad", ["3", None, float("nan"), float("inf"), [3], 2.5, True, -1])
def test_counts_that_are_not_whole_numbers_get_one_named_error(bad):
    with pytest.raises(InputError, match=r"^steps must be an integer >= 0, got "):
        check_counts(minimum=0, steps=bad)


def test_whole_numbers_of_any_numeric_type_pass():
    import numpy as np

    check_counts(minimum=0, a=0, b=3.0, c=np.int64(7), d=np.float32(2))
