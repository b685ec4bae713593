"""A seeded grammar of street scenes, in the world frame of the ego vehicle (ground z = 0, road along x).

A scene is a list of analytic primitives (boxes, cylinders, ellipsoids) and ground patches, each with a
SemanticKITTI raw label id. Four layouts: ``straight`` (a street with parking, sidewalks with curbs,
verges, fences and buildings), ``junction`` (the same crossed by a second street), ``residential``
(narrow road, houses set back behind gardens, hedges and fences, many trees) and ``open`` (a wide
road through fields: terrain, vegetation rows, guard rails, few distant buildings). Every street side
is built by one routine (:func:`_street_side`), run in a rotated frame for the crossing street.

Sizes follow ``shared/reference/weather.md`` 5.3: road half-width 3-7 m, parking strips 2.2-2.5 m,
sidewalks 2-4 m raised 0.12-0.18 m, building setbacks, heights 4-20 m, poles 3-8 m every 15-40 m,
trees with irregular crowns of several ellipsoids and foliage that lets some rays through, cars as
body and cabin boxes, trucks, buses and trailers, parked bicycles and motorcycles, persons, and
riders on their vehicles. Rider and vehicle are both labelled bicyclist (or motorcyclist), as
SemanticKITTI annotates riders [unverified; the dataset's annotation guide was not available].

The rare classes are commoner than on a real road, so that a few hundred scans teach every class and the
``cpu`` preset's 64 held-out scans and 96 clear-target scans hold at least 2,000 points of each (issue
#12, asserted in ``tests/test_synth_scene.py``): a third of the moving vehicles are trucks, buses or
motorcycles with riders, a few parking bays and a share of the parked two-wheelers hold motorcycles, and
most poles carry a sign. The large classes keep SemanticKITTI's shares within a factor of two (tested).

A :class:`SceneStyle` sets the layout mix and densities per domain: ``kitti`` (European residential
and city streets), ``synlidar`` (wider roads, more open space, CAD-perfect shapes: no foliage
porosity) and ``stf`` (mixed rural, highway and urban).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from .. import portable as pm
from ..errors import StfbenchError
from .primitives import Box, Cylinder, Ellipsoid, GroundPatch, Primitive

# SemanticKITTI raw ids used by the grammar.
CAR, BICYCLE, BUS, MOTORCYCLE, TRUCK, OTHER_VEHICLE = 10, 11, 13, 15, 18, 20
PERSON, BICYCLIST, MOTORCYCLIST = 30, 31, 32
ROAD, PARKING, SIDEWALK, OTHER_GROUND, LANE_MARKING = 40, 44, 48, 49, 60
BUILDING, FENCE, OTHER_STRUCTURE = 50, 51, 52
VEGETATION, TRUNK, TERRAIN, POLE, TRAFFIC_SIGN, OTHER_OBJECT = 70, 71, 72, 80, 81, 99
#: moving variants (SemanticKITTI 252-259) of the classes that move
MOVING = {CAR: 252, BICYCLIST: 253, PERSON: 254, MOTORCYCLIST: 255, BUS: 257, TRUCK: 258, OTHER_VEHICLE: 259}
STATIC = {moving: static for static, moving in MOVING.items()}

#: Nominal reflectivity ranges at 905 nm (weather.md 5.3; car paint is often dark).
REFLECTIVITY: Mapping[int, tuple[float, float]] = {
    CAR: (0.05, 0.6), BICYCLE: (0.15, 0.45), BUS: (0.3, 0.6), MOTORCYCLE: (0.1, 0.45), TRUCK: (0.2, 0.6),
    OTHER_VEHICLE: (0.2, 0.5), PERSON: (0.15, 0.45), BICYCLIST: (0.15, 0.45), MOTORCYCLIST: (0.1, 0.4),
    ROAD: (0.08, 0.2), PARKING: (0.1, 0.25), SIDEWALK: (0.15, 0.35), OTHER_GROUND: (0.1, 0.3),
    LANE_MARKING: (0.5, 0.7), BUILDING: (0.15, 0.45), FENCE: (0.15, 0.45), OTHER_STRUCTURE: (0.2, 0.5),
    VEGETATION: (0.3, 0.55), TRUNK: (0.2, 0.4), TERRAIN: (0.2, 0.45), POLE: (0.2, 0.5),
    TRAFFIC_SIGN: (0.8, 1.0), OTHER_OBJECT: (0.1, 0.5),
}  # fmt: skip

LAYOUTS = ("straight", "junction", "residential", "open")
HALF_LENGTH = 110.0  # metres of street modelled ahead and behind


@dataclass(frozen=True)
class SceneStyle:
    """Per-domain layout statistics."""

    name: str
    layouts: Mapping[str, float]  # layout -> weight
    road_scale: float = 1.0  # multiplies road half-widths
    cars_per_10m: float = 0.7  # parked-car density along parking frontage
    moving_vehicles: tuple[int, int] = (0, 3)
    tree_spacing: tuple[float, float] = (3.5, 8.0)
    foliage: bool = True  # porous, jittered foliage (real sensors); False: CAD-perfect shapes
    per_class_materials: bool = False  # every surface of a class has the class's mean reflectivity
    people: int = 2  # up to this many pedestrians per street side


STYLES: Mapping[str, SceneStyle] = {
    s.name: s
    for s in (
        SceneStyle("kitti", {"straight": 0.35, "junction": 0.25, "residential": 0.35, "open": 0.05}),
        SceneStyle(
            "synlidar",
            {"straight": 0.35, "junction": 0.3, "residential": 0.1, "open": 0.25},
            road_scale=1.3,
            cars_per_10m=0.7,
            tree_spacing=(10.0, 22.0),
            foliage=False,
            per_class_materials=True,
            people=6,
        ),
        SceneStyle(
            "stf", {"straight": 0.25, "junction": 0.15, "residential": 0.2, "open": 0.4}, moving_vehicles=(2, 7)
        ),
    )
}


@dataclass
class Scene:
    layout: str
    prims: list[Primitive] = field(default_factory=list)
    ground: list[GroundPatch] = field(default_factory=list)  # painted in order: later patches win
    ground_kind: int = TERRAIN
    ground_rho: float = 0.3

    def __len__(self) -> int:
        return len(self.prims) + len(self.ground)


class _Builder:
    """Adds primitives to a scene in a local frame: rotation by a multiple of 90 degrees, then a shift."""

    def __init__(self, rng: np.random.Generator, style: SceneStyle, scene: Scene):
        self.rng, self.style, self.scene = rng, style, scene
        self.quarter_turns, self.origin = 0, (0.0, 0.0)
        self._instance = 0

    # --- frame ---
    def frame(self, quarter_turns: int, origin: tuple[float, float]) -> _Builder:
        b = _Builder(self.rng, self.style, self.scene)
        b.quarter_turns, b.origin, b._instance = quarter_turns % 4, origin, self._instance
        b._parent = self
        return b

    def _xy(self, x: float, y: float) -> tuple[float, float]:
        for _ in range(self.quarter_turns):
            x, y = -y, x
        return x + self.origin[0], y + self.origin[1]

    def _yaw(self, yaw: float) -> float:
        return yaw + self.quarter_turns * np.pi / 2

    def clear_of_ego(self, x: float, y: float, radius: float) -> bool:
        """Is an object of ``radius`` at local ``(x, y)`` clear of the ego vehicle (4.6 x 1.8 m at the origin)?"""
        cx, cy = self._xy(x, y)
        return abs(cx) > 2.8 + radius or abs(cy) > 1.4 + radius

    def new_instance(self) -> int:
        root = self
        while hasattr(root, "_parent"):
            root = root._parent
        root._instance += 1
        return root._instance

    # --- material ---
    def rho(self, kind: int) -> float:
        lo, hi = REFLECTIVITY[STATIC.get(kind, kind)]
        if self.style.per_class_materials:
            return (lo + hi) / 2
        if kind == CAR and self.rng.random() < 0.4:  # dark paint is common
            hi = 0.15
        return float(self.rng.uniform(lo, hi))

    # --- shapes ---
    def box(self, x, y, z, hx, hy, hz, kind, yaw=0.0, instance=0, rho=None, porosity=0.0, jitter=0.0):
        cx, cy = self._xy(x, y)  # half sizes stay in the box frame; the yaw carries the rotation
        self.scene.prims.append(
            Box(kind, self.rho(kind) if rho is None else rho, instance, porosity, jitter, cx, cy, z, hx, hy, hz,
                self._yaw(yaw))
        )  # fmt: skip

    def cylinder(self, x, y, r, z0, z1, kind, instance=0, rho=None):
        cx, cy = self._xy(x, y)
        self.scene.prims.append(
            Cylinder(kind, self.rho(kind) if rho is None else rho, instance, 0.0, 0.0, cx, cy, r, z0, z1)
        )

    def ellipsoid(self, x, y, z, a, b, c, kind, instance=0, rho=None, porosity=0.0, jitter=0.0):
        cx, cy = self._xy(x, y)
        if self.quarter_turns % 2:
            a, b = b, a
        rho = self.rho(kind) if rho is None else rho
        self.scene.prims.append(Ellipsoid(kind, rho, instance, porosity, jitter, cx, cy, z, a, b, c))

    def patch(self, x0, x1, y0, y1, kind, period=0.0, duty=0.0):
        (ax, ay), (bx, by) = self._xy(x0, y0), self._xy(x1, y1)
        axis = (self.quarter_turns % 2) if period else 0
        lo_x, hi_x, lo_y, hi_y = min(ax, bx), max(ax, bx), min(ay, by), max(ay, by)
        self.scene.ground.append(GroundPatch(lo_x, hi_x, lo_y, hi_y, kind, self.rho(kind), period, duty, axis))

    # --- objects ---
    def foliage(self) -> tuple[float, float]:
        if not self.style.foliage:
            return 0.0, 0.0
        return float(self.rng.uniform(0.15, 0.35)), float(self.rng.uniform(0.15, 0.4))

    def tree(self, x, y):
        rng = self.rng
        trunk_h = rng.uniform(1.2, 3.0)
        self.cylinder(x, y, rng.uniform(0.08, 0.25), 0.0, trunk_h + 0.5, TRUNK)
        size = rng.uniform(2.0, 4.0)
        rho = self.rho(VEGETATION)
        porosity, jitter = self.foliage()
        for _ in range(rng.integers(3, 7)):  # an irregular crown of overlapping blobs
            off = rng.normal(0, 0.45 * size, 3)
            a, b, c = size * rng.uniform(0.5, 0.9, 3)
            self.ellipsoid(x + off[0], y + off[1], trunk_h + 0.6 * size + 0.5 * off[2], a, b, c, VEGETATION,
                           rho=rho * (1.0 if self.style.per_class_materials else rng.uniform(0.85, 1.15)),
                           porosity=porosity, jitter=jitter)  # fmt: skip

    def bush(self, x, y, length=1.5):
        rng = self.rng
        porosity, jitter = self.foliage()
        rho = self.rho(VEGETATION)
        n = max(1, int(length / 1.2))
        for k in range(n):
            h = rng.uniform(0.5, 1.6)
            self.ellipsoid(x + (k - (n - 1) / 2) * 1.2 + rng.normal(0, 0.2), y + rng.normal(0, 0.2), h * 0.45,
                           rng.uniform(0.6, 1.0), rng.uniform(0.5, 0.9), h * 0.55, VEGETATION, rho=rho,
                           porosity=porosity * 0.6, jitter=jitter * 0.5)  # fmt: skip

    def hedge(self, x0, x1, y, height, thickness):
        porosity, jitter = self.foliage()
        self.box((x0 + x1) / 2, y, height / 2, (x1 - x0) / 2, thickness / 2, height / 2, VEGETATION,
                 porosity=porosity * 0.4, jitter=jitter)  # fmt: skip

    def pole(self, x, y, side, sign: bool):
        rng = self.rng
        h = rng.uniform(3.0, 8.0) if not sign else rng.uniform(2.5, 4.0)
        self.cylinder(x, y, rng.uniform(0.05, 0.15), 0.0, h, POLE)
        if sign:
            w = rng.uniform(0.6, 0.9)
            self.box(x, y - side * 0.1, h - w / 2, 0.03, w / 2, w / 2, TRAFFIC_SIGN, yaw=rng.normal(0, 0.2))

    def car(self, x, y, yaw, moving=False):
        if not self.clear_of_ego(x, y, 2.5):
            return
        rng, inst = self.rng, self.new_instance()
        kind = MOVING[CAR] if moving else CAR
        L, W, H = rng.uniform(4.0, 4.8), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6)
        rho = self.rho(CAR)
        self._part(x, y, 0.0, L / 2, W / 2, 0.45 * H / 2 + 0.05, 0.2 + 0.45 * H / 2, yaw, kind, inst, rho)
        self._part(x, y, -0.1 * L, 0.28 * L, 0.45 * W, 0.28 * H, 0.2 + 0.45 * H + 0.26 * H, yaw, kind, inst, rho)

    def _part(self, x, y, along, hx, hy, hz, z, yaw, kind, inst, rho):
        s, c = pm.sincos(yaw)
        self.box(x + along * c, y + along * s, z, hx, hy, hz, kind, yaw, inst, rho)

    def truck(self, x, y, yaw, moving=False):
        if not self.clear_of_ego(x, y, 5.5):
            return
        rng, inst = self.rng, self.new_instance()
        kind = MOVING[TRUCK] if moving else TRUCK
        L = rng.uniform(5.0, 8.0)
        rho = self.rho(TRUCK)
        self._part(x, y, L / 2 + 1.1, 1.1, 1.2, 1.4, 1.5, yaw, kind, inst, rho)  # cab
        self._part(x, y, 0.0, L / 2, 1.25, 1.6, 1.9, yaw, kind, inst, rho)  # cargo box

    def bus(self, x, y, yaw, moving=False):
        if not self.clear_of_ego(x, y, 6.5):
            return
        kind = MOVING[BUS] if moving else BUS
        self.box(x, y, 1.75, self.rng.uniform(5.0, 6.5), 1.25, 1.45, kind, yaw, self.new_instance())

    def trailer(self, x, y, yaw, moving=False):
        if not self.clear_of_ego(x, y, 3.5):
            return
        kind = MOVING[OTHER_VEHICLE] if moving else OTHER_VEHICLE
        self.box(x, y, 1.5, self.rng.uniform(2.0, 3.5), 1.15, 1.2, kind, yaw, self.new_instance())

    def two_wheeler(self, x, y, yaw, kind, rider: int | None = None):
        """A parked bicycle or motorcycle; with ``rider`` (BICYCLIST / MOTORCYCLIST) someone rides it."""
        if not self.clear_of_ego(x, y, 1.0):
            return
        rng, inst = self.rng, self.new_instance()
        label = kind if rider is None else rider
        if rider is not None and rng.random() < 0.3:
            label = MOVING[rider]
        L, hw, top = (1.7, 0.06, 1.0) if kind == BICYCLE else (2.0, 0.35, 1.05)
        self.box(
            x,
            y,
            (top + 0.1) / 2,
            L / 2,
            hw,
            (top - 0.1) / 2,
            label,
            yaw,
            inst,
            porosity=0.35 if kind == BICYCLE else 0.0,
        )
        if rider is not None:
            self.cylinder(x, y, rng.uniform(0.2, 0.25), 0.8, rng.uniform(1.65, 1.85), label, inst)

    def person(self, x, y):
        if not self.clear_of_ego(x, y, 0.3):
            return
        kind = MOVING[PERSON] if self.rng.random() < 0.5 else PERSON
        self.cylinder(x, y, self.rng.uniform(0.18, 0.25), 0.0, self.rng.uniform(1.6, 1.9), kind, self.new_instance())

    def building(self, x0, x1, y_front, side, depth, height, yaw_jitter=0.05):
        rng = self.rng
        w = (x1 - x0) / 2
        yaw = rng.normal(0, yaw_jitter)
        self.box((x0 + x1) / 2, side * (y_front + depth / 2), height / 2, w, depth / 2, height / 2, BUILDING, yaw)
        if rng.random() < 0.35:  # an L-shaped footprint or an annex
            ax = rng.uniform(x0, x1)
            self.box(
                ax, side * (y_front + depth + 2), height * 0.35, rng.uniform(2, 5), 2.5, height * 0.35, BUILDING, yaw
            )


@dataclass(frozen=True)
class _Side:
    """One side of a street, from the road edge outwards."""

    parking: bool
    sidewalk: float  # width, 0 = none
    verge: float
    verge_kind: int
    setback: float  # from the verge's outer edge to the building front
    buildings: float  # probability a frontage slot holds a building
    building_height: tuple[float, float]
    building_depth: tuple[float, float]
    fence: float  # probability of a fence (or hedge) along the property line
    gardens: bool
    building_gap: float = 8.0  # m, the largest gap between neighbouring buildings


def _segments(x_gaps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The intervals of [-HALF_LENGTH, HALF_LENGTH] outside the given gaps."""
    out, start = [], -HALF_LENGTH
    for g0, g1 in sorted(x_gaps):
        if g0 > start:
            out.append((start, g0))
        start = max(start, g1)
    if start < HALF_LENGTH:
        out.append((start, HALF_LENGTH))
    return [(a, b) for a, b in out if b - a > 3.0]


