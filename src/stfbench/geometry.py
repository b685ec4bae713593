"""Point-cloud geometry shared by backbones, methods and pictures.

Range-image projection follows RangeNet++ / semantic-kitti-api ``LaserScan.do_range_projection``
(``shared/reference/weather.md`` 4.2): ``yaw = -atan2(y, x)``, ``pitch = asin(z / r)``,
``u = 0.5 (yaw / pi + 1) W``, ``v = (1 - (pitch + |fov_down|) / fov) H``, floored and clamped; points
are written in order of decreasing range so the nearest point wins its pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from . import portable as pm
from .errors import StfbenchError


@dataclass(frozen=True)
class Projection:
    """Per-point pixel ``(row, col)`` and range, and per pixel the index of the point that won it (-1: empty)."""

    row: np.ndarray
    col: np.ndarray
    index: np.ndarray  # (H, W) int64
    range: np.ndarray  # (N,) float32

    @property
    def shape(self) -> tuple[int, int]:
        return self.index.shape  # type: ignore[return-value]

    @property
    def visible(self) -> np.ndarray:
        """Bool per point: does it own its pixel?"""
        owned = np.zeros(len(self.row), bool)
        owned[self.index[self.index >= 0]] = True
        return owned


def _rows(xyz: np.ndarray, r: np.ndarray, height: int, fov_up: float, fov_down: float) -> np.ndarray:
    up, down = np.radians(fov_up), np.radians(fov_down)
    pitch = pm.arcsin(np.clip(xyz[:, 2] / np.maximum(r, 1e-9), -1.0, 1.0))
    return np.clip(np.floor((1.0 - (pitch + abs(down)) / (abs(up) + abs(down))) * height), 0, height - 1).astype(
        np.int64
    )


def beam_rows(xyz: np.ndarray, rows: int = 64, fov_up: float = 3.0, fov_down: float = -25.0) -> np.ndarray:
    """The row of each point in :func:`project`'s image of ``rows`` rows: its elevation bin, the laser
    ring of a sensor with ``rows`` evenly spaced beams over the FOV (for scans that store no ring)."""
    xyz = np.asarray(xyz, dtype=np.float32)
    return _rows(xyz, pm.norm3(xyz), rows, fov_up, fov_down)


def stored_rings(xyz: np.ndarray, window: int = 32) -> np.ndarray | None:
    """The laser ring of each point of a scan stored ring by ring, as KITTI's ``.bin`` files and
    stfbench's synthetic ones are (``None`` where the points are not in that order), numbered in storage
    order. A rotating sensor's ring spans one turn of azimuth, so the unwrapped azimuth along the file
    counts the rings, ``floor((phi_i - phi_0) / 2 pi)`` (the order Robo3D's ``get_kitti_ringID`` reads);
    the rings' ends overlap by a column or so, so each end is then moved, within ``window`` points, to
    the largest step in elevation there.

    The order is taken as ring by ring where the azimuth runs one way along the file (under 1 % of the
    steps back by more than a degree) and makes at most 255 turns."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) < 2:
        return np.zeros(len(xyz), np.uint8) if len(xyz) else None
    phi = np.unwrap(pm.arctan2(xyz[:, 1], xyz[:, 0]))
    phi = (phi - phi[0]) * (1.0 if phi[-1] >= phi[0] else -1.0)
    if np.mean(np.diff(phi) < -np.radians(1.0)) > 0.01 or phi[-1] >= 255 * 2 * np.pi:
        return None
    turn = np.floor(phi / (2 * np.pi)).astype(np.int64)
    ends = np.flatnonzero(np.diff(turn) > 0)  # the last point of each ring but the last, roughly
    elevation = pm.arctan2(xyz[:, 2], pm.hypot(xyz[:, 0], xyz[:, 1]))
    step = np.abs(np.diff(elevation))  # step[i]: between points i and i + 1
    starts = []
    for end in ends:
        lo, hi = max(end - window, 0), min(end + window + 1, len(step))
        starts.append(lo + int(np.argmax(step[lo:hi])) + 1)
    ring = np.zeros(len(xyz), np.int64)
    np.add.at(ring, np.asarray(starts, np.int64), 1)
    return np.cumsum(ring).astype(np.uint8)


def project(xyz: np.ndarray, height: int = 64, width: int = 2048, fov_up: float = 3.0, fov_down: float = -25.0):
    """Spherical projection of ``xyz`` (N, 3) onto a ``height x width`` image (degrees for the FOV).

    The z-buffer keeps the nearest point per pixel (ties: the later index), with one scatter-min
    instead of RangeNet++'s sort by decreasing range; the result is the same.
    """
    xyz = np.asarray(xyz, dtype=np.float32)
    r = pm.norm3(xyz)
    yaw = -pm.arctan2(xyz[:, 1], xyz[:, 0])
    col = np.clip(np.floor(0.5 * (yaw / np.pi + 1.0) * width), 0, width - 1).astype(np.int64)
    row = _rows(xyz, r, height, fov_up, fov_down)
    pixel = row * width + col
    nearest = np.full(height * width, np.inf, dtype=np.float32)
    np.minimum.at(nearest, pixel, r)
    winner = np.flatnonzero(r == nearest[pixel])
    index = np.full(height * width, -1, dtype=np.int64)
    index[pixel[winner]] = winner  # equal ranges: the later index wins, as with a stable sort
    return Projection(row, col, index.reshape(height, width), r)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _voxel_keys(xyz, size):  # pragma: no cover - compiled
    """One packed int64 key per point, lexicographic in the (x, y, z) cell, and the cells' low corner and
    extent. ``floor(x / size)`` in the coordinates' own precision, as numpy computes it."""
    n = xyz.shape[0]
    cells = np.empty((n, 3), np.int64)
    low = np.zeros(3, np.int64)
    high = np.zeros(3, np.int64)
    for i in range(n):
        for a in range(3):
            c = np.int64(np.floor(xyz[i, a] / size))
            cells[i, a] = c
            if i == 0 or c < low[a]:
                low[a] = c
            if i == 0 or c > high[a]:
                high[a] = c
    extent = high - low + 1
    keys = np.empty(n, np.int64)
    for i in range(n):
        keys[i] = ((cells[i, 0] - low[0]) * extent[1] + cells[i, 1] - low[1]) * extent[2] + cells[i, 2] - low[2]
    return keys, low, extent


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _first_seen_groups(keys):  # pragma: no cover - compiled
    """``(group of each key, the distinct keys)``, groups numbered in order of first appearance (an
    open-addressing hash table with Fibonacci hashing and linear probing)."""
    n = len(keys)
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    mask = (1 << bits) - 1
    slot_key = np.empty(mask + 1, np.int64)
    slot_id = np.full(mask + 1, -1, np.int64)
    distinct = np.empty(n, np.int64)
    ids = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        key = keys[i]
        h = ((key * np.int64(-7046029254386353131)) >> np.int64(64 - bits)) & mask
        while slot_id[h] >= 0 and slot_key[h] != key:
            h = (h + 1) & mask
        if slot_id[h] < 0:
            slot_key[h], slot_id[h] = key, m
            distinct[m] = key
            m += 1
        ids[i] = slot_id[h]
    return ids, distinct[:m]


def voxel_groups(xyz: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points grouped by cubic voxel of ``size`` metres: ``(voxel of each point, points per voxel, voxel
    integer coordinates)``, voxels in lexicographic (x, y, z) order: the result of ``np.unique(floor(xyz /
    size), axis=0, return_inverse=True, return_counts=True)``. Each voxel is one packed int64 key, grouped
    by a hash table in one pass, and only the distinct keys are sorted (``np.unique`` of the keys sorted
    all points: 10 ms against 2.5 ms on a 120k-point scan, one measurement)."""
    xyz = np.asarray(xyz)
    if xyz.dtype not in (np.float32, np.float64):
        xyz = xyz.astype(np.float64)
    keys, low, extent = _voxel_keys(xyz, xyz.dtype.type(size))
    if float(extent[0]) * float(extent[1]) * float(extent[2]) >= 2.0**63:
        raise StfbenchError(f"voxel grouping: {size} m voxels over {extent.tolist()} cells do not fit a 64-bit key; "
                            "are there far outlier points?")  # fmt: skip
    ids, distinct = _first_seen_groups(keys)
    order = np.argsort(distinct)
    rank = np.empty(len(distinct), np.int64)
    rank[order] = np.arange(len(distinct))
    index = rank[ids]
    uniq = distinct[order]
    counts = np.bincount(index, minlength=len(uniq))
    coords = np.stack([uniq // (extent[1] * extent[2]), (uniq // extent[2]) % extent[1], uniq % extent[2]], 1) + low
    return index, counts, coords


def group_means(values: np.ndarray, index: np.ndarray, n_groups: int) -> np.ndarray:
    """Mean of per-point ``values`` (N, D) within each of ``n_groups`` groups (``index``: group of each point)."""
    values = np.asarray(values).reshape(len(index), -1)
    counts = np.bincount(index, minlength=n_groups).astype(np.float64)
    sums = np.stack([np.bincount(index, values[:, j], n_groups) for j in range(values.shape[1])], 1)
    return sums / np.maximum(counts, 1)[:, None]
