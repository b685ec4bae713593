"""The scene grammar: every class, SemanticKITTI-like class balance, varied layouts, seeded."""

from __future__ import annotations

import numpy as np
import pytest

from stfbench.engine.presets import get_preset
from stfbench.errors import StfbenchError
from stfbench.synth.raycast import sweep
from stfbench.synth.scene import LAYOUTS, STYLES, make_scene
from stfbench.synth.sensors import get_sensor
from stfbench.synth.worlds import SPLIT_OFFSET, simulate
from stfbench.taxonomy import CLASS_NAMES, NUM_CLASSES, get_label_map

# SemanticKITTI class frequencies in % of all points (weather.md 4.1): the eight largest
KITTI_TOP8 = {"vegetation": 26.7, "road": 19.9, "sidewalk": 14.4, "building": 13.3, "terrain": 7.8,
              "fence": 7.2, "car": 4.26, "parking": 1.47}  # fmt: skip


@pytest.fixture(scope="module")
def kitti_split():
    """A 24-scan KITTI-like split, as `stfbench synth semantickitti` makes it."""
    kitti = get_label_map("semantickitti")
    sweeps = [simulate("semantickitti", 0, k)[0] for k in range(24)]
    return np.concatenate([kitti.apply(s.raw) for s in sweeps])


def test_all_19_classes_appear_across_a_split(kitti_split):
    present = np.bincount(kitti_split, minlength=256)[:NUM_CLASSES]
    missing = [CLASS_NAMES[c] for c in range(NUM_CLASSES) if present[c] == 0]
    assert not missing


def test_eight_largest_classes_within_a_factor_of_two_of_semantickitti(kitti_split):
    share = 100 * np.bincount(kitti_split, minlength=256) / len(kitti_split)
    for name, ref in KITTI_TOP8.items():
        ratio = share[CLASS_NAMES.index(name)] / ref
        assert 0.5 <= ratio <= 2.0, (name, round(share[CLASS_NAMES.index(name)], 2), ref)


def _class_points(domain: str, scans: int) -> np.ndarray:
    kitti = get_label_map("semantickitti")
    counts = np.zeros(256, np.int64)
    for j in range(scans):
        counts += np.bincount(kitti.apply(simulate(domain, 0, SPLIT_OFFSET["val"] + j)[0].raw), minlength=256)
    return counts[:NUM_CLASSES]


@pytest.mark.parametrize(("domain", "role"), [("semantickitti", "source_val_scans"), ("semanticstf", "target_scans")])
def test_the_cpu_presets_evaluation_splits_hold_2000_points_of_every_class(domain, role):
    """Issue #12: the held-out source scans and the clear target of the committed study are large enough
    that no class's IoU rests on a few hundred points (seed 0, the study's data seed)."""
    counts = _class_points(domain, getattr(get_preset("cpu"), role))
    short = {CLASS_NAMES[c]: int(n) for c, n in enumerate(counts) if n < 2000}
    assert not short


def test_scenes_differ_in_layout_and_content():
    rng = np.random.default_rng(0)
    scenes = [make_scene(rng, "stf") for _ in range(30)]
    assert {s.layout for s in scenes} == set(LAYOUTS)
    sizes = [len(s.prims) for s in scenes]
    assert len(set(sizes)) > 20 and np.median(sizes) >= 150
    cars = [sum(p.kind in (10, 252) for p in s.prims) for s in scenes]
    assert max(cars) > min(cars) + 5


@pytest.mark.parametrize("layout", LAYOUTS)
def test_every_layout_builds_a_street(layout):
    scene = make_scene(np.random.default_rng(3), "kitti", layout)
    kinds = {p.kind for p in scene.prims} | {g.kind for g in scene.ground}
    assert {40, 70}.issubset(kinds)  # road and vegetation everywhere
    assert len(scene) >= 100


def test_same_seed_same_scene_and_no_global_state():
    a = make_scene(np.random.default_rng(5), "stf")
    np.random.seed(123)  # noqa: NPY002 - the global stream must not matter
    b = make_scene(np.random.default_rng(5), "stf")
    assert a.prims == b.prims and a.ground == b.ground


def test_nothing_sits_on_the_ego_vehicle():
    for k in range(10):
        s, _ = simulate("semantickitti", 1, k)
        r = np.linalg.norm(s.points[:, :3], axis=1)
        assert r.min() >= 2.4
        # no object hides a whole column block next to the sensor: most rays below the horizon return
        assert len(s.points) > 80_000


def test_styles_differ():
    syn, kitti = STYLES["synlidar"], STYLES["kitti"]
    assert syn.road_scale > kitti.road_scale and not syn.foliage and syn.per_class_materials
    s = sweep(make_scene(np.random.default_rng(1), "synlidar"), get_sensor("synlidar"), np.random.default_rng(1))
    assert len(s.points) > 150_000


def test_bad_style_or_layout():
    with pytest.raises(StfbenchError, match="unknown scene style 'city'"):
        make_scene(np.random.default_rng(0), "city")
    with pytest.raises(StfbenchError, match="unknown layout 'roundabout'"):
        make_scene(np.random.default_rng(0), "kitti", "roundabout")
