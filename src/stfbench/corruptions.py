"""Robo3D's eight corruptions of a clear scan (Kong et al., ICCV 2023, SemanticKITTI-C), at three severities.

Re-implemented from the descriptions and severity parameters of ``shared/reference/weather.md`` section 3
(no code of Robo3D, CC BY-NC-SA, is used). Every corruption takes a labelled clear scan and a generator
and returns a new scan; a point a corruption makes (fog clutter, a flake, a crosstalk echo) gets raw id 0
(*unlabelled*), so training and evaluation ignore it, as Robo3D's raw ids 21-23 are ignored.

===================  ====================================================  =========================
corruption           what it does                                          light / moderate / heavy
===================  ====================================================  =========================
``fog``              stfbench's Hahner fog (``synth.weather.fog``) with a  beta 0.008 / 0.05 / 0.2
                     fixed backscatter ``beta`` per level and the          (1/m)
                     extinction alpha drawn per scan from Robo3D's
                     {0, 0.005, 0.01, 0.02, 0.03, 0.06} (alpha 0 still
                     backscatters: clutter, no attenuation); clutter
                     ranges jittered by ``10 Beta(2, 20)`` m and its
                     intensity clipped at 1, where Robo3D divides by
                     ``U(R0 - 10, R0 + 10)`` and does not clip; a
                     return attenuated below the detection threshold is
                     lost (stfbench's one detection rule; Hahner's and
                     Robo3D's fog keep every point)
``wet_ground``       stfbench's Fresnel water film on road, parking,       water 0.2 / 1.0 / 1.2 mm,
                     sidewalk, other-ground and lane-marking (Robo3D:      noise floor 0.3 / 0.3 /
                     the first four; lane-marking maps to road), then      0.7
                     Robo3D's adaptive noise floor (:func:`noise_line`):
                     a ground return whose wet intensity over ``cos
                     theta`` falls below ``floor`` times the scan's own
                     faintest clear ground return at that range is lost
                     (a floor of 0 keeps only the sensor's detection
                     threshold; that drops 0.09 % of the ground at
                     heavy, where the floor drops about 4 %)
``snow``             stfbench's snowfall (Gunn-Marshall flakes that        0.5 / 1.0 / 2.5 mm/h
                     occlude, scatter and add clutter, slush on the        water equivalent
                     ground), on the scan's own beams (a read scan has
                     no record of the rays that returned nothing).
                     **Lighter than Robo3D's**: its levels are
                     snowfall rates with terminal velocities
                     (0.5, 2.0) / (1.0, 1.6) / (2.5, 1.6), and it
                     feeds Gunn-Marshall the equivalent rain rate
                     r_r = 2.24 / 8.85 / 34.97 mm/h; ours feeds it the
                     water-equivalent rate, as Gunn and Marshall
                     define it, so heavy has flakes of 0.6 mm mean
                     against 2.2 mm and about a fifth of the
                     extinction (``2 N0 / Lambda^3``); the STF-like
                     target's snow is on this same scale
``motion_blur``      one translation ``N(0, sigma^2)`` of the whole scan,  sigma 0.20 / 0.25 / 0.30 m
                     then per point ``N(0, (0.1 sigma)^2)`` in x and y and
                     ``N(0, (0.05 sigma)^2)`` in z, clipped at 3 sd of
                     the jitter (Robo3D clips at 3 sigma, which never
                     binds)
``beam_missing``     ``k`` rings drawn from 4..58 *with replacement*       k = 16 / 32 / 48
                     (so fewer distinct ones), their points removed
``crosstalk``        a share ``p`` of the points echoed by another         p = 0.006 / 0.008 / 0.010
                     sensor: copies displaced by ``N(0, 3^2)`` m and
                     intensity, clipped to [0, 1] (so nearly 0 or 1;
                     Robo3D does not clip), added; Robo3D moves the
                     picked points instead (``replace=True``)
``incomplete_echo``  of each vehicle class (car, bicycle, motorcycle,      r = 0.75 / 0.85 / 0.95
                     truck, other-vehicle; its parked and moving raw
                     ids together) with more than 10 points, the share
                     ``r`` with the lowest intensity removed (dark or
                     specular paint returns no echo); Robo3D removes a
                     random share (``lowest=False``)
``cross_sensor``     a sparser sensor: rings removed (``1:64:4``,          16 / 32 / 48 of the 64
                     ``1:64:2``, ``1:64:1.33``), then every second         rings removed
                     remaining point
===================  ====================================================  =========================

``stfbench corrupt`` writes one SemanticKITTI tree per level,
``OUT/<corruption>/<severity>/sequences/08/{velodyne,labels}/NNNNNN.{bin,label}``, so that any
SemanticKITTI reader reads each level (``semantickitti:OUT/fog/light``; Robo3D's SemanticKITTI-C keeps
the same ``<corruption>/<severity>`` folders with its files under them); beside them ``OUT/clean`` (the
same scans uncorrupted, for the resilience rate's clean mIoU) and ``OUT/corruptions.json``, the manifest
(source, seed, levels, the code's digest). Scan ``k`` of a level draws from its own stream
(:func:`scan_rng`), so a level is the same whichever others are written beside it, and on any number of
processes.

The ring of a point is the scan's own where it has one (SemanticSTF stores it); else it is read from the
storage order, ring by ring as KITTI's files and stfbench's synthetic ones are
(:func:`stfbench.geometry.stored_rings`, the order Robo3D's ``get_kitti_ringID`` reads); for a scan in
no such order (a shuffled or merged one), its elevation bin in a 64-row range image
(:func:`stfbench.geometry.beam_rows`), an approximation.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import StfbenchError
from .geometry import beam_rows, stored_rings
from .registry import Registry
from .scan import Scan
from .taxonomy import CLASS_NAMES, get_label_map

SEVERITIES = ("light", "moderate", "heavy")
UNLABELLED = 0  # the raw id of points a corruption makes
FOG_ALPHAS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.06)  # Robo3D's set
VEHICLES = ("car", "bicycle", "motorcycle", "truck", "other-vehicle")  # Robo3D's, as classes (moving ones too)


@dataclass(frozen=True)
class Corruption:
    """One corruption: its function ``(scan, value, rng) -> Scan`` and its value at each severity."""

    name: str
    apply: Callable[..., Scan]
    levels: Mapping[str, Any]

    def __call__(self, scan: Scan, severity: str, rng: np.random.Generator, label_map: str = "semantickitti") -> Scan:
        """``scan`` (with raw labels) corrupted at ``severity``; its train ids follow from ``label_map``."""
        if severity not in self.levels:
            raise StfbenchError(f"severity {severity!r} of {self.name}: expected one of {', '.join(SEVERITIES)}")
        if scan.raw_labels is None:
            raise StfbenchError(f"scan {scan.scan_id}: a corruption needs the scan's raw labels")
        out = self.apply(scan, self.levels[severity], rng)
        return Scan(out.points, get_label_map(label_map).apply(out.raw_labels), out.raw_labels, out.ring,
                    out.instance, scan.weather, scan.scan_id)  # fmt: skip


def rings(scan: Scan) -> np.ndarray:
    """The laser ring of each point (module docstring)."""
    if scan.ring is not None:
        return scan.ring
    stored = stored_rings(scan.xyz)
    return stored if stored is not None else beam_rows(scan.xyz, 64).astype(np.uint8)


def _keep(scan: Scan, keep: np.ndarray) -> Scan:
    return replace(scan, labels=None, ring=rings(scan)).subset(keep)


def _sweep(scan: Scan):
    from .synth.raycast import Sweep

    instance = np.zeros(len(scan), np.uint16) if scan.instance is None else scan.instance.astype(np.uint16)
    return Sweep(scan.points, scan.raw_labels.astype(np.uint16), rings(scan), instance,
                 np.zeros((0, 3), np.float32), np.zeros(0, np.uint8))  # fmt: skip


def _from_weather(scan: Scan, result) -> Scan:
    s = result.sweep
    raw = s.raw.astype(np.uint32)
    raw[result.noise] = UNLABELLED
    return Scan(s.points, None, raw, s.ring, s.instance, scan.weather, scan.scan_id)


def fog(scan: Scan, beta: float, rng: np.random.Generator) -> Scan:
    from .synth import weather

    alpha = float(rng.choice(FOG_ALPHAS))
    return _from_weather(scan, weather.fog(_sweep(scan), alpha, rng, beta=beta))


def wet_ground(scan: Scan, level: tuple[float, float], rng: np.random.Generator) -> Scan:
    """A water film of ``level = (water_mm, floor)``, then Robo3D's noise floor (module docstring)."""
    from .synth import weather

    water_mm, floor = level
    wet = _from_weather(scan, weather.wet_ground(_sweep(scan), water_mm))
    line = noise_line(scan) if floor > 0 else None
    if line is None:
        return wet
    r, reflectance = _flat_earth(wet)
    lost = np.isin(wet.raw_labels, weather.GROUND) & (reflectance < floor * np.maximum(line[0] * r + line[1], 0.0))
    return _keep(wet, ~lost)


