"""Adapter cues against the exact global KNN (scipy cKDTree), measured side by side on one 120k-point
KITTI-like scan, W = 256, K = 16, one thread.

Two readings of the issue's target are measured, each against the same cKDTree reference. ``lga``
computes its cues as the paper describes: voxel-wise mean pooling (0.2 m), then the local-window KNN
and the statistics among the pooled points; that is the adapter's real cost on a 120k-point scan (its
recall is against the exact KNN of the same pooled points). The window KNN and the statistics on all
120k raw points are the stricter reading: the same search with nothing pooled away.
"""

from __future__ import annotations

import pytest
import torch
from stfbench_methods.lga import Params, geometry

from stfbench.neighbours import global_knn, local_statistics, recall, window_knn
from stfbench.scan import Scan
from stfbench.synth.worlds import simulate

REFERENCE = "test_global_knn_ckdtree"


@pytest.fixture(scope="module")
def points():
    return simulate("semantickitti", 0, 0)[0].points.copy()


def test_global_knn_ckdtree(benchmark, target, points):
    torch.set_num_threads(1)
    target(None, "the reference: exact global KNN, K=16, cKDTree, one thread")
    benchmark.pedantic(lambda: global_knn(points[:, :3], 16), rounds=3, iterations=1)
    assert len(points) > 100_000


def test_adapter_cues_as_lga_computes_them(benchmark, target, points):
    torch.set_num_threads(1)
    target(None, "adapter cues (KNN + statistics), W=256 K=16, no slower than cKDTree", REFERENCE, 1.0)
    scan = Scan(points)
    cues = benchmark.pedantic(lambda: geometry(scan, Params()), rounds=3, iterations=1)
    assert cues.s.shape == (len(points),)
    pooled = cues.v[:, :3]  # the window's recall among the pooled points, against their exact KNN
    benchmark.extra_info["recall"] = recall(cues.neighbours, global_knn(pooled, 16))
    benchmark.extra_info["pooled_points"] = len(pooled)


def test_window_knn_cues_on_raw_points(benchmark, target, points):
    torch.set_num_threads(1)
    target(None, "the window KNN + statistics on all 120k raw points, W=256 K=16, no slower than cKDTree",
           REFERENCE, 1.0)  # fmt: skip
    xyz = points[:, :3]

    def cues():
        nbr = window_knn(xyz, 16, 256)
        return nbr, local_statistics(xyz, nbr)

    nbr, _ = benchmark.pedantic(cues, rounds=3, iterations=1)
    benchmark.extra_info["recall"] = recall(nbr, global_knn(xyz, 16))
    assert benchmark.extra_info["recall"] > 0.5