def _street(b: _Builder, w: float, sides: tuple[_Side, _Side], gaps: list[tuple[float, float]], lanes: bool):
    """A road of half-width ``w`` along local x, its markings, both sides and its traffic."""
    rng = b.rng
    b.patch(-HALF_LENGTH, HALF_LENGTH, -w, w, ROAD)
    if lanes:
        b.patch(-HALF_LENGTH, HALF_LENGTH, -0.075, 0.075, LANE_MARKING, period=6.0, duty=3.0)
        for s in (-1, 1):
            b.patch(-HALF_LENGTH, HALF_LENGTH, *sorted((s * (w - 0.3), s * (w - 0.18))), LANE_MARKING)
    for s, side in zip((-1, 1), sides, strict=True):
        _street_side(b, s, w, side, _segments(gaps))
    for end in (-1, 1):  # what closes the view down the street: a bend, a square, a wood
        x = end * rng.uniform(45, 100)
        if rng.random() < 0.6:
            y = -rng.uniform(15, 40)
            while y < rng.uniform(15, 40):
                width = rng.uniform(8, 25)
                height = rng.uniform(6, 20)
                b.box(x + end * 6, y + width / 2, height / 2, 6, width / 2, height / 2, BUILDING)
                y += width + rng.uniform(0, 4)
        elif rng.random() < 0.7:
            for y in np.arange(-rng.uniform(10, 30), rng.uniform(10, 30), rng.uniform(3, 6)):
                b.tree(x + rng.normal(0, 2), y)
    lo, hi = b.style.moving_vehicles
    for _ in range(rng.integers(lo, hi + 1)):
        lane = rng.choice((-1, 1)) * w / 2
        x = rng.uniform(-60, 60)
        if abs(x) < 7 and lane < 0:  # not on top of the ego vehicle, which drives in the right lane
            x += 14 * np.sign(x or 1)
        yaw = (0.0 if lane < 0 else np.pi) + rng.normal(0, 0.03)
        u = rng.random()  # richer in trucks and motorcyclists than real traffic (module docstring)
        if u < 0.64:
            b.car(x, lane, yaw, moving=True)
        elif u < 0.73:
            b.truck(x, lane, yaw, moving=True)
        elif u < 0.77:
            b.bus(x, lane, yaw, moving=True)
        elif u < 0.97:
            b.two_wheeler(x, lane, yaw, MOTORCYCLE, rider=MOTORCYCLIST)
        else:
            b.trailer(x, lane, yaw, moving=True)
    for _ in range(rng.binomial(1, 0.25)):  # cyclists near the kerb
        s = rng.choice((-1, 1))
        b.two_wheeler(rng.uniform(-40, 40), s * (w - 0.8), 0.0 if s < 0 else np.pi, BICYCLE, rider=BICYCLIST)