def _flat_earth(scan: Scan) -> tuple[np.ndarray, np.ndarray]:
    """Each point's range ``R`` and intensity over ``cos theta``, ``theta = arccos(-z / R)`` (flat earth)."""
    from . import portable as pm

    r = pm.norm3(scan.xyz)
    return r, scan.points[:, 3] / np.clip(-scan.xyz[:, 2] / np.maximum(r, 1e-6), 1e-3, 1.0)


def noise_line(scan: Scan) -> tuple[float, float] | None:
    """Robo3D's adaptive noise threshold before its floor (weather.md 2.1d step 2): the faintest
    normalised ground intensity ``i / cos theta`` (``theta = arccos(-z / R)``, flat earth) in each 1 m range
    column from 10 to 70 m, and the least-squares line ``a R + b`` through them; None with fewer than two
    columns. Robo3D takes the lowest occupied bin of a histogram, we the exact minimum; the sums are
    ``math.fsum`` (correctly rounded), so the line is the same bits on every machine."""
    import math

    from .synth.weather import GROUND

    r, reflectance = _flat_earth(scan)
    ground = np.isin(scan.raw_labels, GROUND) & (r >= 10.0) & (r < 70.0)
    if not ground.any():
        return None
    column = np.floor(r[ground]).astype(np.int64) - 10
    lowest = np.full(60, np.inf)
    np.minimum.at(lowest, column, reflectance[ground])
    x = np.flatnonzero(np.isfinite(lowest)) + 10.5  # the column's centre
    y = lowest[np.isfinite(lowest)]
    if len(x) < 2:
        return None
    n, sx, sy = len(x), math.fsum(x), math.fsum(y)
    sxx, sxy = math.fsum(x * x), math.fsum(x * y)
    a = (n * sxy - sx * sy) / (n * sxx - sx * sx)
    return a, (sy - a * sx) / n


