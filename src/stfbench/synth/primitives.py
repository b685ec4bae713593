"""Analytic shapes for ray casting: oriented boxes, vertical cylinders, ellipsoids, and ground patches.

Each shape knows its bounds (for azimuth and elevation culling) and intersects a batch of rays from one
origin: ``distance(o, d)`` is the ray parameter of the first hit (``inf`` for a miss; rays are unit
vectors, so it is the range) and ``incidence(o, d, t)`` the cosine of the incidence angle ``|n . d|``
at those hits, computed only for the rays that won the z-buffer.

Every primitive carries its SemanticKITTI raw label id (``kind``), a reflectivity ``rho`` at 905 nm,
an instance id (0 for stuff) and a ``porosity``: the chance that a ray passes through (foliage), with
hits spread up to ``depth_jitter`` metres behind the surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import portable as pm


@dataclass(frozen=True)
class Primitive:
    kind: int
    rho: float
    instance: int = 0
    porosity: float = 0.0
    depth_jitter: float = 0.0

    def bounds(self) -> tuple[float, float, float, float, float]:
        """``(cx, cy, radius, z0, z1)``: a vertical cylinder that contains the shape."""
        raise NotImplementedError

    def distance(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def incidence(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True)
class Box(Primitive):
    """A box with centre ``(cx, cy, cz)``, half sizes ``(hx, hy, hz)``, rotated by ``yaw`` about z."""

    cx: float = 0.0
    cy: float = 0.0
    cz: float = 0.0
    hx: float = 0.5
    hy: float = 0.5
    hz: float = 0.5
    yaw: float = 0.0

    def bounds(self):
        return self.cx, self.cy, pm.hypot(self.hx, self.hy), self.cz - self.hz, self.cz + self.hz

    def _local(self, o, d):
        s, c = (np.float32(v) for v in pm.sincos(self.yaw))
        px, py, pz = o[0] - self.cx, o[1] - self.cy, o[2] - self.cz
        origin = (c * px + s * py, -s * px + c * py, pz)
        return origin, (c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2])

    def distance(self, o, d):
        (ox, oy, oz), (dx, dy, dz) = self._local(o, d)
        with np.errstate(divide="ignore", invalid="ignore"):
            tmin = np.zeros(len(d), np.float32)
            tmax = np.full(len(d), np.inf, np.float32)
            for oa, da, ha in ((ox, dx, self.hx), (oy, dy, self.hy), (oz, dz, self.hz)):
                inv = 1.0 / da
                t1, t2 = (-ha - oa) * inv, (ha - oa) * inv
                np.maximum(tmin, np.minimum(t1, t2), out=tmin)
                np.minimum(tmax, np.maximum(t1, t2), out=tmax)
        return np.where((tmin <= tmax) & (tmin > 0), tmin, np.inf)

    def incidence(self, o, d, t):
        (ox, oy, oz), (dx, dy, dz) = self._local(o, d)
        # the face hit is the one whose slab the hit point is on: largest |coordinate| / half size
        q = np.stack([np.abs(ox + t * dx) / self.hx, np.abs(oy + t * dy) / self.hy, np.abs(oz + t * dz) / self.hz])
        face = np.argmax(q, axis=0)
        return np.abs(np.choose(face, (dx, dy, dz)))


@dataclass(frozen=True)
class Cylinder(Primitive):
    """A vertical cylinder of radius ``r`` around ``(cx, cy)`` from ``z0`` to ``z1`` (no caps)."""

    cx: float = 0.0
    cy: float = 0.0
    r: float = 0.1
    z0: float = 0.0
    z1: float = 1.0

    def bounds(self):
        return self.cx, self.cy, self.r, self.z0, self.z1

    def distance(self, o, d):
        px, py = o[0] - self.cx, o[1] - self.cy
        dx, dy = d[:, 0], d[:, 1]
        a = dx * dx + dy * dy
        b = px * dx + py * dy  # half of the usual b
        disc = b * b - a * (px * px + py * py - self.r * self.r)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / a
        z = o[2] + t * d[:, 2]
        return np.where((disc > 0) & (t > 0) & (z >= self.z0) & (z <= self.z1), t, np.inf)

    def incidence(self, o, d, t):
        px, py = o[0] - self.cx, o[1] - self.cy
        return np.abs((px + t * d[:, 0]) * d[:, 0] + (py + t * d[:, 1]) * d[:, 1]) / self.r


@dataclass(frozen=True)
class Ellipsoid(Primitive):
    """An axis-aligned ellipsoid with centre ``(cx, cy, cz)`` and semi-axes ``(a, b, c)``."""

    cx: float = 0.0
    cy: float = 0.0
    cz: float = 0.0
    a: float = 1.0
    b: float = 1.0
    c: float = 1.0

    def bounds(self):
        return self.cx, self.cy, max(self.a, self.b), self.cz - self.c, self.cz + self.c

    def _scaled(self, o):
        inv = np.array([1 / self.a, 1 / self.b, 1 / self.c], dtype=np.float32)
        return (np.asarray(o, np.float32) - np.array([self.cx, self.cy, self.cz], np.float32)) * inv, inv

    def distance(self, o, d):
        p, inv = self._scaled(o)
        q = d * inv
        a = (q * q).sum(axis=1)
        b = q[:, 0] * p[0] + q[:, 1] * p[1] + q[:, 2] * p[2]  # not q @ p: BLAS picks its kernel by CPU
        disc = b * b - a * (float(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) - 1.0)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / a
        return np.where((disc > 0) & (t > 0), t, np.inf)

    def incidence(self, o, d, t):
        p, inv = self._scaled(o)
        normal = (p + t[:, None] * (d * inv)) * inv  # gradient of the implicit function, up to a factor
        return np.abs((normal * d).sum(axis=1)) / pm.norm3(normal)


@dataclass(frozen=True)
class GroundPatch:
    """A rectangle ``[x0, x1] x [y0, y1]`` of the ground plane z = 0 with one label and reflectivity.

    With ``period > 0`` only the stripes where ``(coordinate along axis - start) mod period < duty`` belong
    to the patch (dashed lane markings).
    """

    x0: float
    x1: float
    y0: float
    y1: float
    kind: int
    rho: float
    period: float = 0.0
    duty: float = 0.0
    axis: int = 0

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        inside = (x >= self.x0) & (x <= self.x1) & (y >= self.y0) & (y <= self.y1)
        if self.period:
            along, start = (x, self.x0) if self.axis == 0 else (y, self.y0)
            inside &= np.mod(along - start, self.period) < self.duty
        return inside
