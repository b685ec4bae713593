"""Local-window KNN over azimuth (the adapter's component L), circular padding (component C), the
released index bug, and the local statistics."""

from __future__ import annotations

import numpy as np
import pytest

from stfbench.errors import StfbenchError
from stfbench.neighbours import global_knn, local_statistics, recall, window_knn
from stfbench.synth.worlds import simulate


@pytest.fixture(scope="module")
def kitti_like():
    return simulate("semantickitti", 0, 0)[0].points[:, :3].copy()


def distances(xyz, nbr):
    return np.sort(np.linalg.norm(xyz[nbr] - xyz[:, None], axis=2), axis=1)


def test_exact_when_the_window_covers_the_scan(rng):
    xyz = rng.normal(0, 5, (600, 3)).astype(np.float32)
    approx = window_knn(xyz, k=8, window=300)  # +-300 sorted positions of 600: every point is a candidate
    np.testing.assert_allclose(distances(xyz, approx), distances(xyz, global_knn(xyz, 8)), rtol=1e-5, atol=1e-5)
    assert not (approx == np.arange(600)[:, None]).any()  # never its own neighbour


def brute_force_window(xyz, k, window, circular):
    """The window KNN by definition: sort by azimuth, take the band of every query, sort it, keep k."""
    n = len(xyz)
    order = np.argsort(np.arctan2(xyz[:, 1], xyz[:, 0]), kind="stable")
    out = np.empty((n, k), np.int64)
    for j in range(n):
        band = [j + o for o in range(-window, window + 1) if o != 0]
        band = [p % n for p in band] if circular else [p for p in band if 0 <= p < n]
        d = np.linalg.norm(xyz[order[band]] - xyz[order[j]], axis=1)
        out[order[j]] = order[np.asarray(band)[np.argsort(d, kind="stable")[:k]]]
    return out


# (k, window): a band of fewer than k blocks (every candidate is sorted), and the default (the bound,
# its bisection and the rank placement)
SHAPES = [(8, 40), (16, 256)]


@pytest.mark.parametrize("circular", [True, False])
@pytest.mark.parametrize("k, window", SHAPES)
def test_the_window_knn_is_the_brute_force_band_search(rng, circular, k, window):
    xyz = rng.normal(0, 5, (1500, 3)).astype(np.float32)
    fast, slow = window_knn(xyz, k, window, circular=circular), brute_force_window(xyz, k, window, circular)
    np.testing.assert_array_equal(fast, slow)  # same neighbours, same order: nearest first
    d = np.linalg.norm(xyz[fast] - xyz[:, None], axis=2)
    assert (np.diff(d, axis=1) >= 0).all()


@pytest.mark.parametrize("circular", [True, False])
@pytest.mark.parametrize("k, window", SHAPES)
@pytest.mark.parametrize("extent", [3, 12])
def test_ties_keep_the_band_order(rng, circular, k, window, extent):
    """On an integer lattice most distances tie; equal distances keep the earlier position first. On the
    small lattice (duplicates) the bound cannot be tightened, and more than 64 candidates survive it."""
    xyz = rng.integers(-extent, extent + 1, (1500, 3)).astype(np.float32)
    fast, slow = window_knn(xyz, k, window, circular=circular), brute_force_window(xyz, k, window, circular)
    np.testing.assert_array_equal(fast, slow)


def test_recall_against_the_exact_knn_on_kitti_like_scans(kitti_like):
    exact = global_knn(kitti_like, 16)
    r512 = recall(window_knn(kitti_like, 16, 512), exact)
    r256 = recall(window_knn(kitti_like, 16, 256), exact)
    assert r512 >= 0.95  # measured 0.98
    assert r256 < r512  # a narrower window misses more (measured 0.75)


def test_circular_padding_finds_neighbours_across_the_seam(kitti_like):
    az = np.degrees(np.arctan2(kitti_like[:, 1], kitti_like[:, 0]))  # the seam is at +-180 degrees
    near = np.flatnonzero(np.abs(np.abs(az) - 180) < 1.0)
    assert near.size > 50

    def crossing(nbr):
        a, b = az[near][:, None], az[nbr[near]]
        return np.mean((np.sign(a) != np.sign(b)).any(1))  # some neighbour on the other side

    assert crossing(window_knn(kitti_like, 16, 256, circular=True)) > 0.3
    assert crossing(window_knn(kitti_like, 16, 256, circular=False)) == 0.0


def test_the_released_mapping_gives_far_away_neighbours(kitti_like):
    exact = global_knn(kitti_like, 16)
    released = window_knn(kitti_like, 16, 256, mapping="released")
    corrected = window_knn(kitti_like, 16, 256)
    assert recall(released, exact) < 0.02  # methods.md measured 0.3 % on its scan
    assert recall(corrected, exact) > 0.7
    assert distances(kitti_like, released).mean() > 10 * distances(kitti_like, corrected).mean()


def test_local_statistics():
    xyz = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 3, 0]], np.float32)
    mu, d1, d2 = local_statistics(xyz, np.array([[1, 2], [0, 2], [0, 1], [0, 1]]))
    np.testing.assert_allclose(mu[0], [0, 0, 0], atol=1e-7)
    assert d1[0] == pytest.approx(0.0) and d2[0] == pytest.approx(1.0)  # centred between two neighbours
    assert d1[3] == pytest.approx(np.hypot(0.5, 3)) and d2[3] == pytest.approx(0.5)  # far off its neighbours


def test_bad_arguments():
    with pytest.raises(StfbenchError, match="mapping 'wrong'"):
        window_knn(np.zeros((50, 3)), mapping="wrong")
    with pytest.raises(StfbenchError, match="more than k = 16 points"):
        window_knn(np.zeros((10, 3)))
    with pytest.raises(StfbenchError, match="without circular padding needs window >= k = 16, got window 10"):
        window_knn(np.zeros((50, 3)), window=10, circular=False)
