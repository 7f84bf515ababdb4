"""`posterior_tree`: the one DataTree layout of every posterior (named dims and coords,
groups, the `inference` attribute) and its exact netCDF round trip. The trees of real fits
are checked in tests/test_nuts.py (NUTS) and tests/test_svi.py (SVI)."""

import arviz
import numpy as np
import pytest

from bcirl.inference.posterior_tree import posterior_tree
from bcirl.models import Demonstrations, InputError


@pytest.fixture
def parts():
    rng = np.random.default_rng(0)
    demos = Demonstrations.from_lists([[(0, 1), (1, 2), (2, 0)], [(3, 4)]])
    return dict(weights=rng.standard_normal((2, 5, 3, 2)),
                log_likelihood=rng.standard_normal((2, 5, 2)), feature_names=("red", "yellow"),
                demos=demos, mixing=rng.dirichlet(np.ones(3), (2, 5)))


def test_dims_coords_groups_and_attributes(parts):
    tree = posterior_tree(**parts, inference="mcmc",
                          sample_stats={"diverging": np.zeros((2, 5), bool),
                                        "slot": np.zeros((2, 5, 3), np.int64)},
                          sample_stats_dims={"slot": ["cluster"]}, attrs={"model": "dp"})
    assert set(tree.children) == {"posterior", "log_likelihood", "sample_stats",
                                  "observed_data"}
    post = tree["posterior"]
    assert post["weights"].dims == ("chain", "draw", "cluster", "feature")
    assert post["mixing"].dims == ("chain", "draw", "cluster")
    assert list(post["feature"].values) == ["red", "yellow"]
    assert list(post["cluster"].values) == [0, 1, 2]
    assert tree["log_likelihood"]["demonstrations"].dims == ("chain", "draw", "demo")
    assert tree["sample_stats"]["slot"].dims == ("chain", "draw", "cluster")
    observed = tree["observed_data"]
    assert observed["states"].dims == ("demo", "step")
    np.testing.assert_array_equal(observed["states"].values, [[0, 1, 2], [3, 0, 0]])
    np.testing.assert_array_equal(observed["lengths"].values, [3, 1])
    assert tree.attrs["inference"] == post.attrs["inference"] == "mcmc"
    assert tree.attrs["model"] == "dp"
    np.testing.assert_array_equal(post["weights"].values, parts["weights"])


def test_netcdf_round_trip_is_exact(parts, tmp_path):
    tree = posterior_tree(**parts, inference="variational")
    tree.to_netcdf(tmp_path / "posterior.nc")
    back = arviz.from_netcdf(tmp_path / "posterior.nc")
    assert back.attrs == tree.attrs
    for group in tree.children:
        assert back[group].to_dataset().identical(tree[group].to_dataset()), group


def test_bad_parts_are_named(parts):
    with pytest.raises(InputError, match="inference must be one of"):
        posterior_tree(**parts, inference="laplace")
    with pytest.raises(InputError, match="weights must be"):
        posterior_tree(**{**parts, "weights": parts["weights"][0]}, inference="mcmc")
    with pytest.raises(InputError, match="log_likelihood must be"):
        posterior_tree(**{**parts, "log_likelihood": parts["log_likelihood"][:, :, :1]},
                       inference="mcmc")
    with pytest.raises(InputError, match="mixing must be"):
        posterior_tree(**{**parts, "mixing": parts["mixing"][..., :2]}, inference="mcmc")


def test_continuous_demonstrations_as_named_arrays(parts):
    controls = np.arange(2 * 4 * 2, dtype=float).reshape(2, 4, 2)  # (demo, step, control)
    tree = posterior_tree(**{**parts, "demos": {"controls": controls}}, inference="mcmc")
    observed = tree["observed_data"]["controls"]
    assert observed.dims == ("demo", "step", "controls_component")
    np.testing.assert_array_equal(observed.values, controls)
    assert list(tree["observed_data"]["step"].values) == [0, 1, 2, 3]
    with pytest.raises(InputError, match="leading demo axis"):
        posterior_tree(**{**parts, "demos": {"a": np.zeros((2, 3)), "b": np.zeros(3)}},
                       inference="mcmc")
    with pytest.raises(InputError, match="log_likelihood must be"):
        posterior_tree(**{**parts, "demos": {"controls": controls[:1]}}, inference="mcmc")
