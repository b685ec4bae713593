"""Vectorised analytic ray casting of a :class:`~stfbench.synth.scene.Scene` by a :class:`Sensor`.

The sensor sits at ``(0, 0, mount_height)`` in the scene's world frame. The ground plane is cast for
every downward ray at once; each primitive is then tested only against the rays of its azimuth window
(columns) and elevation window (rows), read from its bounding cylinder, and a z-buffer keeps the
nearest hit per ray (weather.md 5.1: culling makes this ~30 times faster than testing every ray).

:func:`sweep` turns the hits into a measured scan: detection threshold, random ray drop, range noise
and intensity (the sensor's model), in the sensor frame, one laser after the other, plus the rays that
returned nothing (for weather models that put particles into empty beams).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import portable as pm
from .scene import Scene
from .sensors import P_MIN, Sensor

_MARGIN_EL = np.radians(0.6)


@dataclass
class Hits:
    """Nearest hit per ray, ``(rows, columns)`` arrays; ``depth = inf`` where a ray hit nothing."""

    depth: np.ndarray
    kind: np.ndarray  # SemanticKITTI raw id, 0 where nothing was hit
    rho: np.ndarray
    cos: np.ndarray
    instance: np.ndarray


@dataclass
class Sweep:
    """A measured scan in the sensor frame, in firing order (laser by laser, azimuth within a laser)."""

    points: np.ndarray  # float32 (N, 4): x, y, z, intensity in [0, 1]
    raw: np.ndarray  # uint16 SemanticKITTI raw ids
    ring: np.ndarray  # uint8 laser index
    instance: np.ndarray  # uint16
    sky: np.ndarray  # float32 (M, 3) unit directions of rays without a return
    sky_ring: np.ndarray  # uint8 (M,)


def cast(scene: Scene, sensor: Sensor, rng: np.random.Generator) -> Hits:
    d = sensor.directions
    rows, cols = d.shape[:2]
    h = np.float32(sensor.mount_height)
    origin = np.array([0.0, 0.0, sensor.mount_height], np.float32)
    depth = np.full((rows, cols), np.inf, np.float32)
    kind = np.zeros((rows, cols), np.uint16)
    rho = np.zeros((rows, cols), np.float32)
    cos = np.zeros((rows, cols), np.float32)
    instance = np.zeros((rows, cols), np.uint16)

    # ground plane z = 0 for the rays pointing down, labelled by the patches painted on it
    el = sensor.elevations
    down = int(np.searchsorted(-el, 0.0))  # rows [down:] point below the horizon
    dz = d[down:, :, 2]
    t = h / -dz
    depth[down:], cos[down:] = t, -dz
    kind[down:], rho[down:] = _paint_ground(scene, t * d[down:, :, 0], t * d[down:, :, 1])

    for prim, r0, r1, c0, c1 in zip(scene.prims, *_windows(scene, sensor), strict=True):
        if r1 <= r0:
            continue
        # a window that crosses the 0/360 seam is gathered with an index array, others as a view
        col = slice(c0, c1) if 0 <= c0 and c1 <= cols else np.arange(c0, c1) % cols
        sub = d[r0:r1, col].reshape(-1, 3)
        t = prim.distance(origin, sub)
        if prim.porosity or prim.depth_jitter:
            t = _foliage(t, prim, rng)
        t = t.reshape(r1 - r0, -1)
        closer = t < depth[r0:r1, col]
        if not closer.any():
            continue
        depth[r0:r1, col] = np.where(closer, t, depth[r0:r1, col])
        rr, cc = np.nonzero(closer)
        rr += r0
        cc = (cc + c0) % cols
        kind[rr, cc] = prim.kind
        rho[rr, cc] = prim.rho
        instance[rr, cc] = prim.instance
        cos[rr, cc] = prim.incidence(origin, d[rr, cc], depth[rr, cc])
    return Hits(depth, kind, rho, cos, instance)


def _windows(scene: Scene, sensor: Sensor) -> tuple[list[int], list[int], list[int], list[int]]:
    """Each primitive's rows ``[r0, r1)`` and columns ``[c0, c1)`` (``c`` may pass the 0/360 seam) from its
    bounding cylinder: the azimuth ``phi`` of its centre +- ``asin(radius / dist)`` and two columns, the
    elevations of its top and bottom seen from its near or far side +- 0.6 degrees; all columns for a
    cylinder within 0.2 m of the sensor. All primitives at once: the same float64 operations, element by
    element, as one primitive at a time, so the same windows (``tests/test_synth_raycast.py`` compares)."""
    cols = sensor.directions.shape[1]
    step = 2 * np.pi / cols
    cx, cy, radius, z0, z1 = np.array([p.bounds() for p in scene.prims], np.float64).reshape(-1, 5).T
    dist = pm.hypot(cx, cy)
    around = dist <= radius + 0.2
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = pm.arctan2(cy, cx) % (2 * np.pi)
        half = pm.arcsin(np.minimum(1.0, np.where(around, 0.0, radius / dist))) + 2 * step
    c0 = np.where(around, 0, np.floor((phi - half) / step)).astype(np.int64)
    c1 = np.where(around, cols, np.ceil((phi + half) / step) + 1).astype(np.int64)
    near = np.where(around, 0.05, dist - radius)
    far = dist + radius
    top, bottom = z1 - sensor.mount_height, z0 - sensor.mount_height
    el_hi = pm.arctan2(top, np.where(top > 0, near, far)) + _MARGIN_EL
    el_lo = pm.arctan2(bottom, np.where(bottom < 0, near, far)) - _MARGIN_EL
    el = sensor.elevations
    r0, r1 = np.searchsorted(-el, -el_hi), np.searchsorted(-el, -el_lo)
    return r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist()


def _foliage(t: np.ndarray, prim, rng: np.random.Generator) -> np.ndarray:
    """Let a share ``porosity`` of the hits through and spread the rest over the foliage depth."""
    hit = np.flatnonzero(np.isfinite(t))
    if hit.size:
        u = rng.random(hit.size, dtype=np.float32)
        through = u < prim.porosity
        t[hit[through]] = np.inf
        kept = hit[~through]
        t[kept] += (u[~through] - prim.porosity) / (1 - prim.porosity) * prim.depth_jitter
    return t


_GRID = 0.2  # m, the raster of wide ground patches
_NARROW = 1.0  # patches narrower than this (lane markings) are tested exactly


def _paint_ground(scene: Scene, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Label and reflectivity of ground hits: wide patches via a raster of patch indices, narrow exactly."""
    kinds = np.array([scene.ground_kind] + [p.kind for p in scene.ground], np.uint16)
    rhos = np.array([scene.ground_rho] + [p.rho for p in scene.ground], np.float32)
    wide = [(k, p) for k, p in enumerate(scene.ground, 1) if min(p.x1 - p.x0, p.y1 - p.y0) >= _NARROW and not p.period]
    painted = {k for k, _ in wide}
    index = np.zeros(x.shape, np.uint16)
    if wide:
        lo_x = min(p.x0 for _, p in wide)
        lo_y = min(p.y0 for _, p in wide)
        nx = int(np.ceil((max(p.x1 for _, p in wide) - lo_x) / _GRID)) + 1
        ny = int(np.ceil((max(p.y1 for _, p in wide) - lo_y) / _GRID)) + 1
        raster = np.zeros((nx, ny), np.uint16)
        for k, p in wide:  # painted in order: later patches win
            raster[int((p.x0 - lo_x) / _GRID) : int(np.ceil((p.x1 - lo_x) / _GRID)),
                   int((p.y0 - lo_y) / _GRID) : int(np.ceil((p.y1 - lo_y) / _GRID))] = k  # fmt: skip
        ix = np.floor((x - lo_x) / _GRID).astype(np.int64)
        iy = np.floor((y - lo_y) / _GRID).astype(np.int64)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        index[inside] = raster[ix[inside], iy[inside]]
    for k, p in enumerate(scene.ground, 1):
        if k in painted:
            continue
        m = p.contains(x, y)
        later = index > k  # a wide patch painted after this one still wins
        index[m & ~later] = k
    return kinds[index], rhos[index]