def _street_side(b: _Builder, s: int, w: float, p: _Side, segments: list[tuple[float, float]]):
    rng, style = b.rng, b.style
    y = w
    for x0, x1 in segments:
        if p.parking:  # stretches of parking; the rest of the strip is road
            b.patch(x0, x1, *sorted((s * y, s * (y + 2.3))), ROAD)
            x = x0 + rng.uniform(0, 30)
            while x < x1 - 5:
                stretch = min(rng.uniform(15, 50), x1 - x)
                b.patch(x, x + stretch, *sorted((s * y, s * (y + 2.3))), PARKING)
                x += stretch + rng.uniform(10, 40)
            x = x0 + rng.uniform(0, 4)
            while x < x1 - 3:
                if rng.random() < min(1.0, style.cars_per_10m * 0.55):
                    u = rng.random()
                    if u < 0.94:
                        b.car(x + 2.4, s * (y + 1.15), rng.normal(0, 0.04) + (np.pi if s > 0 else 0))
                    elif u < 0.97:  # a motorcycle in a car's bay (SemanticKITTI's are mostly parked)
                        b.two_wheeler(x + 2.4, s * (y + 1.15), rng.normal(0, 0.2), MOTORCYCLE)
                    elif u < 0.99:
                        b.trailer(x + 2.4, s * (y + 1.15), 0.0)
                    else:
                        b.truck(x + 2.4, s * (y + 1.15), 0.0)
                x += rng.uniform(5.0, 7.5)
    if p.parking:
        y += 2.3
    if p.sidewalk:
        h = rng.uniform(0.12, 0.18)
        for x0, x1 in segments:
            b.box((x0 + x1) / 2, s * (y + p.sidewalk / 2), h / 2, (x1 - x0) / 2, p.sidewalk / 2, h / 2, SIDEWALK)
            x = x0 + rng.uniform(2, 15)  # poles along the kerb, some with signs
            while x < x1 - 1:
                b.pole(x, s * (y + 0.4), s, sign=rng.random() < 0.6)
                x += rng.uniform(15, 40)
            for _ in range(rng.poisson((x1 - x0) / 60 * 0.3)):  # parked bicycles and motorcycles
                kind = BICYCLE if rng.random() < 0.6 else MOTORCYCLE
                b.two_wheeler(rng.uniform(x0, x1), s * (y + p.sidewalk - 0.5), rng.normal(np.pi / 2, 0.3), kind)
            if rng.random() < 0.3:
                b.box(rng.uniform(x0, x1), s * (y + p.sidewalk - 0.4), 0.5, 0.3, 0.3, 0.5, OTHER_OBJECT)
        y += p.sidewalk
    else:
        for x0, x1 in segments:
            x = x0 + rng.uniform(2, 15)
            while x < x1 - 1:
                b.pole(x, s * (y + 0.5), s, sign=rng.random() < 0.6)
                x += rng.uniform(20, 50)
    if p.verge:
        for x0, x1 in segments:
            b.patch(x0, x1, *sorted((s * y, s * (y + p.verge))), p.verge_kind)
            if p.verge >= 1.5:
                x = x0 + rng.uniform(0, 6)
                while x < x1:
                    if rng.random() < 0.55:
                        b.tree(x, s * (y + p.verge / 2))
                    else:
                        b.bush(x, s * (y + p.verge / 2), rng.uniform(1.5, 5.0))
                    x += rng.uniform(*style.tree_spacing)
        y += p.verge
    line = y + p.setback * (0.3 if p.gardens else 1.0)
    for x0, x1 in segments:
        x = x0
        while x < x1 - 4:
            if rng.random() < p.fence:
                length = min(rng.uniform(5, 40), x1 - x)
                if rng.random() < 0.5:
                    b.hedge(x, x + length, s * (line + 0.4), rng.uniform(1.0, 2.5), rng.uniform(0.6, 1.5))
                else:
                    thick = rng.uniform(0.05, 0.2)
                    b.box(x + length / 2, s * line, rng.uniform(0.5, 1.0), length / 2, thick / 2,
                          rng.uniform(0.5, 1.0), FENCE)  # fmt: skip
                x += length + rng.uniform(0, 10)
            else:
                x += rng.uniform(5, 20)
        x = x0 + rng.uniform(0, 5)
        while x < x1 - 6:
            width = rng.uniform(8, 30)
            if rng.random() < p.buildings:
                y_front = y + p.setback + rng.uniform(0, 3)
                b.building(x, min(x + width, x1), y_front, s, rng.uniform(*p.building_depth),
                           rng.uniform(*p.building_height))  # fmt: skip
                if p.gardens:
                    for _ in range(rng.integers(2, 6)):
                        gx, gy = rng.uniform(x, x + width), s * rng.uniform(line + 1, y_front - 0.5)
                        if rng.random() < 0.5:
                            b.tree(gx, gy)
                        else:
                            b.bush(gx, gy, rng.uniform(1, 4))
            x += width + rng.uniform(0, p.building_gap)
        if p.gardens or p.setback > 4:  # the ground behind the property line
            b.patch(x0, x1, *sorted((s * line, s * (line + 40))), TERRAIN if rng.random() < 0.8 else OTHER_GROUND)
    # people on the pavement (or the verge)
    for _ in range(rng.binomial(b.style.people, 0.2)):
        b.person(rng.uniform(-50, 50), s * (w + (2.3 if p.parking else 0) + rng.uniform(0.3, max(p.sidewalk, 1.0))))


