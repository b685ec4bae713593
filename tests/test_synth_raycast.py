"""Analytic ray casting: exact shapes, culling that changes nothing, and the three sensor models."""

from __future__ import annotations

import numpy as np
import pytest

from stfbench.errors import StfbenchError
from stfbench.synth import raycast
from stfbench.synth.primitives import Box, Cylinder, Ellipsoid, GroundPatch
from stfbench.synth.scene import BUILDING, CAR, POLE, ROAD, TERRAIN, VEGETATION, Scene, make_scene
from stfbench.synth.sensors import P_MIN, SENSORS, get_sensor

ORIGIN = np.array([0.0, 0.0, 1.7], np.float32)


def rays(n: int, rng) -> np.ndarray:
    d = rng.normal(size=(n, 3)).astype(np.float32)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def inside(shape, p: np.ndarray) -> np.ndarray:
    if isinstance(shape, Box):
        c, s = np.cos(shape.yaw), np.sin(shape.yaw)
        q = p - [shape.cx, shape.cy, shape.cz]
        x, y = c * q[..., 0] + s * q[..., 1], -s * q[..., 0] + c * q[..., 1]
        return (np.abs(x) <= shape.hx) & (np.abs(y) <= shape.hy) & (np.abs(q[..., 2]) <= shape.hz)
    if isinstance(shape, Cylinder):
        r = np.hypot(p[..., 0] - shape.cx, p[..., 1] - shape.cy)
        return (r <= shape.r) & (p[..., 2] >= shape.z0) & (p[..., 2] <= shape.z1)
    q = (p - [shape.cx, shape.cy, shape.cz]) / [shape.a, shape.b, shape.c]
    return (q**2).sum(-1) <= 1


SHAPES = [
    Box(CAR, 0.3, cx=6.0, cy=2.0, cz=1.0, hx=2.2, hy=0.9, hz=0.7, yaw=0.4),
    Cylinder(POLE, 0.3, cx=-4.0, cy=3.0, r=0.4, z0=0.0, z1=5.0),
    Ellipsoid(VEGETATION, 0.4, cx=3.0, cy=-5.0, cz=3.0, a=2.0, b=1.2, c=1.5),
]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: type(s).__name__)
def test_first_hit_is_on_the_surface_and_misses_never_enter(shape, rng):
    d = rays(5000, rng)
    t = shape.distance(ORIGIN, d)
    hit = np.isfinite(t)
    assert 20 < hit.sum() < len(d)
    # just before the hit the ray is outside, just after it inside: the first crossing
    before = ORIGIN + d[hit] * (t[hit, None] - 1e-3)
    after = ORIGIN + d[hit] * (t[hit, None] + 1e-3)
    assert not inside(shape, before).any()
    assert inside(shape, after).mean() > 0.99  # grazing hits can exit within a millimetre
    # a missing ray does not pass through the shape anywhere along 0..60 m
    march = ORIGIN + d[~hit][:, None, :] * np.linspace(0.01, 40, 1000)[None, :, None]
    assert not inside(shape, march).any()


def test_incidence_is_one_head_on_and_falls_with_the_angle():
    box = Box(BUILDING, 0.3, cx=10.0, cy=0.0, cz=1.7, hx=1.0, hy=5.0, hz=5.0)
    d = np.array([[1, 0, 0], [np.cos(0.5), np.sin(0.5), 0]], np.float32)
    t = box.distance(ORIGIN, d)
    np.testing.assert_allclose(t, [9.0, 9.0 / np.cos(0.5)], rtol=1e-5)
    np.testing.assert_allclose(box.incidence(ORIGIN, d, t), [1.0, np.cos(0.5)], rtol=1e-5)
    pole = Cylinder(POLE, 0.3, cx=5.0, cy=0.0, r=0.5, z0=0, z1=4)
    assert pole.incidence(ORIGIN, d[:1], pole.distance(ORIGIN, d[:1]))[0] == pytest.approx(1.0)


def test_dashed_ground_patch():
    dash = GroundPatch(0, 30, -0.1, 0.1, ROAD, 0.6, period=6.0, duty=3.0)
    x = np.array([1.0, 4.0, 7.0, 10.0, 31.0])
    assert dash.contains(x, np.zeros(5)).tolist() == [True, False, True, False, False]


