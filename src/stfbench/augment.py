"""Point-cloud augmentation primitives shared by the methods: every function takes a :class:`Scan` and a
``numpy.random.Generator`` and returns a new ``Scan`` whose labels stay aligned with its points."""

from __future__ import annotations

import numpy as np

from .scan import Scan
from .taxonomy import IGNORE


def azimuth(xyz: np.ndarray) -> np.ndarray:
    """``-atan2(y, x)`` in (-pi, pi], the range-image convention (``stfbench.geometry``)."""
    return -np.arctan2(xyz[:, 1], xyz[:, 0])


def with_points(scan: Scan, points: np.ndarray) -> Scan:
    from dataclasses import replace

    return replace(scan, points=np.ascontiguousarray(points, dtype=np.float32))


def jitter(scan: Scan, rng: np.random.Generator, sigma: float = 0.01, clip: float = 0.05) -> Scan:
    """i.i.d. Gaussian noise on x, y, z, clipped to +-``clip`` metres."""
    p = scan.points.copy()
    p[:, :3] += np.clip(rng.normal(0.0, sigma, (len(p), 3)), -clip, clip).astype(np.float32)
    return with_points(scan, p)


def intensity_noise(scan: Scan, rng: np.random.Generator, sigma: float) -> Scan:
    """Gaussian noise on intensity, clipped to [0, 1]."""
    p = scan.points.copy()
    p[:, 3] = np.clip(p[:, 3] + rng.normal(0.0, sigma, len(p)), 0.0, 1.0)
    return with_points(scan, p)


def random_drop(scan: Scan, rng: np.random.Generator, keep_min: float = 0.8, keep_max: float = 1.0) -> Scan:
    """Keep a random share ``U(keep_min, keep_max)`` of the points."""
    keep = rng.random(len(scan)) < rng.uniform(keep_min, keep_max)
    return scan.subset(keep)


def rotate_scale(
    scan: Scan, rng: np.random.Generator, angle: tuple[float, float] = (0.0, 2 * np.pi), scale=(0.95, 1.05)
) -> Scan:
    """A random rotation about z and a random isotropic scale."""
    a = rng.uniform(*angle)
    c, s = np.cos(a), np.sin(a)
    k = rng.uniform(*scale)
    p = scan.points.copy()
    x, y = p[:, 0].copy(), p[:, 1].copy()
    p[:, 0], p[:, 1] = c * x - s * y, s * x + c * y
    p[:, :3] *= k
    return with_points(scan, p)


def global_transform(
    scan: Scan, rng: np.random.Generator, rotate: bool = True, scale=(0.95, 1.05), flip: float = 0.5
) -> Scan:
    """Mirror x and y (each with probability ``flip``), rotate about z by U(0, 2 pi) (if ``rotate``) and
    scale by U(``scale``): the scan-level transform of the reference loaders, which the engine applies
    to every training scan after the method's augmentation (``presets.BaseAugmentation``). Four draws per scan whatever
    the options, so a stream stays aligned when an option changes."""
    angle, k, fx, fy = rng.uniform(0.0, 2 * np.pi), rng.uniform(*scale), rng.random(), rng.random()
    p = scan.points.copy()
    if fx < flip:
        p[:, 0] = -p[:, 0]
    if fy < flip:
        p[:, 1] = -p[:, 1]
    if rotate:
        c, s = np.cos(angle), np.sin(angle)
        x, y = p[:, 0].copy(), p[:, 1].copy()
        p[:, 0], p[:, 1] = c * x - s * y, s * x + c * y
    p[:, :3] *= k
    return with_points(scan, p)


def concat(*scans: Scan) -> Scan:
    """One scan of the points of ``scans`` (the first scan's tags); absent optional arrays are dropped."""
    from dataclasses import replace

    def cat(name: str):
        arrays = [getattr(s, name) for s in scans]
        return None if any(a is None for a in arrays) else np.concatenate(arrays)

    return replace(scans[0], points=np.concatenate([s.points for s in scans]), labels=cat("labels"),
                   raw_labels=cat("raw_labels"), ring=cat("ring"), instance=cat("instance"))  # fmt: skip


# --- Selective Jittering (LiDARWeather, Park et al. ECCV 2024), as released -------------------------------


def range_jitter(scan: Scan, rng: np.random.Generator, sigma: float = 0.01, clip: float = 0.05) -> Scan:
    """LiDARWeather's "range" jitter: one scalar N(0, sigma) per point added to x, y and z alike."""
    p = scan.points.copy()
    p[:, :3] += np.clip(rng.normal(0.0, sigma, len(p)), -clip, clip).astype(np.float32)[:, None]
    return with_points(scan, p)


def pitch(xyz: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(xyz, axis=1)
    return np.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-9), -1.0, 1.0))


def depth_selective_jitter(
    scan: Scan, other: Scan, rng: np.random.Generator, intensity_sigma: float, fov=(-25.0, 3.0)
) -> Scan:
    """DSJ: 5-8 pitch bands over the field of view alternate between ``scan`` and a jittered ``other``."""
    other = intensity_noise(jitter(other, rng), rng, intensity_sigma) if intensity_sigma else jitter(other, rng)
    if rng.random() < 0.5:
        scan = range_jitter(scan, rng)
        if intensity_sigma:
            scan = intensity_noise(scan, rng, intensity_sigma)
    n = int(rng.integers(5, 9))
    lo, hi = np.radians(fov[0]), np.radians(fov[1])
    edges = np.linspace(hi, lo, n + 1)

    def band(s: Scan) -> np.ndarray:
        p = np.clip(pitch(s.xyz), lo, hi)
        return np.clip(np.searchsorted(-edges, -p, side="right") - 1, 0, n - 1)

    return concat(scan.subset(band(scan) % 2 == 0), other.subset(band(other) % 2 == 1))


