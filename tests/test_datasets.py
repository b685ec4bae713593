"""Readers and writers: round trips for every format, the real sample, and clear errors on bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import random_scan

from stfbench.datasets import SemanticKITTI, SemanticSTF, SynLiDAR, export_predictions
from stfbench.errors import DataError, StfbenchError
from stfbench.scan import Scan
from stfbench.taxonomy import IGNORE, SEMANTICKITTI_RAW_NAMES, SYNLIDAR_RAW_NAMES, get_label_map

KITTI_IDS = sorted(SEMANTICKITTI_RAW_NAMES)
STF_IDS = list(range(21))
SYN_IDS = sorted(SYNLIDAR_RAW_NAMES)


def kitti_tree(root: Path, rng, frames=(("00", 0), ("00", 1), ("08", 0))) -> list[Scan]:
    scans = [random_scan(rng, 100 + 7 * k, f"{s}/{f:06d}", KITTI_IDS, instance=True) for k, (s, f) in enumerate(frames)]
    for scan in scans:
        SemanticKITTI.write(root, scan)
    return scans


def stf_tree(root: Path, rng) -> dict[str, list[Scan]]:
    weathers = ["dense_fog", "light_fog", "rain", "snow", "snow"]
    out = {}
    for split in SemanticSTF.SPLITS:
        scans = [
            random_scan(rng, 50 + k, f"{split}/2018-02-04_11-09-42_{k:05d}", STF_IDS, ring=True, weather=w,
                        intensity_levels=255)
            for k, w in enumerate(weathers)
        ]  # fmt: skip
        for scan in scans:
            SemanticSTF.write(root, scan)
        SemanticSTF.write_weather_list(root, split, {s.scan_id.split("/")[1]: s.weather for s in scans})
        out[split] = scans
    return out


def assert_same_scan(read: Scan, written: Scan, label_map: str, *, intensity=True):
    assert read.scan_id == written.scan_id
    np.testing.assert_array_equal(read.xyz, written.xyz)
    if intensity:
        np.testing.assert_array_equal(read.intensity, written.intensity)
    np.testing.assert_array_equal(read.raw_labels, written.raw_labels)
    np.testing.assert_array_equal(read.labels, get_label_map(label_map).apply(written.raw_labels))


# --- SemanticKITTI ---------------------------------------------------------------------------------------


def test_kitti_round_trip_keeps_points_labels_and_instances(tmp_path, rng):
    written = kitti_tree(tmp_path, rng)
    train, val = SemanticKITTI(tmp_path, "train"), SemanticKITTI(tmp_path, "val")
    assert train.ids == ("00/000000", "00/000001") and val.ids == ("08/000000",)
    for read, w in zip([*train, *val], written, strict=True):
        assert_same_scan(read, w, "semantickitti")
        np.testing.assert_array_equal(read.instance, w.instance)
        assert read.weather is None and read.ring is None


def test_kitti_label_file_is_uint32_with_instance_in_upper_bits(tmp_path, rng):
    scan = kitti_tree(tmp_path, rng, frames=(("00", 0),))[0]
    words = np.fromfile(tmp_path / "sequences/00/labels/000000.label", dtype=np.uint32)
    assert words.size == len(scan)
    np.testing.assert_array_equal(words & 0xFFFF, scan.raw_labels)
    np.testing.assert_array_equal(words >> 16, scan.instance)
    assert (tmp_path / "sequences/00/velodyne/000000.bin").stat().st_size == 16 * len(scan)


def test_kitti_pointdr_map_is_selectable(tmp_path, rng):
    kitti_tree(tmp_path, rng)
    scan = SemanticKITTI(tmp_path, "train", label_map="semantickitti-pointdr")[0]
    assert (scan.labels[np.isin(scan.raw_labels, [13, 16, 60, 256, 257])] == IGNORE).all()


def test_kitti_test_split_is_unlabelled(tmp_path, rng):
    SemanticKITTI.write(tmp_path, random_scan(rng, 10, "11/000000", KITTI_IDS).without_labels())
    test = SemanticKITTI(tmp_path, "test")
    assert not test.labelled and test[0].labels is None
    assert not (tmp_path / "sequences/11/labels").exists()


def test_kitti_reads_the_real_sample(kitti_tiny):
    ds = SemanticKITTI(kitti_tiny, "train")
    assert len(ds) == 1 and ds.ids == ("00/000000",)
    scan = ds[0]
    assert scan.points.shape == (50, 4) and scan.points.dtype == np.float32
    raw, counts = np.unique(scan.raw_labels, return_counts=True)
    assert dict(zip(raw.tolist(), counts.tolist(), strict=True)) == {0: 2, 50: 25, 52: 1, 70: 17, 71: 3, 80: 2}
    # building, vegetation, trunk, pole; unlabeled (0) and other-structure (52) are ignored
    assert set(np.unique(scan.labels)) == {12, 14, 15, 17, IGNORE}
    assert 0.0 <= scan.intensity.min() and scan.intensity.max() <= 1.0


def test_indexing_is_lazy(tmp_path, rng):
    kitti_tree(tmp_path, rng)
    ds = SemanticKITTI(tmp_path, "train")
    (tmp_path / "sequences/00/velodyne/000001.bin").write_bytes(b"\0" * 10)  # corrupt after indexing
    assert len(ds[0]) == 100
    with pytest.raises(DataError, match="000001.bin: size 10 B is not a multiple of 16 B"):
        ds[1]


# --- SemanticSTF ------------------------------------------------------------------------------------------


def test_stf_round_trip_with_ring_weather_and_intensity_scale(tmp_path, rng):
    written = stf_tree(tmp_path, rng)
    for split, scans in written.items():
        ds = SemanticSTF(tmp_path, split)
        assert len(ds) == len(scans)
        for read, w in zip(ds, scans, strict=True):
            assert_same_scan(read, w, "semanticstf")  # intensity k/255 survives exactly
            np.testing.assert_array_equal(read.ring, w.ring)
            assert read.weather == w.weather


def test_stf_files_hold_five_channels_intensity_0_255_int32_labels(tmp_path, rng):
    scan = stf_tree(tmp_path, rng)["val"][0]
    stem = scan.scan_id.split("/")[1]
    data = np.fromfile(tmp_path / "val/velodyne" / f"{stem}.bin", dtype=np.float32).reshape(-1, 5)
    np.testing.assert_allclose(data[:, 3], scan.intensity * 255, atol=1e-3)
    np.testing.assert_array_equal(data[:, 4], scan.ring)
    labels = np.fromfile(tmp_path / "val/labels" / f"{stem}.label", dtype=np.int32)
    np.testing.assert_array_equal(labels, scan.raw_labels)
    lines = (tmp_path / "val/val.txt").read_text().splitlines()
    assert lines[0] == f"{stem},dense_fog" and len(lines) == 5


def test_stf_weather_filter(tmp_path, rng):
    stf_tree(tmp_path, rng)
    assert {s.weather for s in SemanticSTF(tmp_path, "val", weather="snow")} == {"snow"}
    assert len(SemanticSTF(tmp_path, "val", weather=["rain", "snow"])) == 3
    with pytest.raises(StfbenchError, match="unknown weather 'fog'"):
        SemanticSTF(tmp_path, "val", weather="fog")


def test_stf_invalid_points_are_ignored(tmp_path, rng):
    stf_tree(tmp_path, rng)
    scan = SemanticSTF(tmp_path, "val")[0]
    assert (scan.labels[np.isin(scan.raw_labels, [0, 20])] == IGNORE).all()
    assert (scan.labels[(scan.raw_labels >= 1) & (scan.raw_labels <= 19)] == scan.raw_labels[
        (scan.raw_labels >= 1) & (scan.raw_labels <= 19)] - 1).all()  # fmt: skip


def test_stf_scan_missing_from_weather_list_is_an_error(tmp_path, rng):
    stf_tree(tmp_path, rng)
    listing = tmp_path / "val/val.txt"
    listing.write_text("\n".join(listing.read_text().splitlines()[1:]) + "\n")
    with pytest.raises(DataError, match="scan missing from the weather list"):
        SemanticSTF(tmp_path, "val")


# --- SynLiDAR ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("layout", ["", "sequences"])
def test_synlidar_round_trip_in_both_layouts(tmp_path, rng, layout):
    root = tmp_path / layout if layout else tmp_path
    scans = [random_scan(rng, 80, f"{s}/{f:06d}", SYN_IDS) for s, f in (("00", 0), ("03", 5))]
    for scan in scans:
        SynLiDAR.write(root, scan)
    ds = SynLiDAR(tmp_path, intensity="raw")
    assert ds.ids == ("00/000000", "03/000005")
    for read, w in zip(ds, scans, strict=True):
        assert_same_scan(read, w, "synlidar")
    assert SynLiDAR(tmp_path, sequences=["03"]).ids == ("03/000005",)


def test_synlidar_intensity_options(tmp_path, rng):
    scan = random_scan(rng, 50, "00/000000", SYN_IDS)
    scan.points[:, 3] = np.linspace(2.0, 12.0, 50, dtype=np.float32)
    SynLiDAR.write(tmp_path, scan)
    assert SynLiDAR(tmp_path, intensity="raw")[0].intensity.max() == 12.0
    mm = SynLiDAR(tmp_path)[0].intensity  # default: per-scan min-max (LiDARWeather)
    assert mm.min() == 0.0 and mm.max() == 1.0
    assert SynLiDAR(tmp_path, intensity="clip")[0].intensity.max() == 1.0
    with pytest.raises(StfbenchError, match="unknown SynLiDAR intensity option 'log'.*minmax"):
        SynLiDAR(tmp_path, intensity="log")


# --- predictions ------------------------------------------------------------------------------------------


def test_exported_predictions_are_raw_ids_for_the_official_evaluator(tmp_path):
    train_ids = np.array([0, 8, 18, IGNORE, 4], dtype=np.uint8)
    path = export_predictions(tmp_path, "08/000123", train_ids)
    assert path == tmp_path / "sequences/08/predictions/000123.label"
    words = np.fromfile(path, dtype=np.uint32)
    assert words.tolist() == [10, 40, 81, 0, 20]
    assert np.array_equal(get_label_map("semantickitti").apply(words)[:3], train_ids[:3])


# --- bad input --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda d: (d / "velodyne/000000.bin").write_bytes(b"\0" * 30), "not a multiple of 16 B"),
        (lambda d: (d / "velodyne/000000.bin").write_bytes(b""), "empty scan"),
        (lambda d: (d / "labels/000000.label").write_bytes(b"\0" * 8), "2 labels for 100 points"),
        (lambda d: (d / "labels/000000.label").write_bytes(b"\0" * 6), "not a multiple of 4 B"),
        (lambda d: (d / "labels/000000.label").unlink(), "label file is missing"),
        (
            lambda d: np.full(100, 77, np.uint32).tofile(d / "labels/000000.label"),
            "unknown semantickitti label ids: 77",
        ),
        (lambda d: np.full((100, 4), np.nan, np.float32).tofile(d / "velodyne/000000.bin"), "100 points have NaN"),
    ],
)
def test_corrupt_files_raise_data_error_naming_the_file(tmp_path, rng, corrupt, message):
    kitti_tree(tmp_path, rng, frames=(("00", 0),))
    corrupt(tmp_path / "sequences/00")
    with pytest.raises(DataError, match=message) as err:
        SemanticKITTI(tmp_path, "train")[0]
    assert "sequences/00/" in err.value.path


def test_missing_tree_and_unknown_split_are_clear(tmp_path):
    with pytest.raises(DataError, match="missing folder sequences/"):
        SemanticKITTI(tmp_path / "nowhere")
    (tmp_path / "sequences").mkdir()
    with pytest.raises(DataError, match="pass the folder above"):
        SemanticKITTI(tmp_path / "sequences")
    with pytest.raises(DataError, match="no semantickitti scans found for split val"):
        SemanticKITTI(tmp_path, "val")
    with pytest.raises(StfbenchError, match="unknown SemanticKITTI split 'dev'"):
        SemanticKITTI(tmp_path, "dev")


def test_scan_rejects_inconsistent_arrays():
    pts = np.zeros((3, 4), np.float32)
    with pytest.raises(StfbenchError, match=r"labels must have shape \(3,\)"):
        Scan(pts, labels=np.zeros(2, np.uint8))
    with pytest.raises(StfbenchError, match="float32 \\(N, 4\\)"):
        Scan(np.zeros((3, 5), np.float32))
    with pytest.raises(StfbenchError, match="train ids must be 0..18"):
        Scan(pts, labels=np.array([0, 19, 255], np.uint8))


def test_subset_keeps_every_array_aligned(rng):
    scan = random_scan(rng, 20, "00/000000", KITTI_IDS, ring=True, instance=True)
    scan = Scan(scan.points, get_label_map("semantickitti").apply(scan.raw_labels), scan.raw_labels, scan.ring,
                scan.instance, None, scan.scan_id)  # fmt: skip
    keep = scan.points[:, 0] > 0
    sub = scan.subset(keep)
    for name in ("points", "labels", "raw_labels", "ring", "instance"):
        np.testing.assert_array_equal(getattr(sub, name), getattr(scan, name)[keep])


def test_points_with_bad_coordinates_are_counted_once_each(tmp_path):
    """A point is non-finite when any of x, y, z is; it is far when its largest |coordinate| passes
    MAX_RANGE_M and it is finite. NaN, infinity and a far value in one point count as one bad point."""
    from stfbench.formats import MAX_RANGE_M, load_points

    points = np.zeros((6, 4), np.float32)
    points[0, 0] = np.nan
    points[1, 2] = -np.inf
    points[2, 1], points[2, 2] = np.nan, 2 * MAX_RANGE_M  # NaN wins: counted as not finite, not as far
    points[3, 0] = -3 * MAX_RANGE_M
    points[4, 2] = 1.5 * MAX_RANGE_M
    points[5, 3] = np.nan  # intensity
    path = tmp_path / "bad.bin"
    points.tofile(path)
    read, problems = load_points(path, 4)
    assert read.shape == (6, 4)
    assert problems == [
        "3 points have NaN or infinite coordinates",
        f"2 points have a coordinate beyond {MAX_RANGE_M:g} m from the sensor (up to {3 * MAX_RANGE_M:.3g} m): "
        "corrupt coordinates?",
        "NaN or infinite intensity",
    ]
    points[:] = 1.0
    points.tofile(path)
    assert load_points(path, 4)[1] == []