def test_culling_changes_no_hit(rng, monkeypatch):
    """Casting with the azimuth/elevation windows gives the same image as testing every ray."""
    scene = make_scene(rng, "kitti", "junction")
    sensor = get_sensor("hdl64e")
    culled = raycast.cast(scene, sensor, np.random.default_rng(1))

    class Everywhere:  # wraps a primitive so that its bounding cylinder contains the sensor
        def __init__(self, p):
            self.p = p

        def __getattr__(self, name):
            return getattr(self.p, name)

        def bounds(self):
            return 0.0, 0.0, 1e4, -1e4, 1e4

    full = Scene(scene.layout, [Everywhere(p) for p in scene.prims], scene.ground, scene.ground_kind, scene.ground_rho)
    everything = raycast.cast(full, sensor, np.random.default_rng(1))
    solid = np.array([p.porosity == 0 and p.depth_jitter == 0 for p in scene.prims])
    assert solid.any()
    # porous surfaces (foliage, a bicycle's frame) draw random numbers per tested ray, so compare where
    # neither cast's winner is porous
    porous = [VEGETATION, *{p.kind for p in scene.prims if p.porosity > 0}]
    same = (culled.kind == everything.kind) | ~np.isin(culled.kind, porous)
    assert same.mean() > 0.97
    solid_px = ~np.isin(everything.kind, porous) & ~np.isin(culled.kind, porous)
    np.testing.assert_array_equal(culled.depth[solid_px], everything.depth[solid_px])
    np.testing.assert_array_equal(culled.kind[solid_px], everything.kind[solid_px])


def test_ground_is_where_the_plane_is(rng):
    scene = Scene("empty", ground=[GroundPatch(-50, 50, -3, 3, ROAD, 0.15)], ground_kind=TERRAIN, ground_rho=0.3)
    s = raycast.sweep(scene, get_sensor("synlidar"), rng)  # no noise
    np.testing.assert_allclose(s.points[:, 2], -1.9, atol=1e-4)
    assert set(np.unique(s.raw)) == {ROAD, TERRAIN}
    on_road = s.raw == ROAD
    assert (np.abs(s.points[on_road, 1]) <= 3.0 + 1e-3).all()
    assert len(s.sky) == 64 * 2880 - len(s.points)  # upper beams see nothing


# --- sensors -------------------------------------------------------------------------------------------


def test_hdl64e_beam_table_and_columns():
    s = get_sensor("hdl64e")
    el = np.asarray(s.elevations_deg)
    assert s.rows == 64 and s.columns == 2083
    np.testing.assert_allclose(np.diff(el[:32]), -1 / 3)
    np.testing.assert_allclose(np.diff(el[32:]), -0.5)
    assert el[0] == 2.0 and el[32] == pytest.approx(-8.83)
    assert np.abs(np.degrees(s.elevations) - el).max() < 0.15  # static calibration jitter, ~0.03 deg
    assert s.directions.shape == (64, 2083, 3)
    np.testing.assert_allclose(np.linalg.norm(s.directions, axis=2), 1.0, atol=1e-6)


def test_s3d_table_spans_stf_field_of_view():
    el = np.asarray(get_sensor("hdl64-s3d").elevations_deg)
    assert len(el) == 64 and (np.diff(el) < 0).all()
    assert el[0] == pytest.approx(1.87) and el[-1] == pytest.approx(-24.82)


def test_unknown_sensor():
    with pytest.raises(StfbenchError, match="unknown sensor 'vlp16'.*hdl64e"):
        get_sensor("vlp16")


@pytest.fixture(scope="module")
def kitti_like():
    rng = np.random.default_rng(7)
    sensor = get_sensor("hdl64e")
    return [raycast.sweep(make_scene(rng, "kitti"), sensor, rng) for _ in range(6)]


def test_kitti_like_range_and_remission_match_rangenet_statistics(kitti_like):
    r = np.concatenate([np.linalg.norm(s.points[:, :3], axis=1) for s in kitti_like])
    i = np.concatenate([s.points[:, 3] for s in kitti_like])
    for value, ref in ((r.mean(), 12.12), (r.std(), 12.32), (i.mean(), 0.21), (i.std(), 0.16)):
        assert abs(value - ref) <= 0.3 * ref, (value, ref)
    assert 0.0 <= i.min() and i.max() <= 1.0
    assert 90_000 < np.mean([len(s.points) for s in kitti_like]) < 130_000  # SemanticKITTI: ~120k


def test_kitti_like_range_limits_and_random_ray_drop(kitti_like):
    from dataclasses import replace

    s = kitti_like[0]
    r = np.linalg.norm(s.points[:, :3], axis=1)
    sensor = get_sensor("hdl64e")
    assert r.min() >= sensor.min_range - 0.1 and r.max() <= 120.5
    assert len(s.points) + len(s.sky) == 64 * 2083  # every ray either returns or is reported empty
    # the same scene without random ray drop returns about 1 / (1 - 0.07) times as many points
    scene = make_scene(np.random.default_rng(11), "kitti")
    kept = len(raycast.sweep(scene, sensor, np.random.default_rng(0)).points)
    every = len(raycast.sweep(scene, replace(sensor, ray_drop=0.0), np.random.default_rng(0)).points)
    assert kept / every == pytest.approx(1 - sensor.ray_drop, abs=0.01)