def angle_selective_jitter(scan: Scan, rng: np.random.Generator, intensity_sigma: float) -> Scan:
    """ASJ: with p = 0.5, half of the azimuth circle comes from a jittered copy of the same scan."""
    copy = jitter(scan, rng)
    if intensity_sigma:
        copy = intensity_noise(copy, rng, intensity_sigma)
    if rng.random() < 0.5:
        scan = range_jitter(scan, rng)
        if intensity_sigma:
            scan = intensity_noise(scan, rng, intensity_sigma)
    if rng.random() < 0.5:
        start = rng.uniform(-np.pi, 0.0)

        def inside(s: Scan) -> np.ndarray:
            return np.mod(azimuth(s.xyz) - start, 2 * np.pi) < np.pi

        scan = concat(scan.subset(~inside(scan)), copy.subset(inside(copy)))
    return scan


def selective_jitter(scan: Scan, rng: np.random.Generator, source, intensity_sigma: float = 1.0) -> Scan:
    """LiDARWeather's SJ as released (``shared/reference/methods.md`` 1.1-1.3): with p = 0.5 nothing, else
    DSJ (with a random other source scan) or ASJ, 50/50. The released pipeline then rotates (U(0, 2 pi))
    and scales (U(0.95, 1.05)) the scan: that is the engine's base augmentation, which every method's
    scans get after the method's own augmentation, so it is not repeated here. ``intensity_sigma`` = 1
    is the released value (it saturates most intensities); make it a parameter."""
    u = rng.random()
    if u < 0.25:
        other = source[int(rng.integers(len(source)))]
        scan = depth_selective_jitter(scan, other, rng, intensity_sigma)
    elif u < 0.5:
        scan = angle_selective_jitter(scan, rng, intensity_sigma)
    return scan


def pointdr_view(
    scan: Scan, rng: np.random.Generator, noise_points: int = 2000, meant_jitter: bool = False
) -> tuple[Scan, float]:
    """PointDR's randomized view (``stfbench_methods.pointdr``: drop, ignored noise points, rotation and
    scale, flips, and the jitter the release meant but never applied) and the share of the scan's points
    that its drop removed; ``stfbench_methods.mmd`` aligns each training scan with it (PointDR's own
    adaptation of its 2-D baselines is not published)."""
    n_before = len(scan)
    if rng.random() < 0.5:
        scan = random_drop(scan, rng, 0.8, 1.0)
    dropped = 1.0 - len(scan) / n_before if n_before else 0.0
    if rng.random() < 0.5 and len(scan) and noise_points:
        n = int(rng.integers(1, noise_points + 1))
        lo, hi = scan.xyz.min(0), scan.xyz.max(0)
        xyz = np.round(rng.uniform(lo, hi, (n, 3)) / 0.01) * 0.01
        mid = (scan.intensity.min() + scan.intensity.max()) / 2
        inten = np.clip(rng.normal(mid, 0.5, n), 0.0, 1.0)
        noise = Scan(
            np.concatenate([xyz, inten[:, None]], 1).astype(np.float32),
            None if scan.labels is None else np.full(n, IGNORE, np.uint8),
            None if scan.raw_labels is None else np.zeros(n, scan.raw_labels.dtype),
            None if scan.ring is None else np.zeros(n, np.uint8),
            None if scan.instance is None else np.zeros(n, np.uint16),
        )
        scan = concat(scan, noise)
    scan = rotate_scale(scan, rng)
    p = scan.points.copy()
    for axis in (0, 1):
        if rng.random() < 0.5:
            p[:, axis] = -p[:, axis]
    scan = with_points(scan, p)
    if meant_jitter and rng.random() < 0.5:
        scan = jitter(scan, rng)
    return scan, dropped


def adverse_weather(scan: Scan, rng: np.random.Generator, weather: str, severity: float | None = None) -> Scan:
    """``scan`` seen through ``weather`` (:data:`stfbench.synth.weather.WEATHER_MODELS`; severity drawn
    from its range unless given): fog, rain or snow attenuates, drops and replaces its returns as the
    synthetic worlds' weather does; points the weather made (clutter) are labelled ignore. A real scan
    records no rays without a return, so no return is created where there was none. Labels travel as
    SemanticKITTI raw ids through the physics (wet ground needs them) and come back as train ids."""
    from .synth.raycast import Sweep
    from .synth.weather import get_weather
    from .taxonomy import get_label_map, to_semantickitti_raw

    spec = get_weather(weather)
    value = spec.draw(rng) if severity is None else severity
    ring = np.zeros(len(scan), np.uint8)
    raw = to_semantickitti_raw(scan.labels if scan.labels is not None else np.full(len(scan), IGNORE, np.uint8))
    sweep = Sweep(scan.points.astype(np.float32), raw.astype(np.uint16), ring, np.zeros(len(scan), np.uint16),
                  np.zeros((0, 3), np.float32), np.zeros(0, np.uint8))  # fmt: skip
    result = spec(sweep, value, rng)
    labels = get_label_map("semantickitti").apply(result.sweep.raw.astype(np.uint32))
    labels[result.noise] = IGNORE
    return Scan(result.sweep.points, labels.astype(np.uint8), scan_id=scan.scan_id, weather=weather)