def _urban_side(rng, style: SceneStyle) -> _Side:
    return _Side(
        parking=rng.random() < 0.3,
        sidewalk=rng.uniform(2.0, 4.0),
        verge=rng.uniform(1.5, 5.0) if rng.random() < 0.85 else 0.0,
        verge_kind=TERRAIN if rng.random() < 0.8 else OTHER_GROUND,
        setback=rng.uniform(0.5, 4.0),
        buildings=0.9,
        building_height=(6.0, 22.0),
        building_depth=(8.0, 25.0),
        fence=0.65,
        gardens=False,
        building_gap=4.0,
    )


def _residential_side(rng, style: SceneStyle) -> _Side:
    return _Side(
        parking=rng.random() < 0.15,
        sidewalk=rng.uniform(1.5, 2.5) if rng.random() < 0.8 else 0.0,
        verge=rng.uniform(1.5, 4.0),
        verge_kind=TERRAIN,
        setback=rng.uniform(6.0, 14.0),
        buildings=0.75,
        building_height=(4.0, 10.0),
        building_depth=(7.0, 14.0),
        fence=0.9,
        gardens=True,
    )


def _open_side(rng, style: SceneStyle) -> _Side:
    return _Side(
        parking=False,
        sidewalk=rng.uniform(1.5, 2.5) if rng.random() < 0.25 else 0.0,
        verge=rng.uniform(3.0, 10.0),
        verge_kind=TERRAIN,
        setback=rng.uniform(15.0, 40.0),
        buildings=0.25,
        building_height=(4.0, 12.0),
        building_depth=(8.0, 30.0),
        fence=0.5,
        gardens=True,
    )