def snow(scan: Scan, rate: float, rng: np.random.Generator) -> Scan:
    from .synth import weather

    return _from_weather(scan, weather.snow(_sweep(scan), rate, rng))


def motion_blur(scan: Scan, sigma: float, rng: np.random.Generator) -> Scan:
    points = scan.points.copy()
    shift = rng.normal(0.0, sigma, 3)
    sd = np.array([0.1, 0.1, 0.05]) * sigma
    jitter = np.clip(rng.normal(0.0, 1.0, (len(points), 3)), -3.0, 3.0) * sd
    points[:, :3] += (shift + jitter).astype(np.float32)
    return Scan(points, None, scan.raw_labels, rings(scan), scan.instance, scan.weather, scan.scan_id)


def beam_missing(scan: Scan, k: int, rng: np.random.Generator) -> Scan:
    missing = rng.integers(4, 59, k)  # with replacement, as Robo3D draws them
    return _keep(scan, ~np.isin(rings(scan), missing))


def crosstalk(scan: Scan, p: float, rng: np.random.Generator, replace: bool = False) -> Scan:
    picked = rng.choice(len(scan), int(round(p * len(scan))), replace=False)
    echo = scan.points[picked].copy()
    echo += rng.normal(0.0, 3.0, echo.shape).astype(np.float32)
    echo[:, 3] = np.clip(echo[:, 3], 0.0, 1.0)
    if replace:
        points, raw = scan.points.copy(), scan.raw_labels.copy()
        points[picked], raw[picked] = echo, UNLABELLED
        return Scan(points, None, raw, rings(scan), scan.instance, scan.weather, scan.scan_id)
    ring = rings(scan)
    instance = (
        None if scan.instance is None else np.concatenate([scan.instance, np.zeros(len(echo), scan.instance.dtype)])
    )
    return Scan(np.concatenate([scan.points, echo]), None,
                np.concatenate([scan.raw_labels, np.full(len(echo), UNLABELLED, scan.raw_labels.dtype)]),
                np.concatenate([ring, ring[picked]]), instance, scan.weather, scan.scan_id)  # fmt: skip