def sweep(scene: Scene, sensor: Sensor, rng: np.random.Generator) -> Sweep:
    """Cast ``scene`` and measure it with ``sensor``'s noise, drop-out and intensity models."""
    hits = cast(scene, sensor, rng)
    d = sensor.directions
    r = hits.depth
    ok = np.isfinite(r) & (r >= sensor.min_range) & (r <= sensor.max_range)
    if sensor.detection:
        with np.errstate(invalid="ignore"):
            ok &= hits.rho * hits.cos / np.maximum(r, 1e-3) ** 2 >= P_MIN
    if sensor.ray_drop:
        ok &= rng.random(r.shape) >= sensor.ray_drop
    ring_grid = np.broadcast_to(np.arange(sensor.rows, dtype=np.uint8)[:, None], r.shape)
    rr = r[ok]
    if sensor.range_noise:
        rr = rr + rng.normal(0.0, sensor.range_noise, rr.shape).astype(np.float32)
    ring = ring_grid[ok]
    xyz = d[ok] * rr[:, None]
    intensity = sensor.intensity(hits.rho[ok], hits.cos[ok], rr, ring, rng)
    points = np.concatenate([xyz, intensity[:, None]], axis=1).astype(np.float32)
    return Sweep(points, hits.kind[ok], ring, hits.instance[ok], d[~ok], ring_grid[~ok])