def _ego_lane(b: _Builder, w: float) -> _Builder:
    """The street's frame: the ego vehicle drives in the right-hand lane, half a lane right of centre."""
    return b.frame(0, (0.0, w / 2 * b.rng.uniform(0.6, 1.0)))


def make_scene(rng: np.random.Generator, style: str | SceneStyle = "kitti", layout: str | None = None) -> Scene:
    """A random scene of the given style (and layout, default: drawn from the style's mix)."""
    if isinstance(style, str):
        if style not in STYLES:
            raise StfbenchError(f"unknown scene style {style!r}; valid: {', '.join(STYLES)}")
        style = STYLES[style]
    if layout is None:
        names = list(style.layouts)
        weights = np.array([style.layouts[n] for n in names])
        layout = names[rng.choice(len(names), p=weights / weights.sum())]
    if layout not in LAYOUTS:
        raise StfbenchError(f"unknown layout {layout!r}; valid: {', '.join(LAYOUTS)}")
    scene = Scene(layout)
    root = _Builder(rng, style, scene)
    scene.ground_rho = root.rho(TERRAIN)
    k = style.road_scale
    if layout == "straight":
        w = rng.uniform(3.0, 5.5) * k
        b = _ego_lane(root, w)
        _street(b, w, (_urban_side(rng, style), _urban_side(rng, style)), [], lanes=w > 4.5)
    elif layout == "junction":
        w, w2 = rng.uniform(3.0, 6.0) * k, rng.uniform(3.0, 5.5) * k
        xj = rng.uniform(-25, 35)
        clear = w2 + 4.0
        b = _ego_lane(root, w)
        _street(b, w, (_urban_side(rng, style), _urban_side(rng, style)), [(xj - clear, xj + clear)], lanes=w > 4.5)
        crossing = b.frame(1, (xj, 0.0))  # local x runs along world y
        _street(crossing, w2, (_urban_side(rng, style), _urban_side(rng, style)), [(-w - 4.5, w + 4.5)], lanes=False)
    elif layout == "residential":
        w = rng.uniform(2.8, 4.0) * k
        b = _ego_lane(root, w)
        _street(b, w, (_residential_side(rng, style), _residential_side(rng, style)), [], lanes=False)
    else:
        w = rng.uniform(5.5, 9.0) * k
        b = _ego_lane(root, w)
        style_open = replace(style, moving_vehicles=(style.moving_vehicles[0] + 1, style.moving_vehicles[1] + 2))
        b.style = style_open
        _street(b, w, (_open_side(rng, style), _open_side(rng, style)), [], lanes=True)
        for s in (-1, 1):  # guard rails and vegetation rows in the fields
            if rng.random() < 0.6:
                b.box(0.0, s * (w + 0.8), 0.55, HALF_LENGTH, 0.05, 0.25, FENCE)
            for _ in range(rng.integers(1, 4)):
                y0 = s * rng.uniform(w + 12, w + 45)
                x0 = rng.uniform(-90, 60)
                for x in np.arange(x0, x0 + rng.uniform(20, 60), rng.uniform(3, 6)):
                    b.tree(x, y0 + rng.normal(0, 1))
    return scene