def incomplete_echo(scan: Scan, r: float, rng: np.random.Generator, lowest: bool = True) -> Scan:
    keep = np.ones(len(scan), bool)
    classes = get_label_map("semantickitti").apply(scan.raw_labels)  # the tree's raw ids are SemanticKITTI's
    for name in VEHICLES:
        idx = np.flatnonzero(classes == CLASS_NAMES.index(name))
        if len(idx) <= 10:
            continue
        n = int(round(r * len(idx)))
        gone = idx[np.argsort(scan.points[idx, 3], kind="stable")[:n]] if lowest else rng.choice(idx, n, replace=False)
        keep[gone] = False
    return _keep(scan, keep)


def cross_sensor(scan: Scan, drop: np.ndarray, rng: np.random.Generator) -> Scan:
    kept = np.flatnonzero(~np.isin(rings(scan), drop))
    return _keep(scan, kept[::2])


CORRUPTIONS: Registry[Corruption] = Registry.of(
    "corruption",
    (
        Corruption("fog", fog, dict(zip(SEVERITIES, (0.008, 0.05, 0.2), strict=True))),
        Corruption("wet_ground", wet_ground, dict(zip(SEVERITIES, ((0.2, 0.3), (1.0, 0.3), (1.2, 0.7)), strict=True))),
        Corruption("snow", snow, dict(zip(SEVERITIES, (0.5, 1.0, 2.5), strict=True))),
        Corruption("motion_blur", motion_blur, dict(zip(SEVERITIES, (0.20, 0.25, 0.30), strict=True))),
        Corruption("beam_missing", beam_missing, dict(zip(SEVERITIES, (16, 32, 48), strict=True))),
        Corruption("crosstalk", crosstalk, dict(zip(SEVERITIES, (0.006, 0.008, 0.010), strict=True))),
        Corruption("incomplete_echo", incomplete_echo, dict(zip(SEVERITIES, (0.75, 0.85, 0.95), strict=True))),
        Corruption("cross_sensor", cross_sensor, {
            "light": np.arange(1, 64, 4), "moderate": np.arange(1, 64, 2),
            "heavy": np.arange(1, 64, 1.33).astype(int),
        }),
    ),
    key=lambda c: c.name,
)  # fmt: skip


MANIFEST = "corruptions.json"
TREE_FORMAT = "stfbench-corrupted/1"


def scan_rng(seed: int, corruption: str, severity: str, k: int) -> np.random.Generator:
    """The stream of scan ``k`` under one corruption and severity: the same draws whichever others are
    written beside it (Robo3D's forked workers share one global stream, so a file's draw depends on
    scheduling)."""
    return np.random.default_rng(
        np.random.SeedSequence([seed, zlib.crc32(corruption.encode()), SEVERITIES.index(severity), k])
    )


def code_digest() -> str:
    """A digest of the code that corrupts: this module and all it imports (the weather physics it reuses,
    the geometry, the portable maths, the writers)."""
    from .engine.digests import code_digest as of

    return of(["stfbench.corruptions"])[:16]


def _names(corruptions: Sequence[str] | None, severities: Sequence[str]) -> list[str]:
    names = list(CORRUPTIONS) if corruptions is None else [CORRUPTIONS.get(c).name for c in corruptions]
    bad = [s for s in severities if s not in SEVERITIES]
    if bad:
        raise StfbenchError(f"severity {bad[0]!r}: expected one of {', '.join(SEVERITIES)}")
    if not names or not severities:
        raise StfbenchError("a corrupted tree needs at least one corruption and one severity")
    return names


def check_out(out: str | Path, force: bool = False) -> Path:
    """``out`` as a folder :func:`write_tree` may write (empty, new, or with ``force`` a corrupted tree),
    or an error naming it: for a command to say before it reads the scans."""
    from .formats import AtomicTree

    return AtomicTree.check(out, force, MANIFEST)


