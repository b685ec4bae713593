"""Range projection: RangeNet++'s conventions, nearest point wins, the seam at the back."""

from __future__ import annotations

import numpy as np
import pytest

from stfbench.geometry import beam_rows, project


def test_forward_is_the_middle_column_and_yaw_runs_clockwise():
    xyz = np.array([[10.0, 0, 0], [0, 10.0, 0], [0, -10.0, 0], [-10.0, 0.01, 0]])
    p = project(xyz, 64, 2048)
    assert p.col.tolist() == [1024, 512, 1536, 0]  # yaw = -atan2(y, x): left of the car is column 512


def test_rows_follow_pitch_within_the_field_of_view():
    xyz = np.array([[10.0, 0, 10 * np.tan(np.radians(2.9))], [10.0, 0, 10 * np.tan(np.radians(-24.9))]])
    p = project(xyz, 64, 2048)
    assert p.row.tolist() == [0, 63]


def test_nearest_point_wins_its_pixel_and_others_are_reported_hidden():
    xyz = np.array([[20.0, 0, 0], [10.0, 0, 0], [15.0, 0, 0], [0, 10.0, 0]])
    p = project(xyz, 64, 2048)
    assert p.index[p.row[1], p.col[1]] == 1
    assert p.visible.tolist() == [False, True, False, True]
    assert (p.index >= 0).sum() == 2


def test_real_scan_projects_without_collisions_dominating(kitti_object_scan):
    pts = np.fromfile(kitti_object_scan, dtype=np.float32).reshape(-1, 4)
    p = project(pts[:, :3], 64, 2048)
    # 28 deg / 64 rows = 0.44 deg does not match the HDL-64E's 1/3 deg upper block, so rows collide:
    # measured 76 % of this scan's points keep a pixel at 64 x 2048, 40 % at 64 x 1024
    assert p.visible.mean() > 0.7
    assert project(pts[:, :3], 64, 1024).visible.mean() < p.visible.mean()
    assert 0 <= p.row.min() and p.row.max() <= 63


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("size", [0.05, 0.2, 0.5, 1.0])
def test_voxel_groups_match_unique_rows(rng, dtype, size):
    from stfbench.geometry import group_means, voxel_groups

    xyz = rng.normal(0, 3, (5000, 3)).astype(dtype)
    xyz[:500] = np.round(xyz[:500] / size) * size  # on the cell borders, where the precision of x / size shows
    index, counts, coords = voxel_groups(xyz, size)
    rows, inverse, row_counts = np.unique(np.floor(xyz / size).astype(np.int64), axis=0, return_inverse=True,
                                          return_counts=True)  # fmt: skip
    np.testing.assert_array_equal(coords, rows)
    np.testing.assert_array_equal(index, inverse.reshape(-1))
    np.testing.assert_array_equal(counts, row_counts)
    means = group_means(xyz, index, len(counts))
    np.testing.assert_allclose(means[index[0]], xyz[index == index[0]].mean(0), rtol=1e-5)


def test_voxel_groups_of_no_points():
    from stfbench.geometry import voxel_groups

    index, counts, coords = voxel_groups(np.zeros((0, 3), np.float32), 0.2)
    assert index.shape == (0,) and counts.shape == (0,) and coords.shape == (0, 3)


def test_voxel_groups_refuse_an_extent_that_overflows_the_key():
    from stfbench.errors import StfbenchError
    from stfbench.geometry import voxel_groups

    xyz = np.array([[0.0, 0.0, 0.0], [1e7, 1e7, 1e7]])
    with pytest.raises(StfbenchError, match="64-bit key"):
        voxel_groups(xyz, 0.01)


def test_beam_rows_are_the_projections_rows():
    xyz = np.random.default_rng(0).normal(0, 10, (500, 3)).astype(np.float32)
    assert np.array_equal(beam_rows(xyz, 32), project(xyz, 32, 8).row)
