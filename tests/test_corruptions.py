"""Robo3D's eight corruptions (issue #16): each does what its name says, at every severity, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from stfbench.corruptions import CORRUPTIONS, SEVERITIES, UNLABELLED, VEHICLES, rings
from stfbench.errors import StfbenchError
from stfbench.geometry import beam_rows, stored_rings
from stfbench.scan import Scan
from stfbench.synth.worlds import simulate
from stfbench.taxonomy import CLASS_NAMES, IGNORE, get_label_map


@pytest.fixture(scope="module")
def scan() -> Scan:
    s, _ = simulate("semantickitti", 0, 3)
    raw = s.raw.astype(np.uint32)
    return Scan(s.points, get_label_map("semantickitti").apply(raw), raw, s.ring, s.instance, scan_id="08/000003")


def corrupt(name, scan, severity="moderate", seed=0) -> Scan:
    return CORRUPTIONS[name](scan, severity, np.random.default_rng(seed))


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_every_corruption_is_seeded_labels_what_it_makes_ignored_and_grows_with_severity(scan, name):
    out = {sev: corrupt(name, scan, sev) for sev in SEVERITIES}
    again = corrupt(name, scan, "moderate")
    assert np.array_equal(out["moderate"].points, again.points) and np.array_equal(out["moderate"].labels, again.labels)
    for s in out.values():
        assert len(s.labels) == len(s) == len(s.raw_labels) == len(s.ring)
    effect = [_changed(scan, s) for s in out.values()]  # points removed, moved or added (not dimmed)
    assert effect[2] > 0 and (name == "snow" or effect[0] <= effect[1] <= effect[2]), effect
    # (snow's range noise moves every point at every level; a light water film only dims, drops nothing)


@pytest.mark.parametrize("name", ["fog", "crosstalk", "wet_ground", "beam_missing", "incomplete_echo", "cross_sensor"])
def test_a_point_a_corruption_makes_is_ignored_and_every_other_keeps_its_label(scan, name):
    """Fog clutter and crosstalk echoes are new points: raw id 0, ignored in training and scoring. A point
    that stays where it was keeps its label. (Motion blur and snow's range noise move every point.)"""
    out = corrupt(name, scan, "heavy")
    before = dict(zip(_rows(scan.points[:, :3]), scan.labels.tolist(), strict=True))
    made = [k for k, row in enumerate(_rows(out.points[:, :3])) if row not in before]
    assert (len(made) > 0) == (name in ("fog", "crosstalk"))
    assert all(out.labels[k] == IGNORE and out.raw_labels[k] == UNLABELLED for k in made)
    assert all(out.labels[k] == before[row] for k, row in enumerate(_rows(out.points[:, :3])) if row in before)


def _changed(before: Scan, after: Scan) -> int:
    rows = lambda s: np.ascontiguousarray(s.points[:, :3]).view(np.dtype((np.void, 12))).ravel()  # noqa: E731
    unchanged = int(np.isin(rows(after), rows(before)).sum())
    return (len(before) - unchanged) + (len(after) - unchanged)


def test_a_scan_without_a_ring_column_gets_its_rings_from_its_storage_order(scan):
    # a SemanticKITTI .bin keeps no ring: KITTI's files, and stfbench's synthetic ones, are stored ring by ring
    read = Scan(scan.points, scan.labels, scan.raw_labels, scan_id=scan.scan_id)
    assert np.array_equal(rings(read), scan.ring)  # every point's own laser, not an elevation bin
    assert np.array_equal(stored_rings(scan.xyz[::-1]), 63 - scan.ring[::-1])  # stored the other way round
    shuffled = np.random.default_rng(0).permutation(len(scan))
    assert stored_rings(scan.xyz[shuffled]) is None  # no ring order: the elevation bins, an approximation
    assert np.array_equal(rings(Scan(scan.points[shuffled], scan_id="x")), beam_rows(scan.xyz[shuffled], 64))


def test_beam_missing_removes_whole_rings_of_the_inner_ones(scan):
    out = corrupt("beam_missing", scan, "heavy")
    before, after = set(np.unique(rings(scan))), set(np.unique(rings(out)))
    gone = before - after
    assert 0 < len(gone) <= 48 and all(4 <= r <= 58 for r in gone)
    kept = np.isin(rings(scan), list(after))
    assert kept.sum() == len(out)  # every point of a kept ring is kept


def test_crosstalk_adds_displaced_echoes_labelled_ignore(scan):
    out = corrupt("crosstalk", scan, "heavy")
    n = int(round(0.010 * len(scan)))
    assert len(out) == len(scan) + n and np.array_equal(out.points[: len(scan)], scan.points)
    assert np.all(out.labels[len(scan) :] == IGNORE) and np.all(out.raw_labels[len(scan) :] == UNLABELLED)
    moved = CORRUPTIONS["crosstalk"].apply(scan, 0.010, np.random.default_rng(0), replace=True)  # Robo3D's variant
    changed = np.any(moved.points[:, :3] != scan.points[:, :3], axis=1)
    assert changed.sum() == n and np.all(moved.raw_labels[changed] == UNLABELLED)
    shift = (moved.points[changed, :3] - scan.points[changed, :3]).astype(np.float64)
    assert shift.std(0) == pytest.approx([3.0] * 3, rel=0.1) and np.abs(shift.mean(0)).max() < 0.5  # N(0, 3^2) m


def test_incomplete_echo_removes_only_the_darkest_returns_of_vehicles(scan):
    out = corrupt("incomplete_echo", scan, "light")
    vehicles = [CLASS_NAMES.index(name) for name in VEHICLES]
    assert [CLASS_NAMES[c] for c in vehicles] == ["car", "bicycle", "motorcycle", "truck", "other-vehicle"]
    vehicle = np.isin(scan.labels, vehicles)  # parked and moving raw ids alike; a bicyclist is a person
    assert np.array_equal(out.points[~np.isin(out.labels, vehicles)], scan.points[~vehicle])
    checked = 0
    for cls in vehicles:
        before, after = scan.points[scan.labels == cls, 3], out.points[out.labels == cls, 3]
        if len(before) > 10:
            assert len(after) == len(before) - round(0.75 * len(before))
            assert after.min() >= np.sort(before)[round(0.75 * len(before)) - 1]  # the dark ones went
            checked += 1
    assert checked >= 1  # the scan holds vehicles enough that the rule is tried


def test_motion_blur_shifts_the_scan_and_jitters_each_point_by_the_stated_amount(scan):
    sigma = 0.30
    out = corrupt("motion_blur", scan, "heavy")
    d = (out.points[:, :3] - scan.points[:, :3]).astype(np.float64)
    shift = d.mean(0)
    assert np.abs(shift).max() < 4 * sigma and np.abs(shift).max() > 0
    assert d[:, :2].std(0) == pytest.approx([0.1 * sigma] * 2, rel=0.05)
    assert d[:, 2].std() == pytest.approx(0.05 * sigma, rel=0.05)
    bound = 3 * np.array([0.1, 0.1, 0.05]) * sigma * 1.01  # clipped at 3 sd per axis (shift estimated from the mean)
    assert np.all(np.abs(d - shift).max(0) <= bound)


def test_cross_sensor_is_a_sparser_sensor(scan):
    for severity, drop in CORRUPTIONS["cross_sensor"].levels.items():
        out = corrupt("cross_sensor", scan, severity)
        kept = set(range(64)) - set(drop.tolist())
        assert set(np.unique(rings(out)).tolist()) == kept and len(kept) == {"light": 48, "moderate": 32, "heavy": 16}[
            severity]  # fmt: skip
        assert len(out) == (np.isin(scan.ring, list(kept)).sum() + 1) // 2  # then every second point


def test_fog_snow_and_wet_ground_use_stfbenchs_physics(scan):
    fog = corrupt("fog", scan, "heavy")
    r = np.linalg.norm(fog.points[:, :3], axis=1)
    assert (fog.labels == IGNORE).sum() > (scan.labels == IGNORE).sum() and np.median(r) < np.median(
        np.linalg.norm(scan.points[:, :3], axis=1))  # fmt: skip
    snow = corrupt("snow", scan, "heavy")
    assert (snow.raw_labels == UNLABELLED).sum() > (scan.raw_labels == UNLABELLED).sum()


def test_wet_ground_darkens_the_ground_and_its_noise_floor_takes_the_faint_far_returns(scan):
    """Robo3D's wet ground (weather.md 2.1d): the water film dims ground returns, never brightens them,
    and a ground return below ``floor`` times the scan's faintest clear ground return at its range is
    lost; nothing that is not ground changes. Without the floor (the sensor's own threshold alone) the
    heavy film takes almost nothing."""
    from stfbench.corruptions import wet_ground

    ground = np.isin(scan.raw_labels, (40, 44, 48, 49, 60))
    for severity in SEVERITIES:
        wet = corrupt("wet_ground", scan, severity)
        wet_ground_mask = np.isin(wet.raw_labels, (40, 44, 48, 49, 60))
        assert np.array_equal(wet.points[~wet_ground_mask], scan.points[~ground])  # the rest as it was
        kept = _rows(scan.points[ground, :3])
        at = {row: k for k, row in enumerate(kept)}
        before = scan.points[ground][[at[row] for row in _rows(wet.points[wet_ground_mask, :3])]]
        assert np.all(wet.points[wet_ground_mask, 3] <= before[:, 3])  # dimmed or unchanged, never brighter
        assert np.median(wet.points[wet_ground_mask, 3] / np.maximum(before[:, 3], 1e-9)) < 1
    heavy = corrupt("wet_ground", scan, "heavy")
    lost_ground = ground.sum() - np.isin(heavy.raw_labels, (40, 44, 48, 49, 60)).sum()
    assert lost_ground > 0.01 * ground.sum()
    r = np.linalg.norm(scan.points[:, :3], axis=1)
    survived = np.isin(_rows(scan.points[:, :3]), _rows(heavy.points[:, :3]))
    assert np.median(r[ground & ~survived]) > np.median(r[ground & survived])  # far returns go first
    sensor_only = wet_ground(scan, (1.2, 0.0), np.random.default_rng(0))
    assert ground.sum() - np.isin(sensor_only.raw_labels, (40, 44, 48, 49, 60)).sum() < lost_ground / 10


def _rows(xyz: np.ndarray) -> list[bytes]:
    return [row.tobytes() for row in np.ascontiguousarray(xyz, np.float32)]


def test_bad_severity_or_an_unlabelled_scan_is_refused(scan):
    with pytest.raises(StfbenchError, match="severity 'extreme' of fog: expected one of light, moderate, heavy"):
        corrupt("fog", scan, "extreme")
    with pytest.raises(StfbenchError, match="needs the scan's raw labels"):
        corrupt("fog", Scan(scan.points, scan_id="x"))


def test_the_corrupted_tree_is_a_semantickitti_tree_per_corruption_and_severity(tmp_path, scan):
    from stfbench.corruptions import open_tree, write_tree
    from stfbench.datasets import SemanticKITTI

    other = Scan(scan.points[::-1].copy(), scan.labels[::-1].copy(), scan.raw_labels[::-1].copy(),
                 scan.ring[::-1].copy(), scan.instance[::-1].copy(), scan_id="08/000100")  # fmt: skip
    out = write_tree([scan, other], tmp_path / "kitti-c", corruptions=["beam_missing", "crosstalk"],
                     severities=["light", "heavy"], source="synthetic-kitti")  # fmt: skip
    assert sorted(p.name for p in out.iterdir()) == ["beam_missing", "clean", "corruptions.json", "crosstalk"]
    assert sorted(p.name for p in (out / "crosstalk").iterdir()) == ["heavy", "light"]
    level = SemanticKITTI(out / "crosstalk" / "heavy", "val")  # any SemanticKITTI reader reads a level
    assert level.ids == ("08/000000", "08/000001") and len(level[0]) == len(scan) + round(0.01 * len(scan))
    assert (level[0].labels == IGNORE).sum() >= round(0.01 * len(scan))
    clean = SemanticKITTI(out / "clean", "val")[0]
    assert np.array_equal(clean.points, scan.points) and np.array_equal(clean.labels, scan.labels)
    tree = open_tree(out)
    assert tree.levels == [("beam_missing", "light"), ("beam_missing", "heavy"), ("crosstalk", "light"),
                           ("crosstalk", "heavy")] and tree.manifest["scans"] == ["08/000003", "08/000100"]  # fmt: skip
    # each scan, corruption and severity has its own stream: the same level whatever is written beside it
    alone = write_tree([scan, other], tmp_path / "alone", corruptions=["crosstalk"], severities=["heavy"])
    assert np.array_equal(SemanticKITTI(alone / "crosstalk" / "heavy", "val")[1].points, level[1].points)
    assert not np.array_equal(level[0].points[len(scan) :], CORRUPTIONS["crosstalk"](scan, "heavy",
                              np.random.default_rng(0)).points[len(scan) :])  # fmt: skip
    with pytest.raises(StfbenchError, match="not empty"):
        write_tree([scan], out, corruptions=["fog"])
    assert open_tree(out).levels == tree.levels  # the refused write left the tree as it was


def test_a_folder_that_is_not_a_corrupted_tree_is_named(tmp_path):
    from stfbench.corruptions import open_tree

    with pytest.raises(StfbenchError, match=f"{tmp_path}: not a corrupted tree .no corruptions.json"):
        open_tree(tmp_path)
    (tmp_path / "corruptions.json").write_text("{")
    with pytest.raises(StfbenchError, match="corruptions.json: cannot be read as a manifest"):
        open_tree(tmp_path)


def test_the_tree_digest_is_its_contents_not_its_name_or_code(tmp_path, scan):
    from stfbench.corruptions import open_tree, write_tree
    from stfbench.robustness import tree_digest

    a = open_tree(write_tree([scan], tmp_path / "a", corruptions=["motion_blur"], severities=["light"]))
    b = open_tree(write_tree([scan], tmp_path / "b", corruptions=["motion_blur"], severities=["light"], name="x"))
    assert a.manifest["name"] != b.manifest["name"] and tree_digest(a) == tree_digest(b)
    label = tmp_path / "b/motion_blur/light/sequences/08/labels/000000.label"
    raw = np.fromfile(label, np.uint32)
    raw[0] ^= 1
    raw.tofile(label)
    assert tree_digest(open_tree(tmp_path / "b")) != tree_digest(a)