def write_tree(
    scans: Sequence[Scan], out: str | Path, seed: int = 0, *, corruptions: Sequence[str] | None = None,
    severities: Sequence[str] = SEVERITIES, source: str = "", name: str | None = None,
    label_map: str = "semantickitti", force: bool = False, progress: Callable[[int, int], None] | None = None,
) -> Path:  # fmt: skip
    """Write the corrupted tree of ``scans`` (clear, labelled, with raw SemanticKITTI ids; read one at a
    time, so a lazy dataset of any size will do) to ``out`` (module docstring): scan ``k`` becomes
    ``08/NNNNNN`` (``k`` zero-padded) of ``clean`` and of every level. ``name`` (default ``out``'s folder
    name) names the tree's robustness records. The tree is written to a temporary folder and renamed, so
    an interrupted run leaves nothing; an ``out`` that holds files is refused unless ``force``, and even
    then unless it is a corrupted tree itself (``--force`` never deletes a dataset)."""
    from . import __version__
    from .datasets import SemanticKITTI
    from .formats import AtomicTree

    names = _names(corruptions, severities)
    if not len(scans):
        raise StfbenchError("no scans to corrupt")
    out = Path(out)
    levels = [(c, severity) for c in names for severity in severities]
    total, done = len(scans), 0
    ids = []
    with AtomicTree(out, force, owner=MANIFEST) as tmp:
        for k in range(len(scans)):
            scan = scans[k]
            if scan.raw_labels is None:
                raise StfbenchError(f"scan {scan.scan_id}: a corrupted tree needs labelled scans")
            ids.append(scan.scan_id)
            scan = replace(scan, ring=rings(scan))  # read from the storage order once, not at every level
            SemanticKITTI.write(tmp / "clean", replace(scan, scan_id=f"08/{k:06d}"))
            for c, severity in levels:
                bad = CORRUPTIONS[c](scan, severity, scan_rng(seed, c, severity, k), label_map)
                SemanticKITTI.write(tmp / c / severity, replace(bad, scan_id=f"08/{k:06d}"))
            done += 1
            if progress:
                progress(done, total)
        manifest = {
            "format": TREE_FORMAT, "name": name or out.name, "source": source, "seed": int(seed), "scans": ids,
            "corruptions": {c: {sev: _plain(CORRUPTIONS[c].levels[sev]) for sev in severities} for c in names},
            "severities": list(severities), "code": code_digest(), "stfbench": __version__,
        }  # fmt: skip
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return out


def _plain(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else value


@dataclass(frozen=True)
class CorruptedTree:
    """A tree :func:`write_tree` wrote, opened by :func:`open_tree`: its manifest and its levels."""

    root: Path
    manifest: Mapping[str, Any]

    @property
    def corruptions(self) -> list[str]:
        return list(self.manifest["corruptions"])

    @property
    def severities(self) -> list[str]:
        return list(self.manifest["severities"])

    @property
    def levels(self) -> list[tuple[str, str]]:
        return [(c, s) for c in self.corruptions for s in self.severities]

    def open(self, corruption: str | None = None, severity: str | None = None):
        """The clean scans (no arguments) or one level, as a SemanticKITTI val split (sequence 08)."""
        from .datasets import SemanticKITTI

        folder = self.root / "clean" if corruption is None else self.root / corruption / str(severity)
        data = SemanticKITTI(folder, "val")
        if len(data) != len(self.manifest["scans"]):
            raise StfbenchError(f"{folder}: {len(data)} scans, the manifest lists {len(self.manifest['scans'])}; "
                                "the tree is incomplete: write it again with stfbench corrupt --force")  # fmt: skip
        return data


def open_tree(root: str | Path) -> CorruptedTree:
    """The corrupted tree at ``root``; an error naming the file where it is not one."""
    root = Path(root)
    path = root / MANIFEST
    if not root.is_dir():
        raise StfbenchError(f"{root}: {'a file, not a' if root.exists() else 'no such'} corrupted tree's folder")
    if not path.is_file():
        raise StfbenchError(f"{root}: not a corrupted tree (no {MANIFEST}); write one with `stfbench corrupt`")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise StfbenchError(f"{path}: cannot be read as a manifest ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != TREE_FORMAT:
        raise StfbenchError(f"{path}: not a {TREE_FORMAT} manifest")
    kinds = {"corruptions": dict, "severities": list, "scans": list, "seed": int}
    bad = [k for k, kind in kinds.items() if not isinstance(manifest.get(k), kind)]
    if bad or not manifest["corruptions"] or not manifest["severities"]:
        raise StfbenchError(f"{path}: a damaged manifest (missing, empty or malformed: {', '.join(bad) or 'levels'})")
    unknown = [c for c in manifest["corruptions"] if c not in CORRUPTIONS]
    unknown += [s for s in manifest["severities"] if s not in SEVERITIES]
    if unknown:
        raise StfbenchError(f"{path}: unknown corruption or severity {unknown[0]!r}; valid: "
                            f"{', '.join([*CORRUPTIONS, *SEVERITIES])}")  # fmt: skip
    return CorruptedTree(root, manifest)
