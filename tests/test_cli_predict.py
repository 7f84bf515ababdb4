"""`bcirl predict` with and without a posterior (issue 11, item 6), on fit folders built by
hand from the synthetic posterior of `conftest.ThreeBehaviours` (no fit is run)."""

import json

import numpy as np
import pytest

from bcirl.cli import main
from bcirl.inference.results import IRLResult
from bcirl.models import save_mdp

pytestmark = pytest.mark.xdist_group("three_behaviours")


def _fit_folder(world, folder, *, method="nuts", posterior=True):
    """A fit folder: summary.json (posterior means), mdp.npz and, optionally, posterior.nc."""
    post = world.posterior["posterior"]
    n = world.train.num_demos
    extras = {"alpha": 1.0, "prior_scale": world.prior_scale, "model": "dp"}
    if method == "maxent":
        weights, mixing, extras = world.true[:1], np.ones(1), {}
    else:
        weights = post["weights"].values.mean(axis=(0, 1))
        mixing = post["mixing"].values.mean(axis=(0, 1))
    fit = IRLResult(method=method, weights=weights, mixing=mixing / mixing.sum(),
                    responsibilities=np.full((n, len(mixing)), 1 / len(mixing)),
                    per_demo_log_likelihood=np.zeros(n), feature_names=world.features.names,
                    extras=extras)
    folder.mkdir()
    fit.save(folder)
    save_mdp(folder / "mdp.npz", world.mdp, world.features)
    if posterior:
        world.posterior.to_netcdf(folder / "posterior.nc")
    return folder


@pytest.fixture(scope="module")
def files(three_behaviours, tmp_path_factory):
    root = tmp_path_factory.mktemp("predict")
    three_behaviours.queries.save(root / "demos.npz")
    return root


def _predict(fit, demos, out):
    code = main(["predict", "--fit", str(fit), "--demos", str(demos), "--out", str(out)])
    return code, (json.loads((out / "prediction.json").read_text()) if code == 0 else None)


def test_predict_uses_the_posterior(three_behaviours, files):
    fit = _fit_folder(three_behaviours, files / "nuts")
    code, pred = _predict(fit, files / "demos.npz", files / "out_nuts")
    assert code == 0
    n = three_behaviours.queries.num_demos
    resp = np.array(pred["responsibilities"])
    low, high = np.array(pred["responsibilities_low"]), np.array(pred["responsibilities_high"])
    assert resp.shape == low.shape == high.shape == (n, 3)
    assert np.all(low <= resp + 1e-9) and np.all(resp <= high + 1e-9)
    assert pred["inference"] == "mcmc" and pred["interval"] == [0.05, 0.95]
    new = np.array(pred["new_behaviour_probability"])
    assert new.shape == (n,) and len(pred["new_behaviour_low"]) == n
    labels = three_behaviours.labels
    assert new[labels == 3].min() > new[labels < 3].max()
    assert len(pred["assignments"]) == len(pred["log_likelihood"]) == n
    assert np.array(pred["cluster_log_likelihood"]).shape == (n, 3)
    assert min(pred["new_behaviour_evidence_ess"]) > 20


def test_point_estimate_says_it_has_no_interval(three_behaviours, files):
    fit = _fit_folder(three_behaviours, files / "em", method="em", posterior=False)
    code, pred = _predict(fit, files / "demos.npz", files / "out_em")
    assert code == 0
    assert pred["inference"] == "point" and pred["interval"] is None
    assert "no credible intervals" in pred["interval_note"]
    assert "responsibilities_low" not in pred and "new_behaviour_low" not in pred
    assert len(pred["new_behaviour_probability"]) == three_behaviours.queries.num_demos
    # one reward, no mixing prior: no new-behaviour option
    fit = _fit_folder(three_behaviours, files / "maxent", method="maxent", posterior=False)
    code, pred = _predict(fit, files / "demos.npz", files / "out_maxent")
    assert code == 0 and "new_behaviour_probability" not in pred
    np.testing.assert_array_equal(pred["responsibilities"], 1.0)


def test_bad_files_exit_2_with_one_line(three_behaviours, files, capsys):
    fit = _fit_folder(three_behaviours, files / "bad", posterior=False)
    (files / "garbage.npz").write_bytes(b"not a zip file")
    code, _ = _predict(fit, files / "garbage.npz", files / "out_bad")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("bcirl predict: error:"), err
    (fit / "posterior.nc").write_bytes(b"\x89HDF broken")
    code, _ = _predict(fit, files / "demos.npz", files / "out_bad2")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "posterior.nc" in err, err
    assert not (files / "out_bad").exists() and not (files / "out_bad2").exists()


def test_a_fit_with_a_lapse_is_predicted_with_it(three_behaviours, files, capsys):
    """`bcirl fit --lapse` records the lapse in summary.json and `bcirl predict` scores the
    demonstrations under it (the prediction's log-likelihood is the fit's own, on the same
    demonstrations); a lapse outside [0, 1) or given to a method without one exits 2."""
    world = three_behaviours
    mdp = files / "lapse_mdp.npz"
    save_mdp(mdp, world.mdp, world.features)
    out = files / "lapse_fit"
    args = ["fit", "--mdp", str(mdp), "--demos", str(files / "demos.npz"), "--method",
            "maxent", "--lapse", "0.2", "--out", str(out)]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lapse"] == 0.2
    code, pred = _predict(out, files / "demos.npz", files / "lapse_out")
    assert code == 0
    np.testing.assert_allclose(pred["log_likelihood"], summary["per_demo_log_likelihood"],
                               rtol=1e-5, atol=1e-4)
    for bad in (["--lapse", "1"], ["--lapse", "nan"], ["--method", "margin", "--lapse", "0.1"]):
        assert main(args[:-2] + bad + ["--out", str(files / "lapse_refused")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--lapse" in err, err