def test_synlidar_like_is_noise_free_dense_and_per_class(rng):
    sensor = SENSORS["synlidar"]
    s = raycast.sweep(make_scene(rng, "synlidar"), sensor, rng)
    assert len(s.points) > 150_000  # 2880 columns, every hit returned
    for kind in np.unique(s.raw):
        values = np.unique(s.points[s.raw == kind, 3])
        assert len(values) == 1, kind  # one intensity per class: a simulator's materials
    ground = np.isin(s.raw, [ROAD, TERRAIN])
    np.testing.assert_allclose(s.points[ground, 2], -sensor.mount_height, atol=1e-4)


def test_stf_like_intensity_is_8_bit_with_a_ring(rng):
    s = raycast.sweep(make_scene(rng, "stf"), get_sensor("hdl64-s3d"), rng)
    levels = s.points[:, 3] * 255
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-3)
    assert s.ring.max() <= 63 and len(np.unique(s.ring)) > 50
    # the ring is the laser, top beam first: mean elevation falls from ring to ring
    pitch = np.arcsin(s.points[:, 2] / np.linalg.norm(s.points[:, :3], axis=1))
    by_ring = [pitch[s.ring == k].mean() for k in range(64) if (s.ring == k).sum() > 20]
    assert np.all(np.diff(by_ring) < 0)


def test_detection_rule_drops_dark_far_surfaces(rng):
    wall = Scene("wall", [Box(BUILDING, 0.05, cx=60.0, cy=0.0, cz=5.0, hx=0.5, hy=30, hz=5)])
    bright = Scene("wall", [Box(BUILDING, 0.9, cx=60.0, cy=0.0, cz=5.0, hx=0.5, hy=30, hz=5)])
    sensor = get_sensor("hdl64e")
    dark_hits = (raycast.sweep(wall, sensor, rng).raw == BUILDING).sum()
    bright_hits = (raycast.sweep(bright, sensor, rng).raw == BUILDING).sum()
    assert 0.05 / 59.5**2 < P_MIN < 0.9 / 60.5**2  # the 5 % wall is below the threshold, the 90 % one above
    assert dark_hits == 0 and bright_hits > 1000


def _one_window(prim, sensor) -> tuple[int, int, int, int]:
    """One primitive's window as the ray caster computed it primitive by primitive, in Python floats."""
    from stfbench import portable as pm

    cols, el = sensor.directions.shape[1], sensor.elevations
    step = 2 * np.pi / cols
    cx, cy, radius, z0, z1 = prim.bounds()
    dist = pm.hypot(cx, cy)
    if dist <= radius + 0.2:
        c0, c1 = 0, cols
        near, far = 0.05, dist + radius
    else:
        phi = pm.arctan2(cy, cx) % (2 * np.pi)
        half = pm.arcsin(min(1.0, radius / dist)) + 2 * step
        c0, c1 = int(np.floor((phi - half) / step)), int(np.ceil((phi + half) / step)) + 1
        near, far = dist - radius, dist + radius
    top, bottom = z1 - sensor.mount_height, z0 - sensor.mount_height
    el_hi = pm.arctan2(top, near if top > 0 else far) + raycast._MARGIN_EL
    el_lo = pm.arctan2(bottom, near if bottom < 0 else far) - raycast._MARGIN_EL
    return int(np.searchsorted(-el, -el_hi)), int(np.searchsorted(-el, -el_lo)), c0, c1


@pytest.mark.parametrize("style, sensor", [("kitti", "hdl64e"), ("stf", "hdl64-s3d"), ("synlidar", "synlidar")])
def test_the_windows_of_all_primitives_at_once_are_each_primitives_own(style, sensor):
    """The culling windows are computed for all primitives in one array pass; they must be, to the
    column, what the same formulas give one primitive at a time (a world's bytes depend on them),
    including a cylinder around the sensor, one across the 0/360 seam and one wholly below it."""
    sensor = get_sensor(sensor)
    prims = [p for seed in range(3) for p in make_scene(np.random.default_rng(seed), style).prims]
    prims += [
        Cylinder(kind=POLE, rho=0.3, cx=0.1, cy=-0.1, r=0.3, z0=0.0, z1=3.0),  # the sensor stands in it
        Box(kind=CAR, rho=0.4, cx=8.0, cy=-0.01, cz=0.8, hx=2.0, hy=0.9, hz=0.8, yaw=0.3),  # across the seam
        Ellipsoid(kind=VEGETATION, rho=0.2, cx=-5.0, cy=2.0, cz=0.3, a=0.5, b=0.4, c=0.3),  # below the sensor
    ]
    scene = Scene("straight", prims)
    got = list(zip(*raycast._windows(scene, sensor), strict=True))
    assert got == [_one_window(p, sensor) for p in prims]
    assert any(c0 < 0 for _, _, c0, _ in got) and any(c1 - c0 == sensor.directions.shape[1] for *_, c0, c1 in got)
