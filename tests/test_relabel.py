"""`relabel_draws` on synthetic draws whose label permutations are known (plain NumPy; the
relabelling of a real NUTS fit is in tests/test_nuts.py)."""

import numpy as np
import pytest

from bcirl.inference.relabel import relabel_draws
from bcirl.models import InputError


def synthetic(seed=0, chains=3, draws=40, n=12, num_slots=3, switched=True):
    """Draws of a 2-behaviour mixture in `num_slots` slots, then permuted at random per draw.

    Returns `(weights (C, S, K, D), mixing (C, S, K), resp (C, S, N, K), perms (C, S, K),
    truth (K, D))`, where slot `perms[c, s, j]` of draw (c, s) holds true cluster j; true
    cluster 2 (if any) is empty, demonstrations 0..n/2-1 belong to cluster 0.
    """
    rng = np.random.default_rng(seed)
    truth = np.array([[2.0, -1.0], [-1.0, 2.0], [0.0, 0.0]])[:num_slots]
    weights = truth + 0.2 * rng.standard_normal((chains, draws, num_slots, 2))
    mixing = np.array([0.5, 0.5, 0.0][:num_slots]) + 0.01
    mixing = np.broadcast_to(mixing / mixing.sum(), (chains, draws, num_slots)).copy()
    resp = np.zeros((chains, draws, n, num_slots))
    resp[:, :, : n // 2, 0], resp[:, :, n // 2:, 1] = 0.9, 0.9
    resp[..., 2:] = 0.01 / max(num_slots - 2, 1)
    resp += rng.uniform(0, 0.05, resp.shape)
    resp /= resp.sum(axis=-1, keepdims=True)
    perms = (np.stack([[rng.permutation(num_slots) for _ in range(draws)]
                       for _ in range(chains)]) if switched
             else np.broadcast_to(np.arange(num_slots), (chains, draws, num_slots)))
    # slot perms[j] holds true cluster j: scatter along the cluster axis
    inverse = np.argsort(perms, axis=-1)
    shuffled_w = np.take_along_axis(weights, inverse[..., None], axis=2)
    shuffled_m = np.take_along_axis(mixing, inverse, axis=2)
    shuffled_r = np.take_along_axis(resp, inverse[:, :, None, :], axis=3)
    return shuffled_w, shuffled_m, shuffled_r, perms, weights, truth


@pytest.mark.parametrize("by", ["responsibilities", "weights"])
def test_known_permutations_are_undone_up_to_one_global_labelling(by):
    w, m, r, perms, unshuffled, truth = synthetic()
    out = relabel_draws(w, m, r, by=by, min_mass=0.0)
    assert out.converged and out.weights.shape == w.shape
    # The labelling is the reference's, so it equals the truth up to one permutation sigma,
    # the same for every draw: slots[c, s, j] == perms[c, s, sigma[j]].
    sigma = [int(np.flatnonzero(perms[0, 0] == s)[0]) for s in out.slots[0, 0]]
    assert sorted(sigma) == [0, 1, 2]
    np.testing.assert_array_equal(out.slots, perms[..., sigma])
    np.testing.assert_allclose(out.weights, unshuffled[:, :, sigma])
    # Every draw that was permuted away from slot order is counted.
    assert out.num_permuted.tolist() == np.sum(np.any(perms[..., sigma] != np.arange(3), -1),
                                               axis=1).tolist()


def test_empty_slots_are_dropped_and_reported():
    w, m, r, _, _, truth = synthetic()
    out = relabel_draws(w, m, r, min_mass=1.0)
    assert out.weights.shape[2] == 2 and out.mixing.shape[2] == 2
    np.testing.assert_allclose(np.sort(out.weights.mean(axis=(0, 1))[:, 0]), [-1.0, 2.0],
                               atol=0.05)
    assert 0 < out.dropped_mass < 1.0  # what the empty slot held, in demonstrations
    assert out.mass.sum() + out.dropped_mass == pytest.approx(12.0)
    np.testing.assert_allclose(out.mixing.sum(axis=-1), 1.0)  # renormalised per draw
    np.testing.assert_allclose(out.responsibilities.sum(axis=-1), 1.0)
    assert out.mass[0] >= out.mass[1]  # sorted by decreasing mass


def test_draws_without_switching_are_left_alone():
    w, m, r, _, _, _ = synthetic(switched=False, num_slots=2)
    out = relabel_draws(w, m, r, min_mass=0.0)
    assert out.num_permuted.tolist() == [0, 0, 0] and out.iterations == 1
    # Only the final ordering by mass, the same for every draw, is applied.
    assert sorted(out.kept.tolist()) == [0, 1]
    np.testing.assert_array_equal(out.slots, np.broadcast_to(out.kept, out.slots.shape))
    np.testing.assert_array_equal(out.weights, w[:, :, out.kept])


def test_bad_input_is_named():
    w, m, r, _, _, _ = synthetic()
    with pytest.raises(InputError, match="relabel_draws needs weights"):
        relabel_draws(w[0], m, r)
    with pytest.raises(InputError, match="by must be"):
        relabel_draws(w, m, r, by="mixing")
    with pytest.raises(InputError, match="min_mass"):
        relabel_draws(w, m, r, min_mass=-1.0)
